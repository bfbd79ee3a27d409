"""Two numbers about a checkpoint's networks, from the states its own rollouts visit
(issue 21 §1, §2).

**Coupling index** (thesis Figs. 5-1, 5-4 and ch. 7 as a number): a matrix of actions x
state groups. Cell (a, g) is the mean over visited states of Σ_{i ∈ g} |∂π_a/∂s_i| for the
actor, or of Σ_{i ∈ g} |∂²Q/∂a ∂s_i| for the critic, and each row is divided by its sum
(rows of a closed action stay 0). Fig. 5-4 asks whether cart 2's force depends on cart 1's
states: that is row ``cart2/force``, column "cart1".

* Actor: exact, autograd through the batched networks, with the stage masks applied as
  the agent applies them (``states * state_mask`` in, ``actions * action_mask`` out).
* Critic: the networks are leaky-ReLU MLPs, so Q is piecewise linear and ∂²Q/∂a∂s is zero
  almost everywhere: the exact mixed derivative says nothing. We use a finite difference
  in the action and autograd in the state: ∂/∂s_i [(Q(s, a⁺) − Q(s, a⁻)) / (a⁺ − a⁻)] with
  a = π(s) (normalised), a± = a ± ``action_step`` clipped to [−1, 1] — the state gradient
  of the action's secant slope, i.e. how much the value of moving action a changes with
  s_i over a window of the action's range. Only the action is differenced (A·2 critic
  evaluations per state, not S·2).
* Masked entries: a closed state enters the networks multiplied by 0, so its derivative
  is exactly 0 (its first-layer weights are zero too, thesis §4-1): its coupling is 0 by
  construction, not a finding; a closed action's row is 0 and marked closed.
* Units: raw derivatives per unit of each state entry (a velocity in rad/s counts per
  rad/s); actions in the network's normalised units, which the per-action normalisation
  cancels anyway. ``weighting="spread"`` multiplies each entry's derivative by its standard
  deviation over the visited states (sensitivity to a typical change instead).

**Critic calibration**: Q(s_t, π(s_t)) against the discounted Monte-Carlo return G_t of the
deterministic policy from the same states. Episodes end at the time limit T, not in a
terminal state, so G_t = Σ_{k=t}^{T-1} γ^{k-t} r_k misses the tail γ^{T-t} V(s_T). Two
honest treatments (``tail``):

* ``"drop"`` (default): keep only states with at least H steps left, H the smallest
  integer with γ^H ≤ ``tail_tol`` (5 %: H = 299 at γ = 0.99), so the missing tail is at most
  ``tail_tol`` x (max |r| / (1 − γ)). The MC return stays independent of the critic.
* ``"bootstrap"``: every state, G_t + γ^{T-t} Q(s_T, π(s_T)). Uses the critic to fill the
  tail, so late states agree with it partly by construction; the figures are then flattering
  near the time limit.

Pure: numpy, torch and the agent; no web imports.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np
import torch
from torch import Tensor

from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.agents.imported import ImportedAgent
from flexrl_core.evaluation import EvalVisits
from flexrl_core.inspection import Views, _check_experiment, experiment_view
from flexrl_core.tasks import make_task

GroupBy = Literal["curriculum", "subtasks", "entries"]
Network = Literal["actor", "critic"]
Weighting = Literal["raw", "spread"]
Tail = Literal["drop", "bootstrap"]

ACTION_STEP = 0.1
"""Half-width of the critic's action difference, in normalised units (range [−1, 1])."""
MAX_STATES = 1024
"""Visited states a coupling index is averaged over at most (a fixed-seed sample)."""
TAIL_TOL = 0.05
MAX_POINTS = 500


class NoActorCriticError(ValueError):
    """The agent has no DDPG actor and critic (chapter 2's learners)."""


# -- visited states ---------------------------------------------------------------------
class Visits(NamedTuple):
    """Deterministic episodes of one experiment from several starts, batched."""

    experiment: int
    stage: int
    seeds: tuple[int, ...]
    states: np.ndarray  # (n, T + 1, S) unmasked observations
    actions: np.ndarray  # (n, T, A) sent to the task (task units)
    rewards: np.ndarray  # (n, T)


