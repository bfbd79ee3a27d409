"""A search's trials on Ray Tune: the trainable, the objective it reports, the driver's
callback that keeps every trial an ordinary run in the store, ASHA and the budget stopper.

The trial trains with no store of its own, as the study Ray backend's trials do
(``flexrl_core/studies/ray_backend.py``, whose event and checkpoint helpers it reuses):
after every episode it reports its events, its objective so far and its experiment-steps,
with a Tune checkpoint (the trainer's full state, for exact resume, issue 24). The driver's
callback creates the trial's run when Tune starts it (named ``<search_id>/trial-<i>``,
tagged with the search id, so ``flexrl runs`` and the dashboard list it), records the
events, copies the checkpoints into the store, and marks a trial ASHA or the budget stopped
as ``cancelled`` with the reason. A trial whose worker dies is retried by Tune from its
last checkpoint (``FailureConfig``) and continues exactly where it was; a search started
again after its driver died passes each unfinished trial the store's resume point too.

**The objective** is the area under the trial's evaluation curve of the *whole task*, per
episode of the span (a mean return over training, ``stats.auc``), where an evaluation
before the curriculum's last stage counts 0: a stage-0 evaluation scores the smaller task
on its own reward (the Reacher's inner link alone beats two links' threshold), so it would
reward switching late. Counting it 0 makes the objective reward what the held-out
``episodes_to_threshold_ratio`` measures, reaching the whole task's return early, counted
from the run's start. An area rather than the last evaluation return because the goal is
speed, and because one evaluation of a few seeds is noisy: ASHA stops trials on it at every
rung. ``objective = "last"`` uses the last whole-task evaluation instead.
"""

from __future__ import annotations

import io
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flexrl_core.config import parse_config
from flexrl_core.cost import experiment_steps
from flexrl_core.events import Evaluation, Event, RunEnded, RunStarted
from flexrl_core.search.objective import objective, whole_task_point
from flexrl_core.search.records import TRIALS_FILE, read_trials
from flexrl_core.store import RunStore
from flexrl_core.studies.ray_backend import (
    _META_FILE,
    _STATE_FILE,
    MAX_FAILURES,
    checkpoint_tags,
    event_from_dict,
    store_tune_checkpoint,
)
from flexrl_core.studies.records import write_json_atomic


# -- the trainable (runs in a Ray worker) -------------------------------------------------
def search_trial(
    params: dict[str, Any],
    configs: list[dict[str, Any]],
    kind: str,
    resume: dict[str, dict[str, Any]] | None = None,
) -> None:
    """One trial. ``resume`` (trial index -> ``state``, the bytes of a stored checkpoint,
    and ``points``, its evaluations as (episode, stage, mean return)) is the driver's
    store's resume point of each unfinished trial, for a search started again after its
    driver died: Tune's own checkpoint of a trial may then be missing (not yet synced to
    its storage), and the trial would otherwise start over."""
    from ray import tune

    from flexrl_core.trainers.ddpg import DDPGTrainer

    index = int(params["trial"])
    config = parse_config(configs[index])
    trainer = DDPGTrainer(config)
    last_stage = trainer.curriculum.num_stages - 1
    points: list[tuple[int, float]] = []
    ckpt = tune.get_checkpoint()  # set when Tune retries this trial after a failure
    stored = (resume or {}).get(str(index))
    if ckpt is not None:
        with ckpt.as_directory() as folder:
            trainer.load_state_dict(torch.load(Path(folder) / _STATE_FILE, weights_only=True))
            meta = json.loads((Path(folder) / _META_FILE).read_text())
            points = [(int(e), float(v)) for e, v in meta["points"]]
    elif stored is not None:
        trainer.load_state_dict(torch.load(io.BytesIO(stored["state"]), weights_only=True))
        points = [
            (int(e), float(v) if int(stage) == last_stage else 0.0)
            for e, stage, v in stored["points"]
        ]
    pending: list[dict[str, Any]] = []

    def emit(event: Event) -> None:
        pending.append(event.to_dict())

    def metrics(done: int, finished: bool) -> dict[str, Any]:
        return {
            "trial": index,
            "episode": done,
            "objective": objective(points, kind),
            "experiment_steps": experiment_steps(config, done) if done else 0,
            "events": json.dumps(pending),
            "done": finished,
        }

    def after_episode(tr: DDPGTrainer, evaluation: Evaluation | None) -> None:
        done = tr.episode
        if evaluation is not None:
            points.append(whole_task_point(evaluation, last_stage))
        tags = checkpoint_tags(done, evaluation is not None, tr.config.episodes, tr.curriculum)
        with tempfile.TemporaryDirectory() as folder:
            torch.save(tr.state_dict(), Path(folder) / _STATE_FILE)
            meta = {
                "episode": done - 1,
                "stage": tr.curriculum.stage(done - 1),
                "tags": tags,
                "points": points,
            }
            (Path(folder) / _META_FILE).write_text(json.dumps(meta))
            result = metrics(done, False)
            tune.report(result, checkpoint=tune.Checkpoint.from_directory(folder))
        pending.clear()

    trainer.run(emit, None, after_episode)
    tune.report(metrics(trainer.episode, True))


