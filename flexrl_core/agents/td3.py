"""Flexible TD3 (Fujimoto, van Hoof & Meger 2018, "Addressing Function Approximation Error
in Actor-Critic Methods", Algorithm 1) for P learners batched as one network.

TD3 is DDPG with three changes, each here on top of :class:`DDPGLearners`, so everything
flexible stays as it is (masks on every input and output, weights from closed entries at
exactly zero, the multi-column actor, the critic in ``single``, ``multi_column`` or
``progressive`` form, the replay memory handling at a switch, batched E, bf16):

1. **Twin critics**: two Q-networks of the same form, each from its own seed; both learn
   towards one target built on the smaller of their two target values (clipped double Q).
2. **Target policy smoothing**: the target action is π'(s') plus Gaussian noise of σ̃ =
   ``target_noise`` clipped to ±``target_noise_clip`` (normalised units, [−1, 1]), masked
   like every action, so a closed action stays 0.
3. **Delayed policy updates**: the actor and all three targets move once every
   ``policy_delay`` critic updates.

The actor learns from Q1 alone, as in the paper. Exploration is Gaussian, N(0, 0.1) in
normalised units (the paper's §6.1): flexrl's OU noise with θ = 1 is exactly that, so the
TD3 presets set ``ou_theta = 1`` and ``ou_sigma = 0.1`` and the trainer is DDPG's.

Each learner's smoothing noise comes from its own generator (``update_rngs``), so a
learner's update does not depend on how many learners share the batch, and a checkpoint
carries the generators' states (exact resume).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from flexrl_core.agents.ddpg import (
    DDPGAgent,
    DDPGLearners,
    UpdateMetrics,
    _clone,
)
from flexrl_core.config import ExperimentConfig
from flexrl_core.config_learners import TD3Config
from flexrl_core.optim import FusedAdam
from flexrl_core.replay import Batch

_TWIN, _UPDATE = 7, 8  # seed streams: the second critic's weights, the update's noise


def stream_seed(seed: int, stream: int) -> int:
    """A 62-bit seed of stream ``stream`` of learner seed ``seed`` (``learner_seed``'s way)."""
    state = np.random.SeedSequence([seed, stream]).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(2))


class TwinCriticLearners(DDPGLearners):
    """DDPG's learners with a second critic (``critic2``) and its target, in the critic's
    optimiser; the twin value is the minimum of the two (TD3's and SAC's)."""

    def __init__(self, config: ExperimentConfig, *args: Any, **kwargs: Any) -> None:
        """DDPGLearners' arguments (config, layout, seeds, device, critic_hidden, segments)."""
        super().__init__(config, *args, **kwargs)
        seeds, segments = self.seeds, self.segments
        self.critic2 = self._new_critic(config, self.layout, self.critic_hidden)
        gens = [torch.Generator().manual_seed(stream_seed(s, _TWIN)) for s in seeds]
        self.critic2.net.reset_parameters(gens)
        self.critic2.to(self.device)
        self.critic2_target = _clone(self.critic2)
        self._critic_params = [*self._critic_params, *self.critic2.parameters()]
        self._critic_target_params = [
            *self._critic_target_params,
            *self.critic2_target.parameters(),
        ]
        self.critic_opt = FusedAdam(self._critic_params, lr=config.critic_lr, segments=segments)
        self._track = self._tracked(segments)
        self.update_rngs = [np.random.default_rng([s, _UPDATE]) for s in seeds]

    def inspected_modules(self) -> dict[str, torch.nn.Module]:
        return {**super().inspected_modules(), "critic2": self.critic2}

    def q(self, states: Tensor, actions: Tensor) -> Tensor:
        """min(Q1, Q2) of masked inputs, with gradients (the twin value inspectors read)."""
        return torch.minimum(self.critic(states, actions), self.critic2(states, actions))

    def normal(self, shape: tuple[int, ...]) -> Tensor:
        """Standard normal noise (P, *shape), each learner's from its own generator."""
        draws = np.stack([g.standard_normal(shape, dtype=np.float32) for g in self.update_rngs])
        return torch.from_numpy(draws).to(self.device)

    def _critic_step(self, s: Tensor, a: Tensor, y: Tensor) -> Tensor:
        """Both critics towards ``y``; the loss reported is their mean (P,)."""
        with self._mixed():
            td1 = self.critic(s, a).float() - y
            td2 = self.critic2(s, a).float() - y
            loss: Tensor = td1.pow(2).mean(dim=1) + td2.pow(2).mean(dim=1)  # (P,)
        self.critic_opt.zero_grad(set_to_none=True)
        torch.autograd.backward(loss.sum())
        self.critic_opt.step()
        self._restore_frozen()
        return loss.detach() / 2

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "critic2": self.critic2.state_dict(),
            "critic2_target": self.critic2_target.state_dict(),
            "update_rngs": [g.bit_generator.state for g in self.update_rngs],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.critic2.load_state_dict(state["critic2"])
        self.critic2_target.load_state_dict(state["critic2_target"])
        for g, st in zip(self.update_rngs, state["update_rngs"], strict=True):
            g.bit_generator.state = st


class TD3Learners(TwinCriticLearners):
    """Actor, twin critics, their targets and optimisers for P learners (TD3)."""

    def __init__(self, config: ExperimentConfig, *args: Any, **kwargs: Any) -> None:
        super().__init__(config, *args, **kwargs)
        self.section = config.td3 or TD3Config()

    @torch.no_grad()
    def q_value(self, states: Tensor, actions: Tensor) -> Tensor:
        """min(Q1, Q2) of normalised actions: the value TD3's target trusts."""
        return self.q(states * self.state_mask, actions * self.action_mask)

    def update(self, batch: Batch) -> UpdateMetrics:
        """One TD3 update of every learner (Fujimoto et al. 2018, Alg. 1): both critics;
        every ``policy_delay``-th update also the actor (from Q1) and the targets."""
        sm, am = self.state_mask, self.action_mask
        s, a, s2 = batch.states * sm, batch.actions * am, batch.next_states * sm
        t = self.section
        with torch.no_grad(), self._mixed():
            noise = (self.normal(tuple(a.shape[1:])) * t.target_noise).clamp_(
                -t.target_noise_clip, t.target_noise_clip
            )
            a2 = ((self.actor_target(s2) + noise).clamp(-1.0, 1.0)) * am
            q2 = torch.minimum(self.critic_target(s2, a2), self.critic2_target(s2, a2))
            y = batch.rewards + self.gamma * batch.not_done * q2.float()
        critic_loss = self._critic_step(s, a, y)
        self.updates += 1
        if self.updates % t.policy_delay:
            return UpdateMetrics(critic_loss, torch.full_like(critic_loss, float("nan")))
        actor_loss = self._actor_step(s, am)
        self._targets_step()
        return UpdateMetrics(critic_loss, actor_loss)


class TD3Agent(DDPGAgent):
    """The experiment-level agent of flexible and normal TD3: DDPG's, with TD3's learners
    (``q_value`` is the smaller twin's)."""

    LEARNERS = TD3Learners