def visit(
    agent: DDPGAgent,
    experiment: int,
    seeds: Sequence[int],
    steps: int | None = None,
    views: Views | None = None,
) -> Visits:
    """The deterministic policy of ``experiment`` at the agent's stage from the starts drawn
    with ``seeds`` (as :func:`flexrl_core.inspection.rollout_for` draws them), all starts
    in one batched task and one-experiment agent (``experiment_view``)."""
    require_actor_critic(agent)
    _check_experiment(agent, experiment)
    if not seeds:
        raise ValueError("need at least one start seed")
    view = experiment_view(agent, experiment, views)
    n, T = len(seeds), steps or agent.config.episode_length()
    task = make_task(agent.config.task, n)
    state_mask, action_mask = agent.stage_masks(agent.stage)
    task.set_stage(agent.stage, state_mask, action_mask)
    obs = task.reset([np.random.default_rng(s) for s in seeds])  # (n, S)
    states, actions, rewards = [obs], [], []
    # DDPGAgent.act without its per-call checks and conversions (a third of a step here)
    out_mask = torch.as_tensor(action_mask, dtype=torch.float32, device=view.device)
    with torch.inference_mode():
        for _ in range(T):
            x = torch.from_numpy((obs * state_mask).astype(np.float32)).to(view.device)
            seen = view.to_learners(x[None]) * view.learners.state_mask  # (G, n, S)
            a_norm = view.to_experiments(view.learners.actor(seen) * view.learners.action_mask)
            a = (view.scale(a_norm) * out_mask)[0].cpu().numpy()  # (n, A), as act() does
            obs, reward, _ = task.step(a.astype(np.float64))
            states.append(obs)
            actions.append(a)
            rewards.append(reward)
    return Visits(
        experiment=experiment,
        stage=agent.stage,
        seeds=tuple(int(s) for s in seeds),
        states=np.stack(states, axis=1),
        actions=np.stack(actions, axis=1),
        rewards=np.stack(rewards, axis=1),
    )


def require_actor_critic(agent: object, critic: Literal["", "value", "q"] = "") -> DDPGAgent:
    """``agent`` as an actor and critic: DDPG's, or an imported policy's (issue 38 §3),
    which has an actor always and a critic where its file held one: ``critic="value"``
    needs Q(s, a) or V(s) (calibration), ``"q"`` needs Q(s, a) (the critic's coupling)."""
    if isinstance(agent, ImportedAgent):
        kind = agent.learners.critic_kind
        source = f"the imported {agent.meta['algorithm']} policy ({agent.meta['source']})"
        if critic and kind == "none":
            raise NoActorCriticError(f"{source} has no critic: no critic calibration or coupling")
        if critic == "q" and kind == "v":
            raise NoActorCriticError(
                f"{source} has a state-value network V(s), which does not read the action: "
                "no critic coupling (its calibration compares V(s) with the return)"
            )
        return agent  # type: ignore[return-value]  # DDPGAgent's interface, duck-typed
    if not isinstance(agent, DDPGAgent):
        algorithm = getattr(getattr(agent, "config", None), "algorithm", type(agent).__name__)
        raise NoActorCriticError(
            f"algorithm {algorithm!r} has no DDPG actor and critic: no coupling index or "
            "critic calibration"
        )
    return agent


# -- coupling index ---------------------------------------------------------------------
class Coupling(NamedTuple):
    """One experiment's coupling index: rows are actions, columns state groups."""

    network: Network
    experiment: int
    stage: int
    groups: list[str]  # column names
    members: list[list[str]]  # the state entries of each column
    action_names: list[str]
    matrix: np.ndarray  # (A, G) the index: each open row sums to 1
    raw: np.ndarray  # (A, G) before the row normalisation
    open_actions: list[bool]  # the stage controls the action
    states: int  # visited states averaged over
    weighting: Weighting
    method: str  # the derivative used, in words


def state_groups(agent: DDPGAgent, by: GroupBy) -> list[tuple[str, list[int]]]:
    """Named groups of state indices. ``curriculum``: the stage that first opens an entry
    (the curriculum's groups; one group without a curriculum; entries no stage opens are
    "never"). ``subtasks``: the task's sub-tasks (``cart1``, ``cart2``). ``entries``: each
    state entry alone."""
    spec = agent.spec
    names = spec.observation_names
    if by == "entries":
        return [(n, [i]) for i, n in enumerate(names)]
    if by == "subtasks":
        if not spec.subtasks:
            raise ValueError(f"task {spec.name!r} has no sub-tasks; group by curriculum or entries")
        out = []
        for sub, patterns in spec.subtasks.items():
            owned = {n for p in patterns for n in spec.match(p)}
            out.append((sub, [i for i, n in enumerate(names) if n in owned]))
        rest = [i for i in range(len(names)) if not any(i in m for _, m in out)]
        return out + ([("other", rest)] if rest else [])
    if by == "curriculum":
        groups = agent.curriculum.state_groups()  # (S,) stage that opens each entry, -1 never
        out = [
            (f"stage {g}", [int(i) for i in np.flatnonzero(groups == g)])
            for g in sorted(set(groups.tolist()))
            if g >= 0
        ]
        never = [int(i) for i in np.flatnonzero(groups < 0)]
        return out + ([("never", never)] if never else [])
    raise ValueError(f"groups must be curriculum, subtasks or entries, got {by!r}")