# -- the driver's side --------------------------------------------------------------------
def stored_resume_points(data_dir: Path, folder: Path) -> dict[str, dict[str, Any]]:
    """For ``search_trial``'s ``resume``: each unfinished trial's newest good checkpoint in
    the driver's store, with its evaluations up to it (the objective's points so far)."""
    out: dict[str, dict[str, Any]] = {}
    trials = read_trials(folder)
    if not trials:
        return out
    with RunStore(data_dir) as store:
        for key, entry in trials.items():
            run = store.get_run(entry["run_id"])
            if run.status == "finished":
                continue
            found = store.latest_good_checkpoint(run.id)
            if found is None:
                continue
            record, state = found
            buffer = io.BytesIO()
            torch.save(state, buffer)
            points = [
                (e.episode, e.stage, float(np.mean(e.returns)))  # as whole_task_point takes it
                for e in store.evaluations(run.id)
                if e.episode <= record.episode
            ]
            out[key] = {"state": buffer.getvalue(), "points": points}
    return out


def tune_state_readable(experiment: Path) -> bool:
    """Whether the newest of Tune's experiment-state files in ``experiment`` parses. Tune
    rewrites it in place, and a driver SIGKILLed mid-write leaves it truncated (seen: an
    empty file); ``Tuner.restore`` then "restarts the experiment" with trials whose config
    lacks its keys, and fails (Ray 2.x)."""
    states = sorted(experiment.glob("experiment_state-*.json"))
    try:
        return bool(states) and isinstance(json.loads(states[-1].read_text()), dict)
    except (OSError, ValueError):
        return False


def spent_steps(folder: Path) -> dict[str, int]:
    """Each recorded trial's experiment-steps so far (``trials.json``): what the budget has
    spent before this driver started. Tune restores its stopper and callbacks as they were
    pickled when the search began, and a trial that ended before a driver died never
    reports again, so without these the budget would forget it."""
    return {k: int(v.get("experiment_steps") or 0) for k, v in read_trials(folder).items()}


