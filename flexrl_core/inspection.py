"""Actor and critic surfaces over a grid of two state entries (thesis §9-1, Figs. 5-1, 5-4).

The thesis verified its agents by plotting "the actions ... against two input states, the
other input states held constant and controlled with sliders", and the critic "in a similar
manner" (§9-1); Figs. 5-1 and 5-4 are such plots for TwoCartpoles, with the remaining
inputs at zero, once more with cart 1's x moved to -1 — the way to see whether cart 2's
policy depends on cart 1's states. This module computes those surfaces; the 3D viewer
(``flexrl_app.viewer``) and the HTTP API draw them. Pure: numpy and the agent, no web imports.

Entries are named as the task names them (``cart1/x``, ``cart2/force``). A surface is one
experiment's function over an ``nx x ny`` grid, evaluated in one batched call with the grid
as the batch axis N. ``DDPGAgent.act`` evaluates all E experiments, so a surface of one
experiment at E = 15 would do 15 times the work; :func:`experiment_view` gives the agent of
that one experiment (same weights, same stage) and is what the surfaces evaluate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from functools import lru_cache
from typing import Any, Literal, NamedTuple

import numpy as np
import torch

from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.evaluation import Rollout, record_rollout
from flexrl_core.tasks import make_task
from flexrl_core.tasks import task_spec as task_spec_of
from flexrl_core.tasks.base import TaskSpec

SurfaceKind = Literal["actor", "critic"]

DEFAULT_SPAN = 2.0
"""Half-width of the default range of an unbounded entry (cart positions, velocities):
±2 spans the cartpole's rails (±1.8 m); a rollout's own span widens it."""
MAX_GRID = 401
"""Largest grid side; 401 x 401 is 160 801 evaluations, still one batched call."""
POLICY = "π(s)"


class Surface(NamedTuple):
    """One experiment's actor output or critic value over a grid of two entries."""

    x_name: str
    y_name: str
    x_values: np.ndarray  # (nx,)
    y_values: np.ndarray  # (ny,)
    z: np.ndarray  # (ny, nx): z[j, i] is the value at (x_values[i], y_values[j])
    z_name: str  # the action's name, or "Q(s, π(s))" / "Q(s, a)"
    experiment: int
    kind: SurfaceKind
    stage: int  # the agent's stage: its masks decide what the networks see
    fixed: dict[str, float]  # every other state entry (and held action) and its value
    unobserved: tuple[str, ...]  # axis entries masked out in this stage: z is flat along them


# -- ranges -------------------------------------------------------------------------------
def entry_range(spec: TaskSpec, name: str, states: np.ndarray | None = None) -> tuple[float, float]:
    """The default axis/slider range of an entry.

    Actions: the task's bounds. A declared angle (``spec.angles``): (−π, π). States with
    finite bounds (cosines, the reacher's angles): those bounds. Unbounded states:
    ±:data:`DEFAULT_SPAN`, widened to the span of ``states`` (T, S) — a rollout's
    observations — padded by 10 %.
    """
    if name in spec.action_names:
        i = spec.action_names.index(name)
        return float(spec.action_low[i]), float(spec.action_high[i])
    if name in spec.angles:
        return -float(np.pi), float(np.pi)
    i = _index(spec.observation_names, name, "state entry", spec)
    lo = spec.observation_low[i] if spec.observation_low is not None else -np.inf
    hi = spec.observation_high[i] if spec.observation_high is not None else np.inf
    if np.isfinite(lo) and np.isfinite(hi):
        return float(lo), float(hi)
    lo_d, hi_d = -DEFAULT_SPAN, DEFAULT_SPAN
    if states is not None and len(states):
        column = np.asarray(states, dtype=np.float64)[:, i]
        column = column[np.isfinite(column)]
        if column.size:
            pad = 0.1 * float(column.max() - column.min())
            lo_d = min(lo_d, float(column.min()) - pad)
            hi_d = max(hi_d, float(column.max()) + pad)
    lo = float(lo) if np.isfinite(lo) else lo_d
    hi = float(hi) if np.isfinite(hi) else hi_d
    return lo, hi


