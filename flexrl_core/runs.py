"""A run in a store: create or resume it, train it with its events recorded and its
checkpoints written, and load its agent back.

This layer sits above the training loop (:mod:`flexrl_core.training`, which knows nothing
of storage) and the run store (:mod:`flexrl_core.store`, which knows records and files,
not training). :func:`train` is the library's one entry point for training, with or
without a data folder.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from contextlib import suppress
from pathlib import Path

import torch

from flexrl_core.agents.base import resolve_device
from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.events import CheckpointSaved, Evaluation, Event, RunEnded, RunStarted
from flexrl_core.faults import EnvironmentFaultError
from flexrl_core.resources import check_fits, check_precision
from flexrl_core.store import CheckpointError, CheckpointRecord, RunRecord, RunStore
from flexrl_core.trainers import RunnableTrainer, algorithm, make_agent, make_trainer
from flexrl_core.trainers.imported import NOT_TRAINABLE
from flexrl_core.training import StopSignal, TrainResult

log = logging.getLogger("flexrl")


def _tags(records: list[CheckpointRecord]) -> str:
    return ", ".join(f"{r.tag} (episode {r.episode + 1})" for r in records)


def train(
    config: ExperimentConfig | None,
    *,
    data_dir: str | Path | None = None,
    on_event: Callable[[Event], None] | None = None,
    stop: StopSignal | None = None,
    run_id: str | None = None,
    name: str | None = None,
    study: str | None = None,
    checkpoint_every: int = 1,
    keep_resume: int = 1,
    memory_budget: int | None = None,
) -> TrainResult:
    """Train ``config`` to the end (or until ``stop`` is set) and return the result.

    Every event goes to ``on_event``. Without ``data_dir`` nothing is written anywhere.

    With ``data_dir`` (a folder, str or path) the run lives in the run store there
    (``flexrl_core.store``): a new run is created (labelled ``name``), or ``run_id`` starts
    a queued run or resumes an interrupted / cancelled one from its newest good checkpoint
    (``config`` may then be ``None``; if given it must equal the stored one up to
    ``device`` and ``torch_threads``). Events and metrics are committed as they come,
    before ``on_event`` sees them; checkpoints are written at every evaluation, at the end
    of every stage and every ``checkpoint_every`` episodes (``latest``; 0: only those).
    ``latest``, the resume point, holds everything the next episode depends on (replay
    memory included), so a resumed run continues bit for bit as if it had never stopped
    (issue 24); ``keep_resume`` > 1 keeps that many older resume points as
    ``resume-<episode>``. The result carries ``run_id``. ``study`` tags a new run as part
    of a study (:mod:`flexrl_core.studies`).

    A fault of the machine (a full disk, an I/O error) raises
    :class:`~flexrl_core.faults.EnvironmentFaultError` and leaves the run ``interrupted``, with
    an error that says from which episode ``flexrl resume`` continues.

    A run whose estimated memory exceeds ``memory_budget`` bytes (default: half the memory
    available) is refused with :class:`~flexrl_core.resources.TooLargeError` before
    anything is allocated or stored; ``precision = "bf16"`` where the hardware only
    emulates bf16 with :class:`~flexrl_core.resources.PrecisionError`."""
    return train_with(
        make_trainer,
        config,
        data_dir=data_dir,
        on_event=on_event,
        stop=stop,
        run_id=run_id,
        name=name,
        study=study,
        checkpoint_every=checkpoint_every,
        keep_resume=keep_resume,
        memory_budget=memory_budget,
    )


def train_with(
    build: Callable[[ExperimentConfig], RunnableTrainer],
    config: ExperimentConfig | None,
    *,
    data_dir: str | Path | None = None,
    on_event: Callable[[Event], None] | None = None,
    stop: StopSignal | None = None,
    run_id: str | None = None,
    name: str | None = None,
    study: str | None = None,
    checkpoint_every: int = 1,
    keep_resume: int = 1,
    memory_budget: int | None = None,
) -> TrainResult:
    """:func:`train` with the trainer made by ``build`` from the run's config (the
    runs of :mod:`flexrl_core.together` get trainers that share one learner set)."""
    if config is not None:
        if config.algorithm == "imported":
            raise ValueError(NOT_TRAINABLE)
        check_precision(config)
        check_fits(config, memory_budget)
    if data_dir is None:
        if run_id is not None:
            raise TypeError("train(): run_id= needs data_dir=")
        if config is None:
            raise TypeError("train(): config is required without a stored run to resume")
        return build(config).run(on_event or (lambda event: None), stop)

    with RunStore(data_dir) as store:
        checked = config is not None
        run, config = open_run(store, config, run_id=run_id, name=name, study=study)
        if not checked:  # a stored run's config, resumed without one given
            check_precision(config)
            check_fits(config, memory_budget)
        trainer = build(config)
        damaged: list[CheckpointRecord] = []
        found = store.latest_good_checkpoint(run.id, trainer.agent.device, damaged)
        if damaged and found is None and run.episodes_done > 0:
            raise CheckpointError(
                f"run {run.id}: every checkpoint is damaged ({_tags(damaged)}); resuming "
                f"would train it from episode 0 and drop its {run.episodes_done} stored "
                "episodes, so it is left as it is (delete it, in the dashboard or with "
                "DELETE /api/runs/ID, to train it anew)"
            )
        if found:
            trainer.load_state_dict(found[1])
        exact = getattr(trainer, "resumes_exactly", True)
        if found and (damaged or not exact):
            log.warning(
                "run %s: %sresuming from %s (episode %d)%s",
                run.id,
                f"checkpoint{'s' * (len(damaged) > 1)} {_tags(damaged)} damaged; "
                if damaged
                else "",
                found[0].tag,
                found[0].episode + 1,
                ""
                if exact
                else ", which holds no replay memory: its stage warms up again, and the "
                "numbers from here differ from an uninterrupted run's",
            )
        store.start_run(run.id, resume_after=found[0].episode if found else None, exact=exact)
        recorder = RunRecorder(store, run.id, on_event, checkpoint_every, keep_resume)
        error: BaseException | None = None
        try:
            result = trainer.run(recorder.emit, stop, recorder.after_episode)
        except BaseException as exc:  # Ctrl-C included: the run must not stay "running"
            error = exc
            raise
        finally:
            recorder.finish(trainer, error)
        result.run_id = run.id
        return result


def open_run(
    store: RunStore,
    config: ExperimentConfig | None,
    *,
    run_id: str | None = None,
    name: str | None = None,
    study: str | None = None,
) -> tuple[RunRecord, ExperimentConfig]:
    """The run to train and its config: a new one of ``config``, or the stored ``run_id``
    (whose config ``config``, if given, must equal up to ``device`` and ``torch_threads``)."""
    if run_id is None:
        if config is None:
            raise TypeError("train(): give a config, or run_id= of a stored run")
        return store.create_run(config, name=name, study=study), config
    run = store.get_run(run_id)
    stored = run.experiment_config()
    if config is None:
        return run, stored
    runtime = {"device": config.device, "torch_threads": config.torch_threads}
    if stored.with_overrides(**runtime) != config:
        raise ValueError(
            f"run {run.id} was created with another config; resume it without "
            "one (only device and torch_threads may differ)"
        )
    return run, config


# -- training into the store --------------------------------------------------------------
class RunRecorder:
    """The store's side of one training run: ``emit`` and ``after_episode`` for
    :meth:`Trainer.run`. Events are stored before they reach ``on_event``, so anything a
    listener sees is already in the store."""

    def __init__(
        self,
        store: RunStore,
        run_id: str,
        on_event: Callable[[Event], None] | None = None,
        checkpoint_every: int = 1,
        keep_resume: int = 1,
    ) -> None:
        if checkpoint_every < 0:
            raise ValueError("checkpoint_every must be >= 0")
        if keep_resume < 1:
            raise ValueError("keep_resume must be >= 1")
        self.store, self.run_id = store, run_id
        self.on_event = on_event
        self.checkpoint_every = checkpoint_every
        self.keep_resume = keep_resume
        self.ended: RunEnded | None = None
        self.last_checkpoint_episode: int | None = None

    def emit(self, event: Event) -> None:
        self.store.record(self.run_id, event)
        if isinstance(event, RunEnded):
            self.ended = event
        if isinstance(event, RunStarted) and event.start_episode > 0:
            self.last_checkpoint_episode = event.start_episode - 1
        if self.on_event is not None:
            self.on_event(event)

    def after_episode(self, trainer: RunnableTrainer, evaluation: Evaluation | None) -> None:
        """Checkpoint at evaluations, at the end of every stage, and every
        ``checkpoint_every`` episodes as ``latest``."""
        done = trainer.episode  # episodes trained so far; the last one is done - 1
        curriculum = trainer.curriculum
        tags = []
        if evaluation is not None:
            tags.append(f"eval-{done - 1}")
        if done == trainer.config.episodes or curriculum.is_switch(done):
            tags.append(f"stage-{curriculum.stage(done - 1)}-end")
        if tags or (self.checkpoint_every and done % self.checkpoint_every == 0):
            tags.append("latest")
            self.checkpoint(trainer, tags)

    def checkpoint(self, trainer: RunnableTrainer, tags: list[str]) -> list[CheckpointRecord]:
        episode = trainer.episode - 1
        stage = trainer.curriculum.stage(episode)
        records = self.store.save_checkpoint(
            self.run_id, trainer.state_dict(), episode, stage, tags, self.keep_resume
        )
        self.last_checkpoint_episode = episode
        for r in records:
            if r.tag != "latest":  # the rolling one would add an event every episode
                self.emit(CheckpointSaved(episode, stage, r.tag, str(r.path)))
        return records

    def finish(self, trainer: RunnableTrainer, error: BaseException | None) -> None:
        """After :meth:`Trainer.run` returned or raised: a cancelled run gets a final
        ``latest`` checkpoint (it stopped at an episode boundary); a run that ended without
        a ``RunEnded`` (Ctrl-C, a crash outside the loop) is marked ``interrupted``."""
        if self.ended is not None:
            cancelled = self.ended.status == "cancelled"
            if (
                cancelled
                and trainer.episode > 0
                and self.last_checkpoint_episode != trainer.episode - 1
            ):
                self.checkpoint(trainer, ["latest"])
            return
        if isinstance(error, EnvironmentFaultError):
            last = self.last_checkpoint_episode
            where = "from the start" if last is None else f"from episode {last + 2}"
            message = (
                f"{error.what} after {error.episode} episodes; the run was not at fault and "
                "keeps its last good checkpoint. Fix that (free space), then "
                f"`flexrl resume {self.run_id}` continues {where}, exactly as if it had "
                "never stopped"
            )
            # the database itself may be what is full: then, once this process is gone, the
            # next store to open marks the run interrupted
            with suppress(Exception):
                self.store.set_status(self.run_id, "interrupted", message)
            return
        why = "interrupted" if error is None else f"{type(error).__name__}: {error}".rstrip(": ")
        self.store.set_status(
            self.run_id,
            "interrupted",
            f"training stopped mid-episode ({why}); `flexrl resume {self.run_id}` continues "
            "from the latest checkpoint",
        )


def load_agent(
    data_dir: str | Path | None,
    run_id: str,
    checkpoint: str | int | None = None,
    device: str | torch.device | None = None,
) -> DDPGAgent:
    """The agent of a stored run at a checkpoint (a tag such as ``stage-0-end``,
    ``eval-49`` or ``latest``, an episode number, or ``None`` for the newest), with the
    checkpoint's weights and its stage's masks set. ``act(states)`` and
    ``q_value(states, actions)`` take arrays shaped ``(E, N, dim)``."""
    with RunStore(data_dir) as store:
        run = store.get_run(run_id)
        record = store.checkpoint(run.id, checkpoint)
        config = run.experiment_config()
        dev = torch.device(device) if device is not None else resolve_device(config.device)
        state = store.load_checkpoint(record, map_location=dev)
    load = algorithm(config.algorithm).load
    try:
        if load is not None:  # an imported policy: its shapes are in the state
            agent: DDPGAgent = load(config, state, dev)
        else:
            agent = make_agent(config, dev)  # or a chapter-2 agent, with the same interface
            agent.learners.load_state_dict(state["learners"])
    except (KeyError, RuntimeError, ValueError) as exc:
        raise CheckpointError(
            f"checkpoint {record.tag} of run {run.id} does not fit its config: {exc}"
        ) from None
    agent.set_stage(record.stage)
    return agent