def make_callback(
    data_dir: Path, folder: Path, sid: str, configs: list[dict[str, Any]], budget: int | None
) -> Any:
    from ray import tune

    class RecordTrials(tune.Callback):
        """Each trial an ordinary run in the driver's store (see the module docstring)."""

        def __init__(self) -> None:
            self._store: RunStore | None = None
            self._trials: dict[str, dict[str, Any]] | None = None
            self.steps: dict[str, int] = {}

        def __getstate__(self) -> dict[str, Any]:  # Tune pickles its callbacks
            return {"_store": None, "_trials": None, "steps": self.steps}

        @property
        def store(self) -> RunStore:
            if self._store is None:
                self._store = RunStore(data_dir)
            return self._store

        @property
        def trials(self) -> dict[str, dict[str, Any]]:
            if self._trials is None:  # the file is the truth (also after a restore)
                self._trials = read_trials(folder)
                self.steps = {**spent_steps(folder), **self.steps}
            return self._trials

        def _save(self) -> None:
            write_json_atomic(folder / TRIALS_FILE, self.trials)

        def _run(self, trial: Any) -> str:
            key = str(trial.config["trial"])
            if key not in self.trials:
                name = f"{sid}/trial-{key}"
                # a driver killed between creating a trial's run and writing this file left
                # the run in the store only: the store is the truth, so it is taken up again
                made = [r for r in self.store.list_runs(study=sid) if r.name == name]
                if made:
                    found = made[-1].id  # the oldest (newest first)
                else:
                    config = parse_config(configs[int(key)])
                    found = self.store.create_run(config, name=name, study=sid).id
                self.trials[key] = {"run_id": found, "stopped": None}
                self._save()
            run_id: str = self.trials[key]["run_id"]
            return run_id

        def on_trial_start(
            self, iteration: int, trials: list[Any], trial: Any, **info: Any
        ) -> None:
            self._run(trial)
            if gone := forget_deleted_checkpoints(trial):
                logging.getLogger("flexrl.search").warning(
                    "%s: Tune's restored state listed %s, deleted before its driver died; "
                    "forgotten, so that its bookkeeping stays whole",
                    trial,
                    ", ".join(gone),
                )

        def on_trial_result(
            self, iteration: int, trials: list[Any], trial: Any, result: dict[str, Any], **info: Any
        ) -> None:
            run_id = self._run(trial)
            self.steps[str(trial.config["trial"])] = int(result.get("experiment_steps", 0))
            for data in json.loads(result.get("events", "[]")):
                event = event_from_dict(data)
                if isinstance(event, RunStarted):
                    self._claim(run_id, event.start_episode)
                self.store.record(run_id, event)
            entry = self.trials[str(trial.config["trial"])]
            entry.update(
                objective=result.get("objective"),
                episodes=result.get("episode"),
                experiment_steps=result.get("experiment_steps"),
            )
            if result.get("done"):
                self._save()

        def _claim(self, run_id: str, start_episode: int) -> None:
            """The run is (re)started by its trial: from scratch, or after a retry from the
            checkpoint of episode ``start_episode - 1`` (later metrics are dropped)."""
            run = self.store.get_run(run_id)
            if run.status == "running" and run.pid == os.getpid():  # a retry in this driver
                self.store.set_status(run_id, "interrupted", "its Ray worker died; retried")
            self.store.start_run(run_id, resume_after=start_episode - 1 if start_episode else None)

        def on_checkpoint(
            self, iteration: int, trials: list[Any], trial: Any, checkpoint: Any, **info: Any
        ) -> None:
            store_tune_checkpoint(self.store, self._run(trial), checkpoint)

        def on_trial_complete(
            self, iteration: int, trials: list[Any], trial: Any, **info: Any
        ) -> None:
            run_id = self._run(trial)
            run = self.store.get_run(run_id)
            entry = self.trials[str(trial.config["trial"])]
            total = int(configs[int(str(trial.config["trial"]))]["episodes"])
            if run.status == "running" and run.episodes_done >= total:
                # stopped as it reported its last episode, before its RunEnded: it is done
                self.store.record(run_id, RunEnded("finished", run.episodes_done))
                run = self.store.get_run(run_id)
            if run.status == "finished":
                entry["stopped"] = None
            elif run.status in ("diverged", "failed"):  # its own end, not Tune's: kept
                entry["stopped"] = run.status
            else:  # Tune stopped it before its last episode
                by_budget = budget is not None and sum(self.steps.values()) >= budget
                entry["stopped"] = "budget" if by_budget else "asha"
                why = (
                    f"the search's budget of {budget} experiment-steps was spent"
                    if by_budget
                    else "stopped early by the search's ASHA scheduler"
                )
                self.store.set_status(run_id, "cancelled", f"{why} after {run.episodes_done} ep.")
            self._save()

        def on_trial_error(
            self, iteration: int, trials: list[Any], trial: Any, **info: Any
        ) -> None:
            run_id = self._run(trial)
            self.trials[str(trial.config["trial"])]["stopped"] = "error"
            self._save()
            error = f"Ray Tune trial {trial.trial_id} failed after {MAX_FAILURES} retries"
            self.store.record(
                run_id, RunEnded("failed", self.store.get_run(run_id).episodes_done, error)
            )

    return RecordTrials()


