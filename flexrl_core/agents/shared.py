"""Several runs' DDPG learners as one batched set (issue 24 §2).

The engine already trains P learners as one network (``agents/ddpg.py``): every learner is
a slice of every parameter, and nothing but the batched matmuls joins them. So the variants
of a study whose networks have the same shapes and whose updates fall at the same moments
can train as *one* set of learners: P = Σ over runs of the run's learners. Each run keeps
everything else of its own (tasks, replay memory, noise, curriculum masks, rewards,
evaluation, run record, checkpoints); only the learner set is shared.

How it works:
- :func:`shared_learners` builds one :class:`~flexrl_core.agents.ddpg.DDPGLearners` over the
  runs' learner layouts and seeds, in run order. A learner's initial weights come from its
  own seed, whatever P is, so each run starts from exactly the weights it would have alone.
- :class:`LearnerRows` stands in for a run's own learners: it reads and writes the run's
  rows (masks, checkpoints, finiteness), and routes every computation (acting, Q values,
  the update) to a :class:`Lockstep`.
- The runs train in threads. :meth:`Lockstep.serve`, in the calling thread, waits until every
  run still training has asked for the same operation, computes it once for all rows, and
  hands each run its rows of the result. A run that ends (finished, diverged, failed)
  leaves; the others go on, with zeros in its rows.

What must be equal for runs to share a set is :func:`batch_key`: the shapes, every
hyperparameter of the update, and the schedule (episodes, their length, switch and warm-up
episodes, evaluations), so that every run asks for the same operations in the same order and
Adam's one step count per tensor is every run's own. A run trained this way stores the same
numbers as alone, to the last bit (``tests/test_batched.py``; checked on a CPU, with one and
with two torch threads). On a GPU it is untested: cuBLAS may choose its batched-matmul
algorithm by the number of matrices, and then the numbers would be equal only up to
rounding.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from flexrl_core.agents.base import resolve_device
from flexrl_core.agents.ddpg import (
    DDPGAgent,
    DDPGLearners,
    LearnerLayout,
    LearnerPlan,
    _clone,
    learner_plan,
    noisy_action,
)
from flexrl_core.config import ExperimentConfig
from flexrl_core.noise import OUNoise


def batch_key(config: ExperimentConfig) -> tuple[Any, ...]:
    """Runs with equal keys can share one learner set: the same network shapes, the same
    update (its hyperparameters and precision) and the same schedule of updates, acts and
    evaluations. What may differ: seeds, curricula's masks (with a single critic), rewards
    (decentralized DDPG), noise, replay handling, teachers, kickstarting's weight."""
    curriculum = config.build_curriculum()
    critic_hidden = (
        config.critic_column_hidden
        if config.is_decentralized or config.critic != "single"
        else config.critic_hidden
    )
    # a multi-column critic's columns follow the curriculum's groups of its inputs
    columns = (
        None
        if config.critic == "single"
        else (tuple(curriculum.state_groups()), tuple(curriculum.action_groups()))
    )
    # updates begin once the memory holds a batch: right after a switch's warm-up for
    # every run when the warm-up fills one, else sooner where the memory was kept
    fills = config.warmup_episodes * config.episode_length() >= config.batch_size
    kept = None if fills else config.replay_at_switch != "clear"
    return (
        kept, min(config.buffer_size, config.episode_length()),  # saturation's sample
        config.task, config.episodes, config.episode_length(), config.warmup_episodes,
        tuple(s.start_episode for s in curriculum.stages), config.eval_interval,
        config.eval_starts, config.updates_per_step, config.batch_size,
        config.actor_hidden, config.actor_layers, config.leaky_slope,
        tuple(tuple(c) for c in config.build_action_columns()),
        config.critic, critic_hidden, config.critic_layers, columns,
        config.actor_lr, config.critic_lr, config.gamma, config.tau,
        config.target_update_steps, config.actor_preact_penalty, config.precision,
        config.critic_freeze_earlier, config.device, config.torch_threads,
        config.algorithm in ("ddpg", "decentralized"),
    )  # fmt: skip


def group_by_batch_key(configs: Sequence[ExperimentConfig]) -> list[list[int]]:
    """Indices of ``configs`` in groups of equal :func:`batch_key`, in first-seen order."""
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, c in enumerate(configs):
        groups.setdefault(batch_key(c), []).append(i)
    return list(groups.values())