def rollout_ranges(
    spec: TaskSpec, states: np.ndarray, pad: float = 0.1
) -> dict[str, tuple[float, float]]:
    """Slider / axis ranges from recorded observations ``states`` (T, S), e.g. a
    checkpoint's rollouts (issue 13 item 4: the pole's angular velocity reaches ±40 rad/s
    where the default slides over ±2). Each entry's span in the data, padded by ``pad`` of
    it (at least ±0.05 around a constant), and kept within the entry's bounds where it has
    any. Declared angles (``spec.angles``) range over (−π, π]."""
    data = np.asarray(states, dtype=np.float64)
    out: dict[str, tuple[float, float]] = {}
    for i, name in enumerate(spec.observation_names):
        column = data[:, i][np.isfinite(data[:, i])] if len(data) else np.zeros(0)
        if not column.size:
            out[name] = entry_range(spec, name)
            continue
        lo, hi = float(column.min()), float(column.max())
        margin = max(pad * (hi - lo), 0.05)
        lo, hi = lo - margin, hi + margin
        b_lo = spec.observation_low[i] if spec.observation_low is not None else -np.inf
        b_hi = spec.observation_high[i] if spec.observation_high is not None else np.inf
        lo, hi = max(lo, float(b_lo)), min(hi, float(b_hi))
        out[name] = (lo, hi) if lo < hi else entry_range(spec, name)
    for angle in spec.angles:
        out[angle] = (-float(np.pi), float(np.pi))
    return out


def _action_scales(task_name: str) -> dict[str, tuple[float, str]]:
    """Action -> (task units per unit of the network's output, unit) (issue 13 item 4).

    An action the task calls 'normalised' drives a MuJoCo motor, which multiplies it by
    its gear: the force (N) of a slide joint's motor, the torque (N·m) of a hinge's. The
    gears are read from the task's own model with every action open (the Reacher's two
    links), so they cannot drift from the physics; motor i takes action i. Any other
    action is in task units already: scale 1, its declared unit."""
    spec = task_spec_of(task_name)
    if spec.action_scales is not None:
        return dict(spec.action_scales)
    out = {n: (1.0, spec.units.get(n, "")) for n in spec.action_names}
    if not any(u == "normalised" for _, u in out.values()):
        return out
    import mujoco  # only for the MuJoCo tasks

    task = make_task(task_name, 1)
    task.set_stage(0, np.ones(spec.n_observations), np.ones(spec.n_actions))
    xml = task.model_xml()
    if xml is None:  # pragma: no cover - a normalised action without a model
        return out
    from flexrl_core.tasks.mujoco import _compile  # the task's own cached compile

    model = _compile(xml)
    if model.nu != spec.n_actions:  # pragma: no cover - the tasks send action i to motor i
        raise RuntimeError(f"{task_name}: {model.nu} motors for {spec.n_actions} actions")
    for i, name in enumerate(spec.action_names):  # motor i takes action i (ctrl = actions)
        if out[name][1] != "normalised":
            continue
        joint = int(model.actuator_trnid[i, 0])
        slide = model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_SLIDE
        out[name] = (float(model.actuator_gear[i, 0]), "N" if slide else "N·m")
    return out


@lru_cache(maxsize=64)
def _action_scales_cached(task_name: str) -> tuple[tuple[str, float, str], ...]:
    return tuple((n, *v) for n, v in _action_scales(task_name).items())


def action_scales(task_name: str) -> dict[str, tuple[float, str]]:
    """Action -> (task units per unit of the network's output, unit): see
    :func:`_action_scales`; computed once per task."""
    return {n: (scale, unit) for n, scale, unit in _action_scales_cached(task_name)}


