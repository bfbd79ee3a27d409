"""DDPG for P learners batched as one network (thesis Algorithms 2 and 3, ch. 8).

A learner is one experiment of flexible or normal DDPG, or one sub-agent of one experiment
of decentralized DDPG. Learners share nothing but tensors: each has its own weights (slice
p of every parameter), masks, replay contents and noise. Losses are summed over learners;
Adam is elementwise, so each learner's update is exactly the one it would get alone.

Actions inside the learner are normalised to [-1, 1] (the actor's tanh range); the task's
bounds are applied only when acting in the environment. Masks multiply everything the
networks see: the states, the actor's output before it reaches the critic, and the
critic's action input (thesis §4-1).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from flexrl_core.agents.base import learner_seed, resolve_device
from flexrl_core.config import ExperimentConfig
from flexrl_core.curriculum import Curriculum
from flexrl_core.nets import Actor, Critic
from flexrl_core.noise import OUNoise
from flexrl_core.optim import FusedAdam
from flexrl_core.replay import Batch


class UpdateMetrics(NamedTuple):
    critic_loss: Tensor  # (P,) mean squared TD error per learner
    actor_loss: Tensor  # (P,) −mean Q(s, π(s)) per learner


class LearnerLayout(NamedTuple):
    """How the P learners' networks are shaped (the static part of the curriculum)."""

    state_groups: np.ndarray  # (P, S) stage each state entry opens for the learner; -1 never
    action_groups: np.ndarray  # (P, A) likewise for actions
    action_columns: list[list[int]]  # actor columns as action indices


class LearnerPlan(NamedTuple):
    """What a run's learners are built from: their layout, seeds and critic width."""

    layout: LearnerLayout
    seeds: list[int]
    critic_hidden: int | None


def _zero_init_first_layer(groups: np.ndarray, column_groups: np.ndarray | None) -> torch.Tensor:
    """(P, C, n_in) True where a first-layer weight must start at zero.

    Thesis §4-1: weights from inputs not open in stage 0 start at zero. Thesis Fig. 3
    (multi-column actor): weights between an input and a column of another curriculum group
    start at zero too. ``column_groups`` (P, C) is None for a critic (no such rule there).
    """
    closed = groups != 0  # (P, n_in)
    if column_groups is None:
        return torch.from_numpy(closed[:, None, :])
    other = groups[:, None, :] != column_groups[:, :, None]  # (P, C, n_in)
    return torch.from_numpy(closed[:, None, :] | other)