def shared_learners(
    config: ExperimentConfig, plans: Sequence[LearnerPlan], device: torch.device
) -> DDPGLearners:
    """One learner set over ``plans`` (each run's :attr:`DDPGAgent.plan`), rows in order;
    ``config`` gives the hyperparameters, equal for all (:func:`batch_key`)."""
    first = plans[0].layout
    layout = LearnerLayout(
        np.concatenate([p.layout.state_groups for p in plans]),
        np.concatenate([p.layout.action_groups for p in plans]),
        first.action_columns,
    )
    seeds = [s for p in plans for s in p.seeds]
    ends = np.cumsum([len(p.seeds) for p in plans]).tolist()
    segments = [slice(a, b) for a, b in zip([0, *ends[:-1]], ends, strict=True)]
    return DDPGLearners(config, layout, seeds, device, plans[0].critic_hidden, segments)


class LaneAborted(BaseException):
    """Raised in a run's thread when its group stops (Ctrl-C, or a failed shared
    computation). A BaseException, as KeyboardInterrupt is, so that the training loop
    leaves the run resumable (``interrupted``) instead of ``failed``."""


class LockstepError(RuntimeError):
    """Runs of one group asked for different operations, or inputs of another shape: a
    bug, or a difference :func:`batch_key` does not know of."""


class LockstepStartError(LockstepError):
    """Runs of one group cannot start together: they are at different episodes, or not all
    resume exactly. Trained alone, each goes on from its own checkpoint."""


def _split(value: Any, rows: list[slice]) -> list[Any]:
    """Each run's rows of ``value``: a tensor (P, ...), a tuple of them, or None."""
    if value is None:
        return [None] * len(rows)
    if isinstance(value, Tensor):
        return [value[r] for r in rows]
    parts = [_split(v, rows) for v in value]
    make = type(value)._make if hasattr(type(value), "_make") else type(value)
    return [make(p[i] for p in parts) for i in range(len(rows))]


def _join(values: list[Any], sizes: list[int]) -> Any:
    """The rows of all runs as one value; a run that left (None) gets zeros."""
    live = next(v for v in values if v is not None)
    if isinstance(live, Tensor):
        for i, (v, n) in enumerate(zip(values, sizes, strict=True)):
            if v is not None and v.shape[0] != n:
                raise LockstepError(f"run {i} has {n} learners but gave {v.shape[0]} rows")
        return torch.cat(
            [
                v if v is not None else live.new_zeros((n, *live.shape[1:]))
                for v, n in zip(values, sizes, strict=True)
            ]
        )
    fields = [_join([None if v is None else v[k] for v in values], sizes) for k in range(len(live))]
    return type(live)._make(fields) if hasattr(type(live), "_make") else type(live)(fields)


