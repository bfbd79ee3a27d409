"""The run store: one data folder with an SQLite database (WAL mode) and checkpoint files.

Layout of a data folder (default ``./flexrl-data``, or ``$FLEXRL_DATA``)::

    flexrl.db                        runs, metrics, events, checkpoints (schema below)
    checkpoints/<run id>/*.pt        Trainer.state_dict() of one episode, torch.save'd

What is kept, and why:

- **runs**: the full config JSON, a status (``queued``, ``running``, ``finished``,
  ``cancelled``, ``failed``, ``diverged``, ``interrupted``), timestamps, the error text,
  and the pid + host + boot id + process start time of the process that trains it. A run
  left ``running`` whose process is gone (``kill -9``, a crash, a reboot) is marked
  ``interrupted`` whenever a store is opened.
- **metrics**: one row per (kind, episode, experiment): ``train`` rows hold the training
  return (with exploration noise) of one episode, ``eval`` rows the thesis's evaluation
  (mean and std over ``eval_starts`` randomised starts, Fig. 7/8 captions); both carry the
  stage and the per-component returns. Committed once per episode, so a killed run keeps
  every episode it finished.
- **events**: every training event in order, with a per-run sequence number; a stream
  resumes with :meth:`RunStore.events_after` from the last number it saw.
- **checkpoints**: ``latest`` (rolling, every episode by default: the resume point),
  ``eval-<episode>`` (the newest :data:`EVAL_CHECKPOINTS_KEPT`), ``stage-<k>-end`` (all
  kept) and, when asked for, older resume points ``resume-<episode>``. One file may carry
  several tags. Files are written to a temporary name, fsync'ed and renamed; the row (with
  size and SHA-256) is recorded only after the rename and verified on every load, so a
  crash never leaves a half-written checkpoint that reads as good.

A resume point holds everything the next episode depends on, the replay memory (its
filled part) included, so a resumed run continues bit for bit (issue 24). Evaluation and
stage-end checkpoints are kept for inspection and are written without the memory; a run
resumed from one of them (its resume point damaged) re-enters its stage with an empty
memory and warm-up episodes, as at a stage switch (thesis §4-2), and its ``resumed`` event
says ``exact: false``.


Modules: :mod:`~flexrl_core.store.schema` (tables, version, migrations),
:mod:`~flexrl_core.store.records` (what the store hands out, and its errors),
:mod:`~flexrl_core.store.runstore` (:class:`RunStore`), :mod:`~flexrl_core.store.files`
(atomic, verified checkpoint files), :mod:`~flexrl_core.store.liveness` (is a run's
process alive). The store knows records and files, not training: a run *in* a store
(create, resume, record events, checkpoint, load an agent) is :mod:`flexrl_core.runs`.
"""

from flexrl_core.store.checkpoints import EVAL_CHECKPOINTS_KEPT
from flexrl_core.store.records import (
    CheckpointError,
    CheckpointRecord,
    EvalSummary,
    EventRecord,
    MetricRow,
    RunRecord,
    StoreError,
    UnknownRunError,
)
from flexrl_core.store.runstore import DB_NAME, RunStore, default_data_dir
from flexrl_core.store.schema import RUN_STATUSES, SCHEMA_VERSION, STARTABLE, RunStatus

__all__ = [
    "DB_NAME",
    "EVAL_CHECKPOINTS_KEPT",
    "RUN_STATUSES",
    "SCHEMA_VERSION",
    "STARTABLE",
    "CheckpointError",
    "CheckpointRecord",
    "EvalSummary",
    "EventRecord",
    "MetricRow",
    "RunRecord",
    "RunStatus",
    "RunStore",
    "StoreError",
    "UnknownRunError",
    "default_data_dir",
]