def coupling_index(
    agent: DDPGAgent,
    experiment: int,
    states: np.ndarray,
    by: GroupBy = "curriculum",
    network: Network = "actor",
    weighting: Weighting = "raw",
    action_step: float = ACTION_STEP,
    max_states: int = MAX_STATES,
    seed: int = 0,
    views: Views | None = None,
) -> Coupling:
    """The coupling index of ``experiment``'s actor or critic over ``states`` (N, S),
    unmasked observations (a checkpoint's visits), at the agent's stage; at most
    ``max_states`` of them, drawn with ``seed``. See the module docstring for the
    derivatives."""
    require_actor_critic(agent, "q" if network == "critic" else "")
    _check_experiment(agent, experiment)
    if network not in ("actor", "critic"):
        raise ValueError(f"network must be actor or critic, got {network!r}")
    if weighting not in ("raw", "spread"):
        raise ValueError(f"weighting must be raw or spread, got {weighting!r}")
    if not 0 < action_step <= 1:
        raise ValueError(f"action_step must be in (0, 1], got {action_step}")
    spec = agent.spec
    data = np.asarray(states, dtype=np.float32).reshape(-1, spec.n_observations)
    data = data[np.isfinite(data).all(axis=1)]
    if not len(data):
        raise ValueError("no finite states to average over")
    if len(data) > max_states:
        data = data[
            np.sort(np.random.default_rng(seed).choice(len(data), max_states, replace=False))
        ]
    groups = state_groups(agent, by)
    view = experiment_view(agent, experiment, views)
    x = torch.from_numpy(data).to(view.device)
    if network == "actor":
        jac = _actor_jacobian(view, x)
        method = "autograd |∂π_a/∂s_i| (normalised actions)"
    else:
        jac = _critic_cross(view, x, action_step)
        method = (
            f"|∂/∂s_i (Q(s, a+h) − Q(s, a−h)) / 2h| at a = π(s), h = {action_step} "
            "(normalised actions, clipped to [−1, 1]): autograd in s, finite difference in a"
        )
    mag = jac.abs().cpu().double().numpy()  # (A, N, S)
    if weighting == "spread":
        mag = mag * data.astype(np.float64).std(axis=0)
    per_entry = mag.mean(axis=1)  # (A, S)
    raw = np.stack([per_entry[:, idx].sum(axis=1) for _, idx in groups], axis=1)  # (A, G)
    total = raw.sum(axis=1, keepdims=True)
    index = np.divide(raw, total, out=np.zeros_like(raw), where=total > 0)
    _, action_mask = agent.stage_masks(agent.stage)
    return Coupling(
        network=network,
        experiment=experiment,
        stage=agent.stage,
        groups=[g for g, _ in groups],
        members=[[spec.observation_names[i] for i in idx] for _, idx in groups],
        action_names=list(spec.action_names),
        matrix=index,
        raw=raw,
        open_actions=[bool(m) for m in action_mask],
        states=len(data),
        weighting=weighting,
        method=method,
    )


def _actor_jacobian(view: DDPGAgent, x: Tensor) -> Tensor:
    """(A, N, S): ∂π_a/∂s of the experiment's masked policy (normalised actions), the sum
    of its learners' (disjoint) actions. One backward pass: action a reads its own copy of
    the states."""
    L = view.learners
    A, (N, S) = L.A, x.shape
    with torch.enable_grad():
        xs = x[None].repeat(A, 1, 1).requires_grad_(True)  # (A, N, S): copy a for action a
        flat = xs.reshape(1, A * N, S).expand(L.P, A * N, S)
        out = (L.actor(flat * L.state_mask) * L.action_mask).sum(dim=0)  # (A*N, A)
        picked = out.view(A, N, A).diagonal(dim1=0, dim2=2)  # (N, A): copy a's action a
        (grad,) = torch.autograd.grad(picked.sum(), xs)
    return grad