class Lockstep:
    """Where the runs of one group meet for every computation on the shared learners."""

    def __init__(self, learners: DDPGLearners, sizes: list[int]) -> None:
        self.learners = learners
        self.sizes = sizes
        offsets = np.concatenate([[0], np.cumsum(sizes)]).tolist()
        self.rows = [slice(int(a), int(b)) for a, b in itertools.pairwise(offsets)]
        self._cv = threading.Condition()
        # held while a run writes shared state outside a computation (its checkpoint's
        # rows, its masks, a kickstarting teacher): state created on first use (Adam's
        # moments, the teacher's copy) must be created once, not once per run
        self.state_lock = threading.Lock()
        self._asked: dict[int, tuple[str, tuple[Any, ...]]] = {}
        self._answers: dict[int, Any] = {}
        self._live = set(range(len(sizes)))
        self._abort: BaseException | None = None
        self._ended = False  # serve() has returned: nobody computes any more
        self.calls = 0  # shared computations served

    # -- in a run's thread ----------------------------------------------------------------
    def call(self, lane: int, op: str, *args: Any) -> Any:
        """Ask for ``op`` on this run's rows; returns when every live run has asked."""
        with self._cv:
            if self._abort is not None:
                raise LaneAborted(str(self._abort)) from self._abort
            if self._ended:
                raise RuntimeError(
                    "the group these learner rows belonged to has ended; use the run's own "
                    "agent (TrainResult.agent, or flexrl_core.load_agent)"
                )
            self._asked[lane] = (op, args)
            self._cv.notify_all()
            while lane not in self._answers and self._abort is None:
                self._cv.wait()
            if lane not in self._answers:
                raise LaneAborted(str(self._abort)) from self._abort
            return self._answers.pop(lane)

    def leave(self, lane: int) -> None:
        with self._cv:
            self._live.discard(lane)
            self._asked.pop(lane, None)
            self._cv.notify_all()

    # -- in the thread that serves ----------------------------------------------------------
    def abort(self, why: BaseException) -> None:
        with self._cv:
            self._abort = why
            self._cv.notify_all()

    def serve(self) -> None:
        """Compute every operation the runs ask for, until all have left."""
        while True:
            with self._cv:
                while self._live and not self._live <= self._asked.keys():
                    self._cv.wait()
                if not self._live:
                    self._ended = True
                    return
                asked = {lane: self._asked.pop(lane) for lane in self._live}
            answers = self._compute(asked)
            with self._cv:
                self._answers.update(answers)
                self._cv.notify_all()

    def _compute(self, asked: dict[int, tuple[str, tuple[Any, ...]]]) -> dict[int, Any]:
        ops = {op for op, _ in asked.values()}
        if len(ops) != 1:
            by_run = ", ".join(f"run {i}: {op}" for i, (op, _) in sorted(asked.items()))
            raise LockstepError(f"the runs of a batched group are out of step ({by_run})")
        (op,) = ops
        if op == "start":  # every run must begin at the same episode, the same way
            starts = {args for _, args in asked.values()}
            if len(starts) != 1:
                raise LockstepStartError(
                    "the runs of a batched group must start at the same episode and update, "
                    "all resuming exactly or none; got (episode, exact, updates) "
                    f"{sorted(starts)}"
                )
            return dict.fromkeys(asked)
        n_args = len(next(iter(asked.values()))[1])
        for k in range(n_args):  # equal trailing shapes, else the runs differ
            first = next(iter(asked.values()))[1][k]
            if isinstance(first, Tensor):
                shapes = {tuple(args[k].shape[1:]) for _, args in asked.values()}
                if len(shapes) != 1:
                    raise LockstepError(f"{op}: the runs' inputs differ in shape: {shapes}")
        lanes = range(len(self.sizes))
        joined = [
            _join([asked[i][1][k] if i in asked else None for i in lanes], self.sizes)
            for k in range(n_args)
        ]
        result = getattr(self.learners, op)(*joined)
        self.calls += 1
        parts = _split(result, self.rows)
        return {i: parts[i] for i in asked}


class _RowsState:
    """A module's state dict restricted to rows (a kickstarting teacher's, for a checkpoint)."""

    def __init__(self, module: torch.nn.Module, rows: slice) -> None:
        self.module, self.rows = module, rows

    def state_dict(self) -> dict[str, Tensor]:
        return _rows_of(self.module.state_dict(), self.rows)


class _LockedRowsState(_RowsState):
    def __init__(self, module: torch.nn.Module, rows: slice, lock: threading.Lock) -> None:
        super().__init__(module, rows)
        self.lock = lock

    def state_dict(self) -> dict[str, Tensor]:
        with self.lock:
            return super().state_dict()


def _per_learner(key: str) -> bool:
    """Whether a network's state entry has a learner axis first (``nets.ColumnMLP``'s
    weights, biases, laterals and zero-init flags), not a structure all learners share
    (``connect``, lateral masks, the actor's ``flat_index``)."""
    return any(f".{k}." in f".{key}" for k in ("weights", "biases", "laterals")) or key.endswith(
        "zero_init"
    )


def _rows_of(state: dict[str, Tensor], rows: slice) -> dict[str, Tensor]:
    return {k: (v[rows] if _per_learner(k) else v).clone() for k, v in state.items()}


def _write_rows(module: torch.nn.Module, state: dict[str, Tensor], rows: slice) -> None:
    """A run's own network state into its rows of the shared ``module``."""
    ours = module.state_dict()
    if set(ours) != set(state):
        raise ValueError(f"the learner state has keys {sorted(state)}, the network {sorted(ours)}")
    with torch.no_grad():
        for k, v in state.items():
            dest = ours[k][rows] if _per_learner(k) else ours[k]
            if dest.shape != v.shape:
                raise ValueError(
                    f"{k}: the checkpoint's shape is {tuple(v.shape)}, the run's rows "
                    f"{tuple(dest.shape)}"
                )
            if _per_learner(k):
                dest.copy_(v)
            elif not torch.equal(dest, v.to(dest.device)):
                raise ValueError(f"{k}: the checkpoint's network structure differs")


