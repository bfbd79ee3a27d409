"""Flexible SAC (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications",
Algorithm 1, with the temperature α tuned automatically) for P learners batched as one
network.

The policy is a tanh-squashed Gaussian: the multi-column actor gives each action a mean
and a log σ (the columns drive twice as many outputs, the log σ of an action beside its
mean, so both heads follow the thesis's column and zero-initialisation rules), and the
deterministic action, which evaluation, rollouts, surfaces and the saturation chart read,
is tanh of the mean. Twin critics as TD3's (:class:`TwinCriticLearners`), no actor target.

Under a curriculum (issue 39, DESIGN's pitfall):
- both heads are masked: a closed action is exactly 0 and its weights stay zero;
- the log-probability sums over the *open* actions only, so a closed one adds neither
  log-probability nor entropy;
- the entropy target is ``target_entropy_per_action`` times the number of open actions
  (−|open actions|), set anew at each switch.
- **α at a switch is kept.** A new stage starts from the old policy (the thesis's
  principle), and α is part of it: its value balances the entropy of the actions already
  open against their Q. The target falls by one per newly opened action, whose own σ
  starts at exp(0) = 1 (its log σ weights start at zero), a high entropy, so α is pushed
  down as the policy narrows it, by the same rule that tuned it so far. Resetting α to
  ``init_alpha`` would instead weight entropy far above what the learned actions were
  tuned with, at once, and push the learned policy towards its widest.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from flexrl_core.agents.ddpg import DDPGAgent, LearnerLayout, UpdateMetrics
from flexrl_core.agents.td3 import TwinCriticLearners
from flexrl_core.config import ExperimentConfig
from flexrl_core.config_learners import SACConfig
from flexrl_core.nets import Actor
from flexrl_core.noise import OUNoise
from flexrl_core.optim import FusedAdam
from flexrl_core.replay import Batch

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
_EPS = 1e-6  # in log(1 − tanh(u)² + ε), as the authors' code and Stable-Baselines3 have it


class GaussianActor(Actor):
    """The multi-column actor with a log σ beside each action's mean: column c drives the
    means of its actions and their log σ (``2 * slots`` outputs). ``forward`` is the
    deterministic action tanh(mean), ``preactivation`` the mean, as for the DDPG actor."""

    def __init__(
        self,
        P: int,
        n_states: int,
        action_columns: list[list[int]],
        hidden: int,
        layers: int,
        *,
        slope: float,
        zero_init: Tensor,
        log_std_range: tuple[float, float],
    ) -> None:
        A = sum(len(c) for c in action_columns)
        doubled = [[*c, *(A + a for a in c)] for c in action_columns]
        super().__init__(P, n_states, doubled, hidden, layers, slope=slope, zero_init=zero_init)
        self.n_actions, self.log_std_range = A, log_std_range

    def heads(self, states: Tensor) -> tuple[Tensor, Tensor]:
        """states (P, B, S), masked -> mean and log σ (P, B, A), log σ clipped."""
        out = super().preactivation(states)
        A = self.n_actions
        low, high = self.log_std_range
        return out[..., :A], out[..., A:].clamp(low, high)

    def preactivation(self, states: Tensor) -> Tensor:
        return super().preactivation(states)[..., : self.n_actions]


def squash(mean: Tensor, log_std: Tensor, eps: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """A tanh-squashed Gaussian sample a = tanh(mean + σ ε) (P, B, A), masked, and its
    log-probability (P, B) summed over the open actions only (``mask``)."""
    u = mean + log_std.exp() * eps
    a = torch.tanh(u)
    log_p = -0.5 * eps.pow(2) - log_std - _HALF_LOG_2PI - torch.log(1.0 - a.pow(2) + _EPS)
    return a * mask, (log_p * mask).sum(dim=-1)


class SACLearners(TwinCriticLearners):
    """Gaussian actor, twin critics and their targets, and α, for P learners (SAC)."""

    TRACK_ACTOR = False  # SAC has no actor target: its target value samples π itself

    def __init__(self, config: ExperimentConfig, *args: Any, **kwargs: Any) -> None:
        """DDPGLearners' arguments (config, layout, seeds, device, critic_hidden, segments)."""
        super().__init__(config, *args, **kwargs)
        self.section = config.sac or SACConfig()
        P, device = self.P, self.device
        self.log_alpha = torch.full(
            (P,), math.log(self.section.init_alpha), device=device, requires_grad=True
        )
        self.alpha_opt = FusedAdam(
            [self.log_alpha], lr=self.section.alpha_lr, segments=self.segments
        )
        self.target_entropy = torch.zeros(P, device=device)
        self.set_masks(np.ones((P, self.S), np.float32), np.ones((P, self.A), np.float32))

    def _new_actor(
        self, config: ExperimentConfig, layout: LearnerLayout, zero_init: Tensor
    ) -> Actor:
        s = config.sac or SACConfig()  # called by DDPGLearners.__init__, before self.section
        return GaussianActor(
            self.P,
            self.S,
            layout.action_columns,
            config.actor_hidden,
            config.actor_layers,
            slope=config.leaky_slope,
            zero_init=zero_init,
            log_std_range=(s.log_std_min, s.log_std_max),
        )

    @property
    def alpha(self) -> Tensor:
        return self.log_alpha.detach().exp()

    def set_masks(self, state_mask: np.ndarray, action_mask: np.ndarray) -> None:
        super().set_masks(state_mask, action_mask)
        open_actions = self.action_mask[:, 0].sum(dim=1)  # (P,)
        self.target_entropy = self.section.target_entropy_per_action * open_actions

    @torch.no_grad()
    def q_value(self, states: Tensor, actions: Tensor) -> Tensor:
        """min(Q1, Q2) of normalised actions (SAC's soft Q, without the entropy term)."""
        return self.q(states * self.state_mask, actions * self.action_mask)

    @torch.no_grad()
    def explore(self, states: Tensor, noise: OUNoise) -> Tensor:
        """An action sampled from each learner's policy (P, A): SAC explores by its own
        stochastic policy, its ε from the learner's noise generator (no OU process)."""
        gaussian = self.actor
        assert isinstance(gaussian, GaussianActor)
        mean, log_std = gaussian.heads(states * self.state_mask)  # (P, 1, A)
        eps = np.stack([g.standard_normal(self.A, dtype=np.float32) for g in noise.rngs])
        eps_t = torch.from_numpy(eps).to(self.device)[:, None]
        action, _ = squash(mean.float(), log_std.float(), eps_t, self.action_mask)
        return action[:, 0]

    def update(self, batch: Batch) -> UpdateMetrics:
        """One SAC update of every learner (Haarnoja et al. 2018, Alg. 1): both critics
        towards the soft target, the actor by the reparameterised sample, then log α."""
        sm, am = self.state_mask, self.action_mask
        s, a, s2 = batch.states * sm, batch.actions * am, batch.next_states * sm
        gaussian = self.actor
        assert isinstance(gaussian, GaussianActor)
        B, A = s.shape[1], self.A
        alpha = self.alpha[:, None]  # (P, 1)
        with torch.no_grad(), self._mixed():
            mean2, log_std2 = gaussian.heads(s2)
            a2, log_p2 = squash(mean2.float(), log_std2.float(), self.normal((B, A)), am)
            q2 = torch.minimum(self.critic_target(s2, a2), self.critic2_target(s2, a2))
            y = batch.rewards + self.gamma * batch.not_done * (q2.float() - alpha * log_p2)
        critic_loss = self._critic_step(s, a, y)

        with self._mixed():
            mean, log_std = gaussian.heads(s)
            new, log_p = squash(mean.float(), log_std.float(), self.normal((B, A)), am)
            q = self.q(s, new).float()  # (P, B)
        actor_loss = (alpha * log_p - q).mean(dim=1)  # (P,)
        self.actor_opt.zero_grad(set_to_none=True)
        extra = self._actor_extras(mean, am, s)
        total = actor_loss if extra is None else actor_loss + extra
        torch.autograd.backward(total.sum(), inputs=self._actor_params)
        self.actor_opt.step()

        if self.section.learn_alpha:
            gap = (log_p.detach() + self.target_entropy[:, None]).mean(dim=1)  # (P,)
            alpha_loss = -(self.log_alpha * gap)
            self.alpha_opt.zero_grad(set_to_none=True)
            torch.autograd.backward(alpha_loss.sum(), inputs=[self.log_alpha])
            self.alpha_opt.step()
        self.updates += 1
        self._targets_step()
        return UpdateMetrics(critic_loss, actor_loss.detach())

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "alpha_opt": self.alpha_opt.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])

    def finite(self) -> Tensor:
        return super().finite() & torch.isfinite(self.log_alpha)


class SACAgent(DDPGAgent):
    """The experiment-level agent of flexible and normal SAC: ``act`` is the deterministic
    tanh(mean), ``q_value`` the smaller twin's."""

    LEARNERS = SACLearners