# -- one experiment's agent ---------------------------------------------------------------
Views = MutableMapping[int, DDPGAgent]
"""Where a caller keeps one agent's one-experiment views between calls (experiment ->
view), e.g. next to the agent in the dashboard's agent cache. Owned by the caller, never
module state: a view lives exactly as long as the holder of the agent keeps it."""


def experiment_view(agent: DDPGAgent, experiment: int, views: Views | None = None) -> DDPGAgent:
    """An agent with one experiment: ``agent``'s learners of ``experiment``, at its stage.

    Experiment e of a run is learners e*G .. e*G+G-1 (``DDPGAgent``), built from seed
    ``seed + e``; a one-experiment agent of seed ``seed + e`` has exactly those learners'
    shapes, so their actor and critic weights are copied across. The copy is made on every
    call (it is small next to a surface evaluation), so a view never goes stale while the
    agent trains. With ``views`` the view is built once and reused (building one costs more
    than a surface); without, a fresh one is built. (A natural method of ``DDPGAgent``; it
    lives here so that the engine stays as it is.)
    """
    _check_experiment(agent, experiment)
    own_view = getattr(agent, "experiment_view", None)  # chapter 2's agents make their own
    if own_view is not None:
        return own_view(experiment)  # type: ignore[no-any-return]
    if agent.E == 1:
        return agent
    view = views.get(experiment) if views is not None else None
    if view is None:
        seed = agent.config.seed + experiment
        config = agent.config.with_overrides(experiments=1, seed=seed)
        view = type(agent)(config, device=agent.device)  # TD3's and SAC's too
        if views is not None:
            views[experiment] = view
    G = agent.G
    rows = slice(experiment * G, (experiment + 1) * G)
    with torch.no_grad():
        own, theirs = agent.learners.inspected_modules(), view.learners.inspected_modules()
        for src_module, dst_module in ((own[k], theirs[k]) for k in own):
            dst = dst_module.state_dict(keep_vars=True)
            for key, src in src_module.state_dict(keep_vars=True).items():
                target = dst[key]
                if src.shape == target.shape:  # shared by all learners (column masks)
                    target.copy_(src)
                elif src.shape[0] == agent.P and src.shape[1:] == target.shape[1:]:
                    target.copy_(src[rows])  # per learner: (P, ...) -> (G, ...)
                else:  # pragma: no cover - a network layout this code does not know
                    raise RuntimeError(f"cannot take experiment {experiment}'s {key!r}")
    if view.stage != agent.stage:
        view.set_stage(agent.stage)
    return view


# -- surfaces -----------------------------------------------------------------------------
def actor_surface(
    agent: DDPGAgent,
    experiment: int,
    x: str,
    y: str,
    action: str,
    fixed: Mapping[str, float] | None = None,
    grid: int | tuple[int, int] = 41,
    x_range: tuple[float, float] | None = None,
    y_range: tuple[float, float] | None = None,
    views: Views | None = None,
) -> Surface:
    """The deterministic policy's ``action`` (task units) over state entries ``x`` and
    ``y``; every other state entry at ``fixed[name]`` (default 0). A value in ``fixed`` for
    ``x`` or ``y`` is ignored: the grid sets those. ``views``: see :func:`experiment_view`."""
    spec = agent.spec
    _check_experiment(agent, experiment)
    xc = _columns(spec, spec.observation_names, x, "x entry")
    yc = _columns(spec, spec.observation_names, y, "y entry")
    ai = _index(spec.action_names, action, "action", spec)
    _check_distinct(x, y, xc, yc, "state entries")
    base = _fixed_vector(spec.observation_names, fixed, "fixed")
    xs, ys = _axes(spec, x, y, grid, x_range, y_range)
    states = _grid(base, xc, yc, xs, ys)  # (N, S)
    view = experiment_view(agent, experiment, views)
    z = view.act(states[None])[0, :, ai]  # (N,)
    return Surface(
        x_name=x,
        y_name=y,
        x_values=xs,
        y_values=ys,
        z=z.reshape(len(ys), len(xs)).astype(np.float64),
        z_name=action,
        experiment=experiment,
        kind="actor",
        stage=agent.stage,
        fixed=_others(spec.observation_names, base, {c for c, _ in xc + yc}),
        unobserved=_unobserved(agent, [x, y]),
    )