class LearnerRows:
    """One run's rows of a shared learner set, in place of its own
    :class:`~flexrl_core.agents.ddpg.DDPGLearners` (what its agent and trainer use of it)."""

    def __init__(self, lockstep: Lockstep, lane: int) -> None:
        self.lockstep, self.lane = lockstep, lane
        self.shared = lockstep.learners
        self.rows = lockstep.rows[lane]
        self.P = lockstep.sizes[lane]
        self.S, self.A, self.device = self.shared.S, self.shared.A, self.shared.device
        self._distilling = False
        self._updates = 0  # the update count of this run's checkpoint, if it resumed

    # -- computations, in lockstep with the group -----------------------------------------
    def act(self, states: Tensor) -> Tensor:
        out: Tensor = self.lockstep.call(self.lane, "act", states)
        return out

    def q_value(self, states: Tensor, actions: Tensor) -> Tensor:
        out: Tensor = self.lockstep.call(self.lane, "q_value", states, actions)
        return out

    def explore(self, states: Tensor, noise: OUNoise) -> Tensor:
        """DDPG's behaviour policy on the run's rows (its own OU noise, its own masks)."""
        return noisy_action(self, states, noise)

    def saturation(self, states: Tensor) -> tuple[Tensor, Tensor]:
        out: tuple[Tensor, Tensor] = self.lockstep.call(self.lane, "saturation", states)
        return out

    def update(self, batch: Any) -> Any:
        return self.lockstep.call(self.lane, "update", batch)

    def start(self, episode: int, exact: bool) -> None:
        """Meet the group before the first episode: all must start alike (the same
        episode and update count, all resuming exactly or none)."""
        self.lockstep.call(self.lane, "start", episode, exact, self._updates)

    # -- this run's rows ------------------------------------------------------------------
    @property
    def state_mask(self) -> Tensor:
        return self.shared.state_mask[self.rows]

    @property
    def action_mask(self) -> Tensor:
        return self.shared.action_mask[self.rows]

    def set_masks(self, state_mask: np.ndarray, action_mask: np.ndarray) -> None:
        sh = self.shared
        with self.lockstep.state_lock:
            sh.state_mask[self.rows] = torch.as_tensor(state_mask, dtype=torch.float32)[:, None]
            sh.action_mask[self.rows] = torch.as_tensor(action_mask, dtype=torch.float32)[:, None]

    def freeze_critic_columns(self, below: int) -> None:
        # equal for every run of the group (batch_key), so freezing all rows is each run's
        with self.lockstep.state_lock:
            self.shared.freeze_critic_columns(below)

    def finite(self) -> Tensor:
        return self.shared.finite()[self.rows]

    @property
    def distill_coef(self) -> float:
        c = self.shared.distill_coef
        return float(c[self.rows][0]) if isinstance(c, Tensor) else c

    @distill_coef.setter
    def distill_coef(self, value: float) -> None:
        sh = self.shared
        with self.lockstep.state_lock:
            coef = sh.distill_coef
            coef = (
                coef.clone()
                if isinstance(coef, Tensor)
                else torch.full((sh.P,), float(coef), device=sh.device)
            )
            coef[self.rows] = value
            sh.distill_coef = coef  # through its setter: whether any row kickstarts

    @property
    def distill_actor(self) -> _RowsState | None:
        if not self._distilling or self.shared.distill_actor is None:
            return None
        return _LockedRowsState(self.shared.distill_actor, self.rows, self.lockstep.state_lock)

    @property
    def distill_mask(self) -> Tensor:
        return self.shared.distill_mask[self.rows]

    def start_distillation(self, previous_action_mask: np.ndarray) -> None:
        # the teacher is one module for the group, made once; each run copies its own
        # rows of the actor into it, so that no run's teacher (nor its checkpoint) changes
        # when another run switches
        sh = self.shared
        with self.lockstep.state_lock:
            if sh.distill_actor is None:
                sh.distill_actor = _clone(sh.actor)
            _write_rows(sh.distill_actor, _rows_of(sh.actor.state_dict(), self.rows), self.rows)
            sh.distill_mask[self.rows] = torch.as_tensor(
                previous_action_mask, dtype=torch.float32, device=sh.device
            )[:, None]
        self._distilling = True

    def restore_distillation(self, actor_state: dict[str, Tensor], mask: Tensor) -> None:
        sh = self.shared
        with self.lockstep.state_lock:
            if sh.distill_actor is None:
                sh.distill_actor = _clone(sh.actor)
            _write_rows(sh.distill_actor, actor_state, self.rows)
            sh.distill_mask[self.rows] = mask.to(sh.device)
        self._distilling = True

    def state_dict(self) -> dict[str, Any]:
        """This run's rows, in the layout of a run's own learners: a checkpoint written
        here resumes alone, and one written alone resumes here."""
        sh, rows = self.shared, self.rows
        with self.lockstep.state_lock:
            return self._state_dict(sh, rows)

    def _state_dict(self, sh: DDPGLearners, rows: slice) -> dict[str, Any]:
        return {
            "actor": _rows_of(sh.actor.state_dict(), rows),
            "critic": _rows_of(sh.critic.state_dict(), rows),
            "actor_target": _rows_of(sh.actor_target.state_dict(), rows),
            "critic_target": _rows_of(sh.critic_target.state_dict(), rows),
            "actor_opt": _adam_rows(sh.actor_opt, self.lane, rows),
            "critic_opt": _adam_rows(sh.critic_opt, self.lane, rows),
            "updates": sh.updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        sh, rows = self.shared, self.rows
        with self.lockstep.state_lock:
            for name in ("actor", "critic", "actor_target", "critic_target"):
                _write_rows(getattr(sh, name), state[name], rows)
            for name in ("actor_opt", "critic_opt"):
                _load_adam_rows(getattr(sh, name), state[name], self.lane, rows)
            # equal in every run of the group once all have loaded ("start" checks it)
            self._updates = sh.updates = int(state.get("updates", 0))


def _adam_rows(opt: Any, lane: int, rows: slice) -> dict[str, Any]:
    """A run's rows of a shared Adam's state, in the layout of a run's own."""
    state = opt.state_dict()
    return {
        "state": {
            i: {
                "step": opt.segment_steps(opt.params[i])[lane].clone(),
                "exp_avg": s["exp_avg"][rows].clone(),
                "exp_avg_sq": s["exp_avg_sq"][rows].clone(),
            }
            for i, s in state["state"].items()
        },
        "param_groups": state["param_groups"],
    }


def _load_adam_rows(opt: Any, state: dict[str, Any], lane: int, rows: slice) -> None:
    """A run's Adam moments and step counts into its rows (its segment), checked as a
    run's own Adam checks a state it loads."""
    ids = opt.check_state(state)
    saved = state["state"]
    with torch.no_grad():
        for p, i in zip(opt.params, ids, strict=True):
            if i not in saved:  # never stepped: no more in the other runs (same episode)
                continue
            ours = opt._state(p)
            opt.segment_steps(p)[lane].copy_(torch.as_tensor(saved[i]["step"]))
            for key in ("exp_avg", "exp_avg_sq"):
                dest = ours[key][rows]
                if dest.shape != saved[i][key].shape:
                    raise ValueError(
                        f"the Adam state's {key} of parameter {i} is "
                        f"{tuple(saved[i][key].shape)}, the run's rows {tuple(dest.shape)}"
                    )
                dest.copy_(saved[i][key])


def agents_sharing(
    configs: Sequence[ExperimentConfig], device: torch.device | None = None
) -> tuple[list[DDPGAgent], Lockstep]:
    """One :class:`DDPGAgent` per config, all on one shared learner set, and the
    :class:`Lockstep` their computations meet in. The configs must share a
    :func:`batch_key`."""
    if not configs:
        raise ValueError("no runs to train together")
    other = sorted({c.algorithm for c in configs} - {"ddpg", "decentralized"})
    if other:
        raise ValueError(
            f"only DDPG runs (algorithm ddpg or decentralized) can share a learner set, "
            f"not {', '.join(other)}"
        )
    keys = {batch_key(c) for c in configs}
    if len(keys) != 1:
        raise ValueError(
            "runs can share one learner set only with equal network shapes, update "
            "hyperparameters and schedules (agents.shared.batch_key)"
        )
    dev = device or resolve_device(configs[0].device)
    plans = [learner_plan(c) for c in configs]
    learners = shared_learners(configs[0], plans, dev)
    lockstep = Lockstep(learners, [len(p.seeds) for p in plans])
    agents = [
        DDPGAgent(c, device=dev, learners=LearnerRows(lockstep, i))  # type: ignore[arg-type]
        for i, c in enumerate(configs)
    ]
    return agents, lockstep


__all__: list[str] = [
    "LaneAborted",
    "LearnerRows",
    "Lockstep",
    "LockstepError",
    "LockstepStartError",
    "agents_sharing",
    "batch_key",
    "group_by_batch_key",
    "shared_learners",
]