def forget_deleted_checkpoints(trial: Any) -> list[str]:
    """Drop from a trial's Tune checkpoint list the checkpoints no longer on its storage;
    their names. A driver killed between deleting a trial's older checkpoint
    (``num_to_keep``) and saving its experiment state leaves that state listing it.
    Restored so, Tune deletes it again at the trial's next checkpoint, fails ("Error
    handling checkpoint ... Path not found", an ERROR with a traceback, Ray 2.61) and skips
    the rest of its bookkeeping, its checkpoint index among it: the trial's next restore
    would then number its checkpoints from one behind, into a directory still in use.
    Called as each trial's actor starts, before it restores or trains. Reads Ray's
    checkpoint manager's list (private; pinned Ray); anything else it leaves alone."""
    from pyarrow.fs import FileType  # type: ignore[import-untyped]

    manager: Any = getattr(getattr(trial, "run_metadata", None), "checkpoint_manager", None)
    listed = getattr(manager, "_checkpoint_results", None)
    if not isinstance(listed, list):
        return []
    gone = []
    for result in listed:
        checkpoint = getattr(result, "checkpoint", None)
        if checkpoint is None:
            continue
        info = checkpoint.filesystem.get_file_info(checkpoint.path)
        if info.type == FileType.NotFound:
            gone.append(result)
    if gone:
        manager._checkpoint_results = [r for r in listed if r not in gone]
    return [Path(r.checkpoint.path).name for r in gone]


def make_stopper(budget: int | None, folder: Path) -> Any:
    """A Tune stopper that ends the whole search once its trials' experiment-steps together
    reach ``budget`` (each trial reports its own, cumulative; retried ones count once; the
    trials recorded in ``folder`` before this driver count from their last record)."""
    from ray.tune.stopper import Stopper

    class BudgetStopper(Stopper):
        def __init__(self) -> None:
            self.steps: dict[str, int] = {}
            self.read = False  # the record is read in the driver that runs, not when pickled

        def __getstate__(self) -> dict[str, Any]:  # Tune pickles its stopper
            return {"steps": self.steps, "read": False}

        def __call__(self, trial_id: str, result: dict[str, Any]) -> bool:
            if not self.read:
                self.steps = {**spent_steps(folder), **self.steps}
                self.read = True
            self.steps[str(result.get("trial", trial_id))] = int(result.get("experiment_steps", 0))
            return False

        def stop_all(self) -> bool:
            return budget is not None and sum(self.steps.values()) >= budget

    return BudgetStopper()


def make_scheduler(grace_period: int, reduction_factor: float, max_t: int) -> Any:
    """ASHA (Li et al. 2020) on the objective, its time the episodes a trial has trained."""
    from ray.tune.schedulers import ASHAScheduler

    return ASHAScheduler(
        time_attr="episode",
        metric="objective",
        mode="max",
        max_t=max_t + 1,  # a trial at its last episode is not "stopped": it ends
        grace_period=grace_period,
        reduction_factor=reduction_factor,
    )