def critic_surface(
    agent: DDPGAgent,
    experiment: int,
    x: str,
    y: str,
    action: str | Sequence[str] | None = None,
    fixed_states: Mapping[str, float] | None = None,
    fixed_actions: Mapping[str, float] | None = None,
    grid: int | tuple[int, int] = 41,
    x_range: tuple[float, float] | None = None,
    y_range: tuple[float, float] | None = None,
    views: Views | None = None,
) -> Surface:
    """The critic's value over entries ``x`` and ``y``.

    ``action=None``: Q(s, π(s)), the value of the policy's own action at every grid point.
    ``action`` a name (or a list of names): Q(s, a) with those actions held at
    ``fixed_actions[name]`` (default 0) and any others taken from π(s); name every action
    for a fully chosen a. ``x`` and ``y`` may be state entries or action entries (an action
    on an axis is held at the grid's value). Other state entries are at
    ``fixed_states[name]`` (default 0). ``views``: see :func:`experiment_view`.
    """
    spec = agent.spec
    _check_experiment(agent, experiment)
    S = spec.n_observations
    names = spec.observation_names + spec.action_names  # states then actions, as the critic
    xc = _columns(spec, names, x, "x entry")
    yc = _columns(spec, names, y, "y entry")
    _check_distinct(x, y, xc, yc, "entries")
    axis_cols = {c for c, _ in xc + yc}
    if action is None:
        held_names: list[str] = []
    elif isinstance(action, str):
        held_names = [action]
    else:
        held_names = list(action)
    held = {_index(spec.action_names, n, "action", spec) for n in held_names}
    held |= {i - S for i in axis_cols if i >= S}  # actions on an axis are held at the grid
    base_s = _fixed_vector(spec.observation_names, fixed_states, "fixed_states")
    base_a = _fixed_vector(spec.action_names, fixed_actions, "fixed_actions")
    stray = [
        n for n in (fixed_actions or {}) if spec.action_names.index(n) not in held
    ]  # names already checked by _fixed_vector
    if stray:
        raise ValueError(
            f"fixed_actions gives {', '.join(stray)}, which follow the policy; name them in "
            "`action` to hold them at that value"
        )
    xs, ys = _axes(spec, x, y, grid, x_range, y_range)
    inputs = _grid(np.concatenate([base_s, base_a]), xc, yc, xs, ys)  # (N, S + A)
    states, chosen = inputs[:, :S], inputs[:, S:]
    view = experiment_view(agent, experiment, views)
    if len(held) < spec.n_actions:  # some actions follow the policy: one batched act
        actions = view.act(states[None])[0]  # (N, A)
        cols = sorted(held)
        actions[:, cols] = chosen[:, cols]
    else:
        actions = chosen
    z = view.q_value(states[None], actions[None])[0]  # (N,)
    q = value_name(agent)
    if q == "V":  # a state-value network (an imported PPO's): the action is not read
        z_name = "V(s)"
    elif not held:
        z_name = f"{q}(s, {POLICY})"
    elif len(held) == spec.n_actions:
        z_name = f"{q}(s, a)"
    else:
        free = [spec.action_names[i] for i in range(spec.n_actions) if i not in held]
        z_name = f"{q}(s, a), {', '.join(free)} = {POLICY}"
    fixed = _others(spec.observation_names, base_s, axis_cols)
    fixed.update(
        {spec.action_names[i]: float(base_a[i]) for i in sorted(held) if i + S not in axis_cols}
    )
    return Surface(
        x_name=x,
        y_name=y,
        x_values=xs,
        y_values=ys,
        z=z.reshape(len(ys), len(xs)).astype(np.float64),
        z_name=z_name,
        experiment=experiment,
        kind="critic",
        stage=agent.stage,
        fixed=fixed,
        unobserved=_unobserved(agent, [x, y]),
    )