def _critic_cross(view: DDPGAgent, x: Tensor, h: float) -> Tensor:
    """(A, N, S): ∂/∂s of the secant slope (Q(s, a⁺_j) − Q(s, a⁻_j)) / (a⁺_j − a⁻_j) at
    a = π(s), for each action j; Q the experiment's (sum of its learners')."""
    L = view.learners
    A, (N, S) = L.A, x.shape
    with torch.no_grad():
        a = view.to_experiments(L.act(view.to_learners(x[None]))).squeeze(0)  # (N, A)
    plus, minus = (a + h).clamp(max=1.0), (a - h).clamp(min=-1.0)
    eye = torch.eye(A, dtype=torch.bool, device=x.device)[:, None, :]  # (A, 1, A)
    a_plus = torch.where(eye, plus[None], a[None])  # (A, N, A): action j moved up
    a_minus = torch.where(eye, minus[None], a[None])
    with torch.enable_grad():
        xs = x[None].repeat(A, 1, 1).requires_grad_(True)  # (A, N, S): copy j for action j
        s = torch.cat([xs, xs]).reshape(1, 2 * A * N, S).expand(L.P, 2 * A * N, S)
        acts = torch.cat([a_plus, a_minus]).reshape(1, 2 * A * N, A).expand(L.P, 2 * A * N, A)
        q = L.q(s * L.state_mask, acts * L.action_mask).sum(dim=0).view(2, A, N)
        width = (plus - minus).T  # (A, N)
        slope = (q[0] - q[1]) / width
        (grad,) = torch.autograd.grad(slope.sum(), xs)
    return grad


# -- critic calibration -----------------------------------------------------------------
class Calibration(NamedTuple):
    """Q(s, π(s)) against the discounted Monte-Carlo return over one experiment's visits."""

    experiment: int
    stage: int
    gamma: float
    tail: Tail
    horizon: int  # steps a kept state has left at least ("drop"), else 0
    tail_tol: float
    states: int  # states compared
    pearson: float | None  # None where Q or G is constant
    mean_q: float | None
    mean_return: float | None
    ratio: float | None  # mean Q / mean G; None where mean G is 0
    bias: float | None  # mean(Q − G)
    rmse: float | None
    points: np.ndarray  # (K, 4): seed index, t, Q, G — a fixed-seed sample of at most max_points


def tail_horizon(gamma: float, tail_tol: float) -> int:
    """The fewest steps H with γ^H ≤ ``tail_tol``: a truncated return with H steps left
    misses at most that fraction of max |r| / (1 − γ)."""
    if not 0 < tail_tol < 1:
        raise ValueError(f"tail_tol must be in (0, 1), got {tail_tol}")
    if gamma >= 1:
        raise ValueError("γ = 1: a truncated return's tail never becomes small; use bootstrap")
    if gamma <= 0:
        return 1
    return max(1, math.ceil(math.log(tail_tol) / math.log(gamma) - 1e-12))


def discounted_returns(
    rewards: np.ndarray, gamma: float, tail_values: np.ndarray | None = None
) -> np.ndarray:
    """G_t = Σ_{k≥t} γ^{k−t} r_k over the last axis of ``rewards`` (..., T), plus
    γ^{T−t} ``tail_values`` (...) where given (a bootstrap of the truncated tail)."""
    r = np.asarray(rewards, dtype=np.float64)
    out = np.empty_like(r)
    acc = np.zeros(r.shape[:-1]) if tail_values is None else np.asarray(tail_values, np.float64)
    for t in range(r.shape[-1] - 1, -1, -1):
        acc = r[..., t] + gamma * acc
        out[..., t] = acc
    return out


def calibration_stats(
    q: np.ndarray, g: np.ndarray
) -> tuple[float | None, float | None, float | None, float | None]:
    """(Pearson r, mean Q / mean G, mean(Q − G), RMSE) of paired values; None where
    undefined (no pairs, a constant side, a zero mean return)."""
    q, g = np.asarray(q, np.float64).ravel(), np.asarray(g, np.float64).ravel()
    if not q.size:
        return None, None, None, None
    pearson = None
    if q.std() > 0 and g.std() > 0:
        pearson = float(np.corrcoef(q, g)[0, 1])
    mean_g = float(g.mean())
    ratio = float(q.mean() / mean_g) if mean_g != 0 else None
    diff = q - g
    return pearson, ratio, float(diff.mean()), float(np.sqrt((diff**2).mean()))