class DDPGLearners:
    """Actor, critic, their targets and optimisers for P learners."""

    def __init__(
        self,
        config: ExperimentConfig,
        layout: LearnerLayout,
        seeds: list[int],
        device: torch.device,
        critic_hidden: int | None = None,
        segments: list[slice] | None = None,
    ) -> None:
        """``segments``: the rows of each run where learners of several runs share the set
        (:mod:`flexrl_core.agents.shared`): elementwise steps run per run, as alone."""
        spec = config.task_spec()
        P, S, A = len(seeds), spec.n_observations, spec.n_actions
        # what the learners were built from, for the twin critics and α of TD3 and SAC
        self.layout, self.seeds, self.critic_hidden = layout, seeds, critic_hidden
        self.segments = segments
        self.P, self.S, self.A, self.device = P, S, A, device
        self.gamma, self.tau, self.batch_size = config.gamma, config.tau, config.batch_size
        # Table A-6: hard target copies every N updates instead of soft tracking (0: soft)
        self.copy_every, self.updates = config.target_update_steps, 0
        self.preact_penalty = config.actor_preact_penalty
        # precision = "bf16": the update's matmuls (forward and backward) in bfloat16 through
        # autocast; parameters, gradients, Adam's moments, targets and losses stay float32
        # (mixed precision with float32 master weights). Not in the thesis (float32).
        self.precision = config.precision
        self._bf16 = config.precision == "bf16"
        cols = layout.action_columns
        column_groups = np.stack(
            [[min(layout.action_groups[p, a] for a in c) for c in cols] for p in range(P)]
        )  # (P, C): a column belongs to the earliest group of its actions
        self.actor = self._new_actor(
            config, layout, _zero_init_first_layer(layout.state_groups, column_groups)
        )
        self.critic = self._new_critic(config, layout, critic_hidden)
        # Each learner's weights come from its own seed, whatever P is.
        actor_gens = [torch.Generator().manual_seed(s * 2 + 0) for s in seeds]
        critic_gens = [torch.Generator().manual_seed(s * 2 + 1) for s in seeds]
        self.actor.net.reset_parameters(actor_gens)
        self.critic.net.reset_parameters(critic_gens)
        self.actor.to(device)
        self.critic.to(device)
        self.actor_target = _clone(self.actor)
        self.critic_target = _clone(self.critic)
        self._actor_params: list[Tensor] = list(self.actor.parameters())
        self._critic_params: list[Tensor] = list(self.critic.parameters())
        self._actor_target_params: list[Tensor] = list(self.actor_target.parameters())
        self._critic_target_params: list[Tensor] = list(self.critic_target.parameters())
        # No weight decay anywhere: it would move the zero weights of closed inputs.
        # Adam's elementwise maths in one fused kernel (it was ~40% of an update as a loop),
        # called without torch.optim's import of torch._dynamo (flexrl_core/optim.py)
        self.actor_opt = FusedAdam(self._actor_params, lr=config.actor_lr, segments=segments)
        self.critic_opt = FusedAdam(self._critic_params, lr=config.critic_lr, segments=segments)
        self._track = self._tracked(segments)
        self.state_mask = torch.ones(P, 1, S, device=device)
        self.action_mask = torch.ones(P, 1, A, device=device)
        # issue 15 (none of it acts with the defaults, the thesis's flexible DDPG):
        self._frozen: list[tuple[Tensor, Tensor, Tensor]] = []  # (param, keep, frozen part)
        self.distill_actor: torch.nn.Module | None = None  # kickstarting teacher
        self.distill_mask = torch.zeros(P, 1, A, device=device)
        self.distill_coef = 0.0  # a float, or (P,) where several runs share the set

    TRACK_ACTOR = True
    """Whether the actor has a target network that tracks it (SAC's has none)."""

    def _new_actor(
        self, config: ExperimentConfig, layout: LearnerLayout, zero_init: Tensor
    ) -> Actor:
        return Actor(
            self.P,
            self.S,
            layout.action_columns,
            config.actor_hidden,
            config.actor_layers,
            slope=config.leaky_slope,
            zero_init=zero_init,
        )

    def _new_critic(
        self, config: ExperimentConfig, layout: LearnerLayout, critic_hidden: int | None
    ) -> Critic:
        """A critic of ``config.critic``'s form; its weights are drawn by the caller."""
        input_groups = np.concatenate([layout.state_groups, layout.action_groups], axis=1)
        kind = config.critic
        hidden = critic_hidden or (
            config.critic_hidden if kind == "single" else config.critic_column_hidden
        )
        return Critic(
            self.P,
            self.S + self.A,
            torch.from_numpy(input_groups[0]),  # column structure is the same for all learners
            hidden,
            config.critic_layers,
            kind=kind,
            slope=config.leaky_slope,
            zero_init=_zero_init_first_layer(input_groups, None),
        )

    def _tracked(self, segments: list[slice] | None) -> list[tuple[list[Tensor], list[Tensor]]]:
        """(targets, params) pairs that the targets track, per run's rows too
        (``segments``), for the same reason as Adam's."""
        pairs = [(self._critic_target_params, self._critic_params)]
        if self.TRACK_ACTOR:
            pairs.insert(0, (self._actor_target_params, self._actor_params))
        cut = segments or [slice(None)]
        return [
            ([t[c] for t in targets], [p[c] for p in params])
            for targets, params in pairs
            for c in cut
        ]

    def inspected_modules(self) -> dict[str, torch.nn.Module]:
        """The networks an experiment's view copies (``inspection.experiment_view``)."""
        return {"actor": self.actor, "critic": self.critic}

    def q(self, states: Tensor, actions: Tensor) -> Tensor:
        """Q of masked states and normalised actions, with gradients (the inspectors')."""
        out: Tensor = self.critic(states, actions)
        return out

    @torch.no_grad()
    def explore(self, states: Tensor, noise: OUNoise) -> Tensor:
        """The behaviour policy (P, 1, S) -> (P, A): the deterministic action plus one
        step of each learner's OU noise, clipped to [-1, 1] and masked (thesis Alg. 2)."""
        return noisy_action(self, states, noise)

    @property
    def distill_coef(self) -> float | Tensor:
        """Kickstarting's weight: a float, or (P,) per learner where learners of several
        runs share the set. Set once an episode (``DDPGTrainer.schedule``), so whether any
        learner kickstarts is decided here, not in every update."""
        return self._distill_coef

    @distill_coef.setter
    def distill_coef(self, value: float | Tensor) -> None:
        self._distill_coef = value
        self._kicking = bool((value > 0).any()) if isinstance(value, Tensor) else value > 0

    @torch.no_grad()
    def freeze_critic_columns(self, below: int) -> None:
        """Freeze the critic's columns of curriculum groups < ``below`` at their present
        values, laterals into them included (``critic_freeze_earlier``; Rusu et al. 2016
        freeze earlier columns). Adam keeps moving a weight whose gradient turned zero (its
        momentum), so frozen entries are restored after every critic step instead."""
        groups = torch.tensor(self.critic.column_groups)
        trainable = (groups >= below).to(self.device)
        self._frozen = [
            (p, keep, p.detach() * (1.0 - keep))
            for p, keep in self.critic.net.column_masks(trainable)
            if not bool(keep.all())
        ]

    def start_distillation(self, previous_action_mask: np.ndarray) -> None:
        """Kickstarting (``distill_weight``): the actor as it is now becomes the teacher of
        the actions open in ``previous_action_mask`` (P, A)."""
        self.distill_actor = _clone(self.actor)
        self.distill_mask = torch.as_tensor(
            previous_action_mask, dtype=torch.float32, device=self.device
        )[:, None]

    def restore_distillation(self, actor_state: dict[str, Tensor], mask: Tensor) -> None:
        """The kickstarting teacher of a checkpoint (exact resume after a switch)."""
        self.distill_actor = _clone(self.actor)
        self.distill_actor.load_state_dict(actor_state)
        self.distill_mask = mask.to(self.device)

    def set_masks(self, state_mask: np.ndarray, action_mask: np.ndarray) -> None:
        """Per-learner masks, (P, S) and (P, A)."""
        self.state_mask = torch.as_tensor(state_mask, dtype=torch.float32, device=self.device)[
            :, None
        ]
        self.action_mask = torch.as_tensor(action_mask, dtype=torch.float32, device=self.device)[
            :, None
        ]

    @torch.no_grad()
    def act(self, states: Tensor) -> Tensor:
        """Deterministic masked policy: states (P, N, S) -> normalised actions (P, N, A)."""
        actions: Tensor = self.actor(states * self.state_mask)
        return actions * self.action_mask

    @torch.no_grad()
    def q_value(self, states: Tensor, actions: Tensor) -> Tensor:
        """Q of normalised actions: (P, N, S), (P, N, A) -> (P, N)."""
        q: Tensor = self.critic(states * self.state_mask, actions * self.action_mask)
        return q

    @torch.no_grad()
    def saturation(self, states: Tensor, threshold: float = 0.99) -> tuple[Tensor, Tensor]:
        """The actor's pre-tanh outputs z on states (P, N, S), over each learner's open
        actions: mean |z| (P,) and the fraction with |tanh z| > ``threshold`` (P,)."""
        z = self.actor.preactivation(states * self.state_mask).abs()  # (P, N, A)
        am = self.action_mask  # (P, 1, A)
        count = (am.sum(dim=(1, 2)) * states.shape[1]).clamp(min=1.0)  # (P,)
        mean_abs = (z * am).sum(dim=(1, 2)) / count
        saturated = ((z.tanh() > threshold).float() * am).sum(dim=(1, 2)) / count
        return mean_abs, saturated

    def update(self, batch: Batch) -> UpdateMetrics:
        """One DDPG update of every learner on its own minibatch (thesis Alg. 2).

        The batch was stored masked; masks are applied again so a batch from any source
        respects the current stage."""
        sm, am = self.state_mask, self.action_mask
        s, a, s2 = batch.states * sm, batch.actions * am, batch.next_states * sm
        # Separate autocast regions: autocast caches its bf16 copies of the weights until
        # the region ends, and the actor's loss must see the critic after its step.
        with self._mixed(), torch.no_grad():
            a2 = self.actor_target(s2) * am
            q2 = self.critic_target(s2, a2).float()
            y = batch.rewards + self.gamma * batch.not_done * q2
        critic_loss = self._critic_step(s, a, y)
        actor_loss = self._actor_step(s, am)
        self.updates += 1
        self._targets_step()
        return UpdateMetrics(critic_loss, actor_loss)

    def _critic_step(self, s: Tensor, a: Tensor, y: Tensor) -> Tensor:
        """The critic towards the targets ``y`` (P, B); its mean squared TD error (P,)."""
        with self._mixed():
            td = self.critic(s, a).float() - y  # (P, B)
            critic_loss: Tensor = td.pow(2).mean(dim=1)  # (P,)
        self.critic_opt.zero_grad(set_to_none=True)
        torch.autograd.backward(critic_loss.sum())
        self.critic_opt.step()
        self._restore_frozen()
        return critic_loss.detach()

    def _restore_frozen(self) -> None:
        if self._frozen:
            with torch.no_grad():
                for p, keep, frozen in self._frozen:
                    p.mul_(keep).add_(frozen)

    def _actor_step(self, s: Tensor, am: Tensor) -> Tensor:
        """The deterministic policy gradient step (thesis Alg. 2): −mean Q(s, π(s)) (P,)."""
        with self._mixed():
            z = self.actor.preactivation(s)  # (P, B, A), before the tanh
            q = self.critic(s, torch.tanh(z) * am).float()  # (P, B)
        actor_loss: Tensor = -q.mean(dim=1)
        self.actor_opt.zero_grad(set_to_none=True)
        # Only the actor's gradients are wanted; the critic is not touched here.
        extra = self._actor_extras(z, am, s)
        if extra is not None:
            torch.autograd.backward((actor_loss + extra).sum(), inputs=self._actor_params)
        else:
            torch.autograd.backward(actor_loss.sum(), inputs=self._actor_params)
        self.actor_opt.step()
        return actor_loss.detach()

    def _actor_extras(self, z: Tensor, am: Tensor, s: Tensor) -> Tensor | None:
        """The terms the actor's loss adds beyond the thesis (P,), or None: the
        pre-activation penalty and kickstarting, on the pre-tanh actions ``z``."""
        extra: Tensor | None = None
        if self.preact_penalty:
            # Keeps the actor out of tanh saturation (config.actor_preact_penalty, issue
            # 10): λ·mean z² over the open actions only, so masked columns get no gradient
            # and their zero weights stay zero. Reported actor_loss stays −Q.
            zf = z.float()
            extra = self.preact_penalty * (zf * am).pow(2).sum(dim=2).mean(dim=1)  # (P,)
        coef = self.distill_coef
        if self.distill_actor is not None and self._kicking:
            # Kickstarting (Schmitt et al. 2018): keep the actions learned in earlier
            # stages near the actor frozen at the switch, with a decaying weight.
            with torch.no_grad():
                teacher = self.distill_actor(s)  # (P, B, A)
            gap = (torch.tanh(z.float()) - teacher) * self.distill_mask
            kick = coef * gap.pow(2).sum(dim=2).mean(dim=1)  # (P,)
            extra = kick if extra is None else extra + kick
        return extra

    @torch.no_grad()
    def _targets_step(self) -> None:
        """The targets after update number ``self.updates``."""
        if self.copy_every:  # θ' ← θ every N updates (thesis Table A-6: 100)
            if self.updates % self.copy_every == 0:
                if self.TRACK_ACTOR:
                    torch._foreach_copy_(self._actor_target_params, self._actor_params)
                torch._foreach_copy_(self._critic_target_params, self._critic_params)
        else:  # θ' ← τ θ + (1 − τ) θ' (thesis Alg. 2)
            for targets, params in self._track:
                torch._foreach_lerp_(targets, params, self.tau)

    def _mixed(self) -> torch.autocast:
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self._bf16)

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.updates = int(state.get("updates", 0))  # absent in checkpoints before Table A-6

    def finite(self) -> Tensor:
        """(P,) True where every weight of the learner is finite."""
        ok = torch.ones(self.P, dtype=torch.bool, device=self.device)
        for p in (*self._actor_params, *self._critic_params):
            ok &= torch.isfinite(p).flatten(1).all(dim=1)
        return ok


