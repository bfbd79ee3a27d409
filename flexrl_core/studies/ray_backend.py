"""Run a study's variants as Ray Tune trials (optional extra: ``pip install flexrl[ray]``).

One trial per variant: a function trainable wrapped in ``tune.with_resources`` from the
config's device and torch threads. The trial trains with no store of its own; it reports
its events back (``tune.report``) with a Tune checkpoint at every evaluation, every stage
end and every episode (``latest``), exactly where ``RunRecorder`` checkpoints. The driver
records the events and copies the checkpoints into *its* store (a Tune callback), so
metrics and checkpoints land in the driver's data folder and the dashboard shows them
live, whichever machine trains. A failed trial is retried from its last checkpoint
(``FailureConfig``); a study resumed after the driver died starts each trial from the
store's newest good checkpoint (passed in with ``tune.with_parameters``).
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from flexrl_core.config import parse_config
from flexrl_core.events import (
    CheckpointSaved,
    EpisodeEnd,
    Evaluation,
    Event,
    RunEnded,
    RunStarted,
    StageSwitch,
)
from flexrl_core.store import RunStore
from flexrl_core.studies.records import BackendContext, runtime_config

MAX_FAILURES = 2
_EVENT_TYPES: dict[str, type[Event]] = {
    cls.kind: cls
    for cls in (RunStarted, StageSwitch, EpisodeEnd, Evaluation, CheckpointSaved, RunEnded)
}
_STATE_FILE, _META_FILE = "state.pt", "meta.json"


def event_from_dict(data: dict[str, Any]) -> Event:
    """The inverse of ``Event.to_dict`` (events travel from trials to the driver as JSON)."""
    data = dict(data)
    cls = _EVENT_TYPES[data.pop("kind")]
    return cls(**data)


def checkpoint_tags(done: int, evaluated: bool, config_episodes: int, curriculum: Any) -> list[str]:
    """The tags ``RunRecorder.after_episode`` gives after ``done`` episodes (kept equal so a
    Ray-trained run's checkpoints read like an in-process one's)."""
    tags: list[str] = []
    if evaluated:
        tags.append(f"eval-{done - 1}")
    if done == config_episodes or curriculum.is_switch(done):
        tags.append(f"stage-{curriculum.stage(done - 1)}-end")
    tags.append("latest")
    return tags


def store_tune_checkpoint(store: RunStore, run_id: str, checkpoint: Any) -> None:
    """Copy a trial's Tune checkpoint into ``store`` as the run's checkpoints, with the
    events ``RunRecorder`` records (none for the rolling ``latest``). The driver's half of
    what ``_trial`` writes; the curriculum search's trials write the same files."""
    with checkpoint.as_directory() as folder:
        meta = json.loads((Path(folder) / _META_FILE).read_text())
        state = torch.load(Path(folder) / _STATE_FILE, weights_only=True)
    records = store.save_checkpoint(run_id, state, meta["episode"], meta["stage"], meta["tags"])
    for r in records:
        if r.tag != "latest":
            store.record(run_id, CheckpointSaved(r.episode, r.stage, r.tag, str(r.path)))


# -- the trial (runs in a Ray worker) -----------------------------------------------------
def _trial(
    params: dict[str, Any], configs: dict[str, dict[str, Any]], resume: dict[str, bytes]
) -> None:
    from ray import tune

    from flexrl_core.trainers.ddpg import DDPGTrainer

    variant = params["variant"]
    config = parse_config(configs[variant])
    trainer = DDPGTrainer(config)
    state = None
    ckpt = tune.get_checkpoint()  # set when Tune retries this trial after a failure
    if ckpt is not None:
        with ckpt.as_directory() as folder:
            state = torch.load(Path(folder) / _STATE_FILE, weights_only=True)
    elif resume.get(variant):
        state = torch.load(io.BytesIO(resume[variant]), weights_only=True)
    if state is not None:
        trainer.load_state_dict(state)
    pending: list[dict[str, Any]] = []

    def emit(event: Event) -> None:
        pending.append(event.to_dict())

    def after_episode(tr: DDPGTrainer, evaluation: Evaluation | None) -> None:
        done = tr.episode
        tags = checkpoint_tags(done, evaluation is not None, tr.config.episodes, tr.curriculum)
        with tempfile.TemporaryDirectory() as folder:
            torch.save(tr.state_dict(), Path(folder) / _STATE_FILE)
            episode = done - 1
            meta = {"episode": episode, "stage": tr.curriculum.stage(episode), "tags": tags}
            (Path(folder) / _META_FILE).write_text(json.dumps(meta))
            metrics = {"episode": done, "events": json.dumps(pending)}
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(folder))
        pending.clear()

    trainer.run(emit, None, after_episode)
    tune.report({"episode": trainer.episode, "events": json.dumps(pending), "done": True})