def critic_calibration(
    agent: DDPGAgent,
    visits: Visits,
    tail: Tail = "drop",
    tail_tol: float = TAIL_TOL,
    max_points: int = MAX_POINTS,
    seed: int = 0,
    views: Views | None = None,
) -> Calibration:
    """Q(s_t, π(s_t)) against G_t over ``visits`` (of the agent at its stage); ``tail``:
    see the module docstring."""
    require_actor_critic(agent, "value")
    if tail not in ("drop", "bootstrap"):
        raise ValueError(f"tail must be drop or bootstrap, got {tail!r}")
    if visits.stage != agent.stage:
        raise ValueError(f"visits are of stage {visits.stage}, the agent is at {agent.stage}")
    gamma = agent.config.gamma
    view = experiment_view(agent, visits.experiment, views)
    n, T = visits.rewards.shape
    S = agent.spec.n_observations
    states = visits.states[:, :T].reshape(1, n * T, S)
    q = view.q_value(states, visits.actions.reshape(1, n * T, -1))[0].reshape(n, T)
    horizon = 0
    if tail == "bootstrap":
        last = visits.states[:, T][None]  # (1, n, S)
        q_last = view.q_value(last, view.act(last))[0]  # (n,)
        g = discounted_returns(visits.rewards, gamma, q_last)
        keep = np.ones((n, T), dtype=bool)
    else:
        horizon = tail_horizon(gamma, tail_tol)
        g = discounted_returns(visits.rewards, gamma)
        keep = np.broadcast_to(T - np.arange(T) >= horizon, (n, T))
    seeds_i, ts = np.nonzero(keep)
    qk, gk = q[seeds_i, ts], g[seeds_i, ts]
    pearson, ratio, bias, rmse = calibration_stats(qk, gk)
    points = np.stack([seeds_i, ts, qk, gk], axis=1).astype(np.float64)  # (K, 4)
    if len(points) > max_points:
        pick = np.random.default_rng(seed).choice(len(points), max_points, replace=False)
        points = points[np.sort(pick)]
    return Calibration(
        experiment=visits.experiment,
        stage=visits.stage,
        gamma=gamma,
        tail=tail,
        horizon=horizon,
        tail_tol=tail_tol,
        states=len(qk),
        pearson=pearson,
        mean_q=float(qk.mean()) if len(qk) else None,
        mean_return=float(gk.mean()) if len(gk) else None,
        ratio=ratio,
        bias=bias,
        rmse=rmse,
        points=points,
    )


def evaluation_calibration(
    agent: DDPGAgent,
    visits: EvalVisits,
    tail_tol: float = TAIL_TOL,
    chunk: int = 20_000,
) -> tuple[list[float | None], list[float | None]]:
    """The critic's calibration over one evaluation's episodes, per experiment (issue
    21 §2: recorded at every evaluation, so that overestimation is seen as it starts):
    (mean Q / mean G, Pearson r of Q and G). Q(s_t, π(s_t)) of the states the
    deterministic policy visited, G_t their discounted return with the tail dropped as in
    :func:`critic_calibration` (``"drop"``: only states with ≥ H steps left); None where
    an episode is shorter than H (e.g. the pendulum's 200 steps at γ = 0.99) or a
    statistic is undefined. All experiments in one batched critic pass per ``chunk``
    states."""
    require_actor_critic(agent)
    E, n, T, _ = visits.actions.shape
    gamma = agent.config.gamma
    horizon = tail_horizon(gamma, tail_tol)
    kept = T - horizon + 1  # t = 0 .. T - H: at least H steps left
    if kept <= 0:
        return [None] * E, [None] * E
    states = visits.states[:, :, :kept].reshape(E, n * kept, -1)
    actions = visits.actions[:, :, :kept].reshape(E, n * kept, -1)
    q = np.concatenate(
        [
            agent.q_value(states[:, i : i + chunk], actions[:, i : i + chunk])
            for i in range(0, n * kept, chunk)
        ],
        axis=1,
    )  # (E, n * kept)
    g = discounted_returns(visits.rewards, gamma)[:, :, :kept].reshape(E, n * kept)
    ratios, pearsons = [], []
    for e in range(E):
        pearson, ratio, _, _ = calibration_stats(q[e], g[e])
        ratios.append(ratio)
        pearsons.append(pearson)
    return ratios, pearsons


__all__ = [
    "ACTION_STEP",
    "MAX_POINTS",
    "MAX_STATES",
    "TAIL_TOL",
    "Calibration",
    "Coupling",
    "GroupBy",
    "Network",
    "NoActorCriticError",
    "Tail",
    "Visits",
    "Weighting",
    "calibration_stats",
    "coupling_index",
    "critic_calibration",
    "discounted_returns",
    "evaluation_calibration",
    "require_actor_critic",
    "state_groups",
    "tail_horizon",
    "visit",
]