# -- the experiment-level agent --------------------------------------------------------
class DDPGAgent:
    """The policy and critic of E experiments over the P batched learners; arrays are
    shaped (E, N, dim).

    Flexible and normal DDPG have one learner per experiment. Decentralized DDPG (thesis
    §3-3, §5, Fig. 7) has one learner per experiment and sub-task: learner (e, g) observes
    only the states and controls only the actions of sub-task g, and learns from reward
    component g; the experiment's action is the sum of its learners' (disjoint) masked
    actions. Both are the same batched DDPG with different masks: composition, not a
    second training loop."""

    LEARNERS: type[DDPGLearners] = DDPGLearners
    """The learners' class: DDPG's here; TD3's and SAC's agents (``agents/td3.py``,
    ``agents/sac.py``) are this agent with theirs."""

    def __init__(
        self,
        config: ExperimentConfig,
        device: torch.device | None = None,
        learners: DDPGLearners | None = None,
    ) -> None:
        """``learners``: this agent's rows of a learner set shared with other runs
        (:mod:`flexrl_core.agents.shared`, issue 24 §2); by default its own."""
        self.config = config
        self.spec = spec = config.task_spec()
        self.curriculum: Curriculum = config.build_curriculum()
        self.device = device or resolve_device(config.device)
        self.E = config.experiments
        sub = _subtasks(config)
        self.subtasks, self.reward_index = sub.names, sub.reward_index
        self._sub_s, self._sub_a = sub.states, sub.actions
        self.G = self._sub_s.shape[0]  # learners per experiment
        P = self.E * self.G
        self.plan = learner_plan(config)
        if learners is None:
            plan = self.plan
            learners = type(self).LEARNERS(
                config, plan.layout, plan.seeds, self.device, plan.critic_hidden
            )
        elif learners.P != P:
            raise ValueError(f"the agent has {P} learners, the learner rows given {learners.P}")
        self.learners = learners
        self.P = P
        low = torch.tensor(spec.action_low, dtype=torch.float32, device=self.device)
        high = torch.tensor(spec.action_high, dtype=torch.float32, device=self.device)
        self._scale, self._offset = (high - low) / 2, (high + low) / 2
        self.stage = -1
        self.set_stage(0)

    # -- stages and masks ---------------------------------------------------------------
    def stage_masks(self, stage: int) -> tuple[np.ndarray, np.ndarray]:
        st = self.curriculum.stages[stage]
        return st.state_mask, st.action_mask

    def set_stage(self, stage: int) -> None:
        s_mask, a_mask = self.stage_masks(stage)
        sm = np.tile(self._sub_s * s_mask, (self.E, 1))  # (P, S)
        am = np.tile(self._sub_a * a_mask, (self.E, 1))  # (P, A)
        self.learners.set_masks(sm, am)
        if self.config.critic_freeze_earlier:  # issue 15: earlier columns frozen
            self.learners.freeze_critic_columns(below=stage)
        self._action_mask = torch.as_tensor(a_mask, device=self.device)  # (A,), for act()
        self.stage = stage

    # -- experiments <-> learners -----------------------------------------------------
    def to_learners(self, x: Tensor) -> Tensor:
        """(E, N, D) -> (P, N, D): every learner of an experiment sees its data."""
        return x if self.G == 1 else x.repeat_interleave(self.G, dim=0)

    def to_experiments(self, actions: Tensor) -> Tensor:
        """(P, N, A) masked learner actions -> (E, N, A); sub-tasks' actions are disjoint."""
        if self.G == 1:
            return actions
        return actions.view(self.E, self.G, *actions.shape[1:]).sum(dim=1)

    def learner_rewards(self, reward: np.ndarray, components: np.ndarray) -> np.ndarray:
        """(E,), (E, C) -> (P,): the total reward, or each sub-agent's own component."""
        if self.reward_index is None:
            return reward
        return components[:, self.reward_index].reshape(-1)

    def scale(self, normalised: Tensor) -> Tensor:
        """[-1, 1] -> the task's action bounds."""
        return normalised * self._scale + self._offset

    def unscale(self, actions: Tensor) -> Tensor:
        return (actions - self._offset) / self._scale

    # -- public, numpy in and out ------------------------------------------------------
    def act(self, states: np.ndarray) -> np.ndarray:
        """Deterministic masked policy of the current stage: (E, N, S) -> (E, N, A), in the
        task's units. Masked actions are exactly 0 only when 0 lies mid-range, as it does in
        every task here."""
        x = self._as_tensor(states, self.spec.n_observations, "states")
        a = self.to_experiments(self.learners.act(self.to_learners(x)))
        return (self.scale(a) * self._action_mask).cpu().numpy()

    def q_value(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Q(s, a) under the current stage's masks: (E, N, S), (E, N, A) -> (E, N).

        For decentralized DDPG it is the sum of the sub-agents' values."""
        x = self._as_tensor(states, self.spec.n_observations, "states")
        a = self._as_tensor(actions, self.spec.n_actions, "actions")
        if x.shape[:2] != a.shape[:2]:
            raise ValueError(f"states {tuple(x.shape)} and actions {tuple(a.shape)} disagree")
        q = self.learners.q_value(self.to_learners(x), self.to_learners(self.unscale(a)))
        return q.view(self.E, self.G, -1).sum(dim=1).cpu().numpy()

    def _as_tensor(self, x: np.ndarray, dim: int, what: str) -> Tensor:
        arr = np.asarray(x, dtype=np.float32)
        if arr.ndim != 3 or arr.shape[0] != self.E or arr.shape[2] != dim:
            raise ValueError(f"{what} must be shaped (E={self.E}, N, {dim}), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{what} contain NaN or inf")
        return torch.from_numpy(arr).to(self.device)


class _Subtasks(NamedTuple):
    names: list[str]
    states: np.ndarray  # (G, S) 1 where sub-task g owns the state entry
    actions: np.ndarray  # (G, A)
    reward_index: np.ndarray | None  # (G,) reward component of each sub-task
    critic_hidden: int | None


def _subtasks(config: ExperimentConfig) -> _Subtasks:
    """Decentralized DDPG's sub-tasks (one learner each), or one that owns everything."""
    spec = config.task_spec()
    S, A = spec.n_observations, spec.n_actions
    if not config.is_decentralized:
        return _Subtasks([], np.ones((1, S), np.float32), np.ones((1, A), np.float32), None, None)
    # Sub-task g owns the entries its patterns match (thesis §3-3).
    names = list(spec.subtasks)
    sub_s = np.zeros((len(names), S), dtype=np.float32)
    sub_a = np.zeros((len(names), A), dtype=np.float32)
    for g, name in enumerate(names):
        owned = {n for p in spec.subtasks[name] for n in spec.match(p)}
        sub_s[g] = [n in owned for n in spec.observation_names]
        sub_a[g] = [n in owned for n in spec.action_names]
    reward_index = np.array([spec.reward_components.index(n) for n in names])
    # Table 4: a critic of 100 units in decentralized DDPG (and decentralized TD3 and SAC)
    return _Subtasks(names, sub_s, sub_a, reward_index, config.critic_column_hidden)


def learner_plan(config: ExperimentConfig) -> LearnerPlan:
    """The layout, seeds and critic width of ``config``'s learners (:class:`DDPGAgent`)."""
    curriculum = config.build_curriculum()
    sub = _subtasks(config)
    E, G = config.experiments, sub.states.shape[0]
    # Learner (e, g) is index e * G + g; its seed depends only on (seed + e, g), and
    # distinct pairs never share a seed, however many sub-tasks there are.
    seeds = [learner_seed(config.seed + e, g) for e in range(E) for g in range(G)]
    s_groups = np.where(np.tile(sub.states, (E, 1)) > 0, curriculum.state_groups(), -1)
    a_groups = np.where(np.tile(sub.actions, (E, 1)) > 0, curriculum.action_groups(), -1)
    layout = LearnerLayout(s_groups, a_groups, config.build_action_columns())
    return LearnerPlan(layout, seeds, sub.critic_hidden)


def noisy_action(learners: Any, states: Tensor, noise: OUNoise) -> Tensor:
    """``learners.act`` on (P, 1, S) plus one step of OU noise, clipped and masked (P, A):
    DDPG's behaviour policy, for its own learners and a shared set's rows alike."""
    a: Tensor = learners.act(states)[:, 0]  # (P, A) in [-1, 1]
    n = torch.from_numpy(noise.sample().astype(np.float32)).to(a.device)
    out: Tensor = (a + n).clamp_(-1.0, 1.0) * learners.action_mask[:, 0]
    return out


def _clone(module: torch.nn.Module) -> torch.nn.Module:
    import copy

    target = copy.deepcopy(module)
    for p in target.parameters():
        p.requires_grad_(False)
    return target