def value_name(agent: Any) -> str:
    """What the agent's ``q_value`` is, as the views name it: ``Q``; ``min(Q1, Q2)`` for
    the twin critics of TD3 and SAC (the value their targets trust, issue 39) and for an
    imported file's twins; ``V`` for an imported state-value network."""
    learners = getattr(agent, "learners", None)
    kind = getattr(learners, "critic_kind", None)
    if kind == "v":
        return "V"
    critic = getattr(learners, "critic", None)
    twins = getattr(learners, "critic2", None) is not None or len(getattr(critic, "nets", ())) > 1
    return "min(Q1, Q2)" if twins else "Q"


def q_bounds(agent: DDPGAgent) -> tuple[float, float]:
    """The range a stable critic stays in: the per-step reward range summed over an
    infinite discounted horizon, r / (1 − γ) (thesis §9-1: "within the range of the
    theoretical maximum action-value"). Infinite for γ = 1."""
    lo, hi = agent.spec.reward_range
    gamma = agent.config.gamma
    if gamma >= 1.0:
        return (-np.inf if lo < 0 else 0.0), (np.inf if hi > 0 else 0.0)
    return lo / (1.0 - gamma), hi / (1.0 - gamma)


# -- rollouts -----------------------------------------------------------------------------
def rollout_for(
    agent: DDPGAgent,
    experiment: int,
    seed: int,
    steps: int | None = None,
    views: Views | None = None,
) -> Rollout:
    """A recorded deterministic episode of ``experiment`` at the agent's stage, on a fresh
    one-instance task set to that stage (the Reacher rebuilds itself with the stage's
    links), from the start drawn with ``seed``.

    Rolled out on the experiment's one-experiment view (:func:`experiment_view`; ``views``
    as there), not on the batched agent: a step of the batched agent evaluates every
    experiment's networks to use one, 15 times the work at E = 15 (issue 41 §2: a 500-step
    TwoCartpoles rollout took 8.3 s). The view holds the same weights, so the episode is
    the same policy's."""
    _check_experiment(agent, experiment)
    view = experiment_view(agent, experiment, views)
    task = make_task(agent.config.task, 1)
    state_mask, action_mask = view.stage_masks(view.stage)
    task.set_stage(view.stage, state_mask, action_mask)
    length = steps or agent.config.episode_length()
    if view is agent:
        return record_rollout(agent, task, experiment, seed, length)
    return dataclasses.replace(record_rollout(view, task, 0, seed, length), experiment=experiment)


# -- helpers ------------------------------------------------------------------------------
def _check_experiment(agent: DDPGAgent, experiment: int) -> None:
    if isinstance(experiment, bool) or not isinstance(experiment, (int, np.integer)):
        raise ValueError(f"experiment must be an integer, got {experiment!r}")
    if not 0 <= experiment < agent.E:
        raise ValueError(f"experiment must be in [0, {agent.E}), got {experiment}")


def _index(names: Sequence[str], name: str, what: str, spec: TaskSpec) -> int:
    try:
        return list(names).index(name)
    except ValueError:
        raise ValueError(
            f"{what} {name!r} is not an entry of task {spec.name!r}; choose one of: "
            f"{', '.join(names)}"
        ) from None


def _fixed_vector(
    names: Sequence[str], values: Mapping[str, float] | None, what: str
) -> np.ndarray:
    out = np.zeros(len(names))
    for name, value in (values or {}).items():
        if name not in names:
            raise ValueError(f"{what}: {name!r} is not one of {', '.join(names)}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{what}: {name!r} must be a number, got {value!r}") from None
        if not np.isfinite(v):
            raise ValueError(f"{what}: {name!r} must be finite, got {value!r}")
        out[list(names).index(name)] = v
    return out