# -- the driver ---------------------------------------------------------------------------
def _make_callback(data_dir: Path, run_ids: dict[str, str]) -> Any:
    from ray import tune

    class RecordInStore(tune.Callback):
        """Events and checkpoints of every trial into the driver's store."""

        def __init__(self) -> None:
            self._store: RunStore | None = None

        def __getstate__(self) -> dict[str, Any]:  # Tune pickles its callbacks
            return {"_store": None}

        @property
        def store(self) -> RunStore:
            if self._store is None:
                self._store = RunStore(data_dir)
            return self._store

        def on_trial_result(
            self, iteration: int, trials: list[Any], trial: Any, result: dict[str, Any], **info: Any
        ) -> None:
            run_id = run_ids[trial.config["variant"]]
            for data in json.loads(result.get("events", "[]")):
                self.store.record(run_id, event_from_dict(data))

        def on_checkpoint(
            self, iteration: int, trials: list[Any], trial: Any, checkpoint: Any, **info: Any
        ) -> None:
            store_tune_checkpoint(self.store, run_ids[trial.config["variant"]], checkpoint)

        def on_trial_error(
            self, iteration: int, trials: list[Any], trial: Any, **info: Any
        ) -> None:
            run_id = run_ids[trial.config["variant"]]
            error = f"Ray Tune trial {trial.trial_id} failed after {MAX_FAILURES} retries"
            self.store.record(
                run_id, RunEnded("failed", self.store.get_run(run_id).episodes_done, error)
            )

    return RecordInStore()


def resources(config: Any) -> dict[str, float]:
    """A trial's resources from the config: its torch threads as CPUs (1 if unset), one
    GPU when it trains on CUDA (``auto`` on a driver that sees one)."""
    cpus = float(config.torch_threads or 1)
    gpu = config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available())
    return {"cpu": cpus, "gpu": 1.0 if gpu else 0.0}


def connect_ray(address: str) -> None:
    """A new local Ray on this process's cores (``auto`` without ``RAY_ADDRESS``), or the
    cluster at ``address``; nothing when Ray is already up (a test's, a notebook's). Ray
    itself is imported here: the caller has checked that it is installed. The local one is
    new even where a Ray head runs on this machine (``ray start --head``): Ray's own
    default would join it and refuse the core count."""
    import ray

    # a checkpoint per episode is the design (exact resume); Tune warns about it
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    if ray.is_initialized():
        return
    if address == "auto" and not os.environ.get("RAY_ADDRESS"):
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
        ray.init(
            address="local",
            num_cpus=cores or os.cpu_count(),
            include_dashboard=False,
            log_to_driver=False,
        )
    else:
        ray.init(address=address, log_to_driver=False)


class RayBackend:
    """``backend(runner, variants)`` for :meth:`flexrl_core.studies.runner.StudyRunner.run`."""

    name = "ray"

    def __init__(self, address: str = "auto") -> None:
        try:
            import ray  # noqa: F401
            from ray import tune  # noqa: F401
        except ImportError:
            from flexrl_core.studies.spec import StudyError

            raise StudyError(
                "--ray needs Ray Tune: pip install 'flexrl[ray]' (or 'ray[tune]')"
            ) from None
        self.address = address

    def __call__(self, runner: BackendContext, variants: list[str]) -> None:
        if not variants:
            return
        from ray import tune

        connect_ray(self.address)
        configs = {
            v: runtime_config(runner.configs[v], runner.device, runner.threads) for v in variants
        }
        run_ids = {v: runner.record["runs"][v] for v in variants}
        resume: dict[str, bytes] = {}
        with RunStore(runner.data_dir) as store:
            for v in variants:
                found = store.latest_good_checkpoint(run_ids[v])
                store.start_run(run_ids[v], resume_after=found[0].episode if found else None)
                if found:
                    buffer = io.BytesIO()
                    torch.save(found[1], buffer)
                    resume[v] = buffer.getvalue()
        first = next(iter(configs.values()))
        trainable = tune.with_resources(
            tune.with_parameters(
                _trial,
                configs={v: c.model_dump(mode="json") for v, c in configs.items()},
                resume=resume,
            ),
            resources(first),
        )
        storage = (runner.folder / "ray").resolve()
        tuner = tune.Tuner(
            trainable,
            param_space={"variant": tune.grid_search(variants)},
            tune_config=tune.TuneConfig(
                trial_name_creator=lambda t: t.config["variant"],
                trial_dirname_creator=lambda t: t.config["variant"],
            ),
            run_config=tune.RunConfig(
                name=runner.study_id,
                storage_path=str(storage),
                failure_config=tune.FailureConfig(max_failures=MAX_FAILURES),
                checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
                callbacks=[_make_callback(runner.data_dir, run_ids)],
                verbose=0,
            ),
        )
        try:
            tuner.fit()
        finally:
            with RunStore(runner.data_dir) as store:
                for v in variants:
                    if store.get_run(run_ids[v]).status == "running":
                        store.set_status(
                            run_ids[v],
                            "interrupted",
                            "the Ray trial stopped before the run ended; run the study "
                            "again to resume it from its latest checkpoint",
                        )