def _grid_shape(grid: int | tuple[int, int]) -> tuple[int, int]:
    sides = [grid, grid] if isinstance(grid, (int, np.integer)) else list(np.atleast_1d(grid))
    ok = len(sides) == 2 and all(
        isinstance(n, (int, np.integer)) and not isinstance(n, bool) and 2 <= n <= MAX_GRID
        for n in sides
    )
    if not ok:
        raise ValueError(
            f"grid must be an integer or (nx, ny), each in [2, {MAX_GRID}]; got {grid!r}"
        )
    return int(sides[0]), int(sides[1])


def _axis(
    spec: TaskSpec, name: str, n: int, given: tuple[float, float] | None, what: str
) -> np.ndarray:
    lo, hi = entry_range(spec, name) if given is None else (float(given[0]), float(given[1]))
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"{what} must be two finite numbers, low < high; got {given!r}")
    return np.linspace(lo, hi, n)


def _axes(
    spec: TaskSpec,
    x: str,
    y: str,
    grid: int | tuple[int, int],
    x_range: tuple[float, float] | None,
    y_range: tuple[float, float] | None,
) -> tuple[np.ndarray, np.ndarray]:
    nx, ny = _grid_shape(grid)
    return _axis(spec, x, nx, x_range, "x_range"), _axis(spec, y, ny, y_range, "y_range")


Columns = list[tuple[int, Callable[[np.ndarray], np.ndarray] | None]]
"""The input columns an axis sets, each with the function of the axis value it takes
(``None``: the value itself); a declared angle sets its cosine and its sine."""


def _columns(spec: TaskSpec, names: Sequence[str], name: str, what: str) -> Columns:
    if name in spec.angles:
        cos_name, sin_name = spec.angles[name]
        return [(list(names).index(cos_name), np.cos), (list(names).index(sin_name), np.sin)]
    return [(_index(names, name, what, spec), None)]


def _check_distinct(x: str, y: str, xc: Columns, yc: Columns, what: str) -> None:
    if x == y:
        raise ValueError(f"x and y are both {x!r}; choose two different {what}")
    if {c for c, _ in xc} & {c for c, _ in yc}:
        raise ValueError(f"x {x!r} and y {y!r} set the same entry; choose two different {what}")


def _grid(base: np.ndarray, xc: Columns, yc: Columns, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """(ny * nx, D) copies of ``base`` with the axes' columns over the grid, x fastest."""
    out = np.repeat(base[None].astype(np.float32), len(xs) * len(ys), axis=0)
    gx, gy = np.tile(xs, len(ys)), np.repeat(ys, len(xs))
    for cols, values in ((xc, gx), (yc, gy)):
        for col, fn in cols:
            out[:, col] = values if fn is None else fn(values)
    return out


def _others(names: Sequence[str], base: np.ndarray, skip: set[int]) -> dict[str, float]:
    return {n: float(base[i]) for i, n in enumerate(names) if i not in skip}


def _unobserved(agent: DDPGAgent, entries: list[str]) -> tuple[str, ...]:
    spec = agent.spec
    s_mask, a_mask = agent.stage_masks(agent.stage)
    out = []
    for name in entries:
        if name in spec.angles:  # observed when its cosine is
            open_ = s_mask[spec.observation_names.index(spec.angles[name][0])]
        elif name in spec.observation_names:
            open_ = s_mask[spec.observation_names.index(name)]
        else:
            open_ = a_mask[spec.action_names.index(name)]
        if not open_:
            out.append(name)
    return tuple(out)


__all__ = [
    "DEFAULT_SPAN",
    "MAX_GRID",
    "Surface",
    "SurfaceKind",
    "Views",
    "action_scales",
    "actor_surface",
    "critic_surface",
    "entry_range",
    "experiment_view",
    "q_bounds",
    "rollout_for",
    "rollout_ranges",
]
