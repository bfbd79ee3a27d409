"""Flexible DDPG's trainer (thesis Algorithm 3), for E experiments at once.

For every stage of the curriculum: clear the replay memory, run warm-up episodes (policy +
noise, stored, no training), then train one update per environment step, evaluating every
``eval_interval`` episodes. Normal DDPG is the one-stage curriculum; decentralized DDPG is
the same loop over more learners (see ``agents/ddpg.py``'s :class:`DDPGAgent`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.agents.sac import SACAgent
from flexrl_core.agents.td3 import TD3Agent
from flexrl_core.config import ExperimentConfig
from flexrl_core.diagnostics import TAIL_TOL, evaluation_calibration, tail_horizon
from flexrl_core.evaluation import evaluate
from flexrl_core.events import EpisodeEnd, Evaluation, Event, RunStarted, StageSwitch
from flexrl_core.noise import OUNoise, scheduled_sigma
from flexrl_core.replay import ReplayMemory
from flexrl_core.tasks import make_task
from flexrl_core.tasks.teachers import make_teacher
from flexrl_core.trainers.registry import register_algorithm
from flexrl_core.training import DivergedError, StopSignal, TrainResult, drive_episodes

# Stream names for the per-experiment generators: rng([seed + e, STREAM, learner]).
_ENV, _EVAL, _NOISE, _REPLAY = 1, 2, 3, 4


class DDPGTrainer:
    """The state of one run: agent, replay, noise, tasks and generators."""

    def __init__(self, config: ExperimentConfig, agent: DDPGAgent | None = None) -> None:
        self.config = config
        if config.torch_threads:
            torch.set_num_threads(config.torch_threads)
        self.agent = agent or AGENTS[config.algorithm](config)
        E, G = self.agent.E, self.agent.G
        spec = self.spec = config.task_spec()
        seeds = [config.seed + e for e in range(E)]
        self.env_rngs = [np.random.default_rng([s, _ENV]) for s in seeds]
        self.eval_rngs = [np.random.default_rng([s, _EVAL]) for s in seeds]
        noise_rngs = [np.random.default_rng([s, _NOISE, g]) for s in seeds for g in range(G)]
        replay_rngs = [np.random.default_rng([s, _REPLAY, g]) for s in seeds for g in range(G)]
        dev = self.agent.device
        P = self.agent.P
        self.replay = ReplayMemory(
            P, config.buffer_size, spec.n_observations, spec.n_actions, replay_rngs, dev
        )
        self.noise = OUNoise(
            P,
            spec.n_actions,
            noise_rngs,
            mu=config.ou_mu,
            sigma=config.ou_sigma,
            theta=config.ou_theta,
        )
        self.task = make_task(config.task, E)
        # the thesis's evaluation starts, where a task has its own (the (θ, θ̇) pendulum at rest)
        self.eval_task = make_task(config.task, E * config.eval_starts, **spec.evaluation_kwargs)
        self.curriculum = self.agent.curriculum
        self.steps = config.episode_length()
        self.episode = 0  # next training episode
        # issue 15 (thesis §9 / ch. 11 recommendations); all off by default
        self.teacher = make_teacher(config.task) if config.teacher == "scripted" else None
        self.keep_replay = config.replay_at_switch != "clear"
        self.old_fraction = (
            (0.25 if config.replay_old_fraction is None else config.replay_old_fraction)
            if config.replay_at_switch == "mix"
            else None
        )
        # What the replay stores when a teacher acts or the memory outlives a stage: the
        # *executed* action and the *unmasked* states, with the current masks applied when a
        # batch is drawn (DDPGLearners.update masks every batch). Thesis §4-2 masks before
        # storing, and must then empty the memory at a switch because "the replay memory
        # still contains masked values from the old curriculum". A transition (s, a, r, s')
        # is only a sample of the dynamics for the action that was really sent: a teacher's
        # push stored as 0 would tell the critic, once that action opens, that doing nothing
        # moved the cart. Within a stage the masks hide the difference, so for the thesis's
        # setting (zero teacher, cleared memory) both choices train identically.
        self.store_unmasked = self.keep_replay or self.teacher is not None
        self._stage_start = 0  # first episode of the stage being trained
        self._sigma: float | np.ndarray = config.ou_sigma  # σ before the per-episode decay
        self._resume: dict[str, Any] | None = None  # a checkpoint's continuation state

    # -- checkpoints ----------------------------------------------------------------------
    def _generators(self) -> dict[str, list[np.random.Generator]]:
        return {
            "env": self.env_rngs,
            "eval": self.eval_rngs,
            "noise": self.noise.rngs,
            "replay": self.replay.rngs,
        }

    def state_dict(self) -> dict[str, Any]:
        """Everything the next episode depends on, so that a run continued from it trains
        exactly as if it had never stopped (issue 24): networks, targets, optimiser moments,
        update counters, every generator, and under ``resume`` what only a continuation
        needs: the replay memory and the kickstarting teacher. The OU processes restart at
        μ every episode and σ follows from the episode number (``schedule``), so between
        episodes there is no noise state to keep. The store writes ``resume`` only into the
        ``latest`` checkpoint (:meth:`flexrl_core.store.RunStore.save_checkpoint`)."""
        learners = self.agent.learners
        resume: dict[str, Any] = {"replay": self.replay.state_dict()}
        if learners.distill_actor is not None:
            resume["distill_actor"] = learners.distill_actor.state_dict()
            resume["distill_mask"] = learners.distill_mask.clone()
        return {
            "episode": self.episode,
            "stage": self.curriculum.stage(min(self.episode, self.config.episodes - 1)),
            "learners": learners.state_dict(),
            "rngs": {k: [g.bit_generator.state for g in v] for k, v in self._generators().items()},
            "resume": resume,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state``. With its ``resume`` part (a ``latest`` checkpoint) the
        run goes on bit for bit; without it (an evaluation or stage-end checkpoint, or one
        written before issue 24) the run re-enters its stage with an empty memory and
        warm-up episodes, as at a stage switch (thesis §4-2)."""
        self.agent.learners.load_state_dict(state["learners"])
        for key, rngs in self._generators().items():
            for g, st in zip(rngs, state["rngs"][key], strict=True):
                g.bit_generator.state = st
        self.episode = int(state["episode"])
        self.agent.set_stage(int(state["stage"]))
        self._resume = state.get("resume")

    @property
    def resumes_exactly(self) -> bool:
        """Whether the loaded state continues the run bit for bit (see ``load_state_dict``)."""
        return self._resume is not None or self.episode == 0

    # -- stages ---------------------------------------------------------------------------
    def enter_stage(self, stage: int, resume: dict[str, Any] | None = None) -> None:
        """Masks of ``stage`` everywhere; replay emptied (thesis §4-2). With ``resume`` (a
        checkpoint's continuation state, whose replay memory is loaded) the stage is
        re-entered mid-way instead: memory and kickstarting teacher go on, not begin anew."""
        self.agent.set_stage(stage)
        s_mask, a_mask = self.agent.stage_masks(stage)
        self.task.set_stage(stage, s_mask, a_mask)
        self.eval_task.set_stage(stage, s_mask, a_mask)
        learners = self.agent.learners
        self._stage_start = self.curriculum.stages[stage].start_episode
        if resume is not None:  # the replay memory is already loaded (``run``)
            if "distill_actor" in resume:
                learners.restore_distillation(resume["distill_actor"], resume["distill_mask"])
            self.schedule(self._stage_start)
            return
        if self.keep_replay and stage > 0:
            self.replay.mark_stage()  # issue 15: kept; masks applied at sampling
        else:
            self.replay.clear()
        cfg = self.config
        if cfg.distill_weight > 0 and stage > 0:  # kickstarting from the switch's actor
            prev = np.tile(self.agent.stage_masks(stage - 1)[1], (self.agent.P, 1))
            learners.start_distillation(prev)
        self.schedule(self._stage_start)

    def schedule(self, episode: int) -> None:
        """Per-episode settings of issue 15's methods: the per-action σ and the
        kickstarting weight, from the episodes since the stage began (warm-up counts 0)."""
        cfg = self.config
        t = episode - self._stage_start
        stage = self.agent.stage
        if cfg.noise_sigmas is not None:
            self._sigma = scheduled_sigma(
                cfg.noise_sigmas,
                self.curriculum.action_groups(),
                stage,
                t,
                start_sigma=cfg.ou_sigma,
                schedule=cfg.noise_schedule,
                decay_episodes=cfg.noise_decay_episodes,
            )
            self.noise.set_sigma(self._sigma * cfg.exploration_decay**episode)
        if cfg.distill_weight > 0:
            self.agent.learners.distill_coef = (
                cfg.distill_weight * float(np.exp(-t / cfg.distill_decay_episodes))
                if stage > 0
                else 0.0
            )

    # -- one episode ----------------------------------------------------------------------
    def run_episode(self, learn: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One episode of every experiment with exploration noise, stored in the replay;
        with ``learn`` one update per step once a batch is available.

        Returns (returns (E,), component returns (E, C), mean critic loss (P,))."""
        agent, learners, cfg = self.agent, self.agent.learners, self.config
        dev = agent.device
        s_mask, a_mask = agent.stage_masks(agent.stage)
        s_mask_t = torch.as_tensor(s_mask, device=dev)
        a_mask_t = torch.as_tensor(a_mask, device=dev)
        l_smask = learners.state_mask[:, 0]  # (P, S)
        E = agent.E
        returns = np.zeros(E)
        comps = np.zeros((E, len(self.spec.reward_components)))
        loss_sum = torch.zeros(agent.P, device=dev)
        n_updates = 0
        # σ of this episode: issue 15's per-action schedule (``schedule``) or ``ou_sigma``,
        # decayed per episode (thesis Table A-6: x0.98; 1 keeps Table 4's σ). The two
        # compose: setting ``ou_sigma`` here once overrode the schedule, so that low-noise
        # presets trained exactly as the thesis's flexible DDPG.
        self.noise.set_sigma(self._sigma * cfg.exploration_decay**self.episode)
        self.noise.reset(self.steps)
        obs = self.task.reset(self.env_rngs)
        raw = torch.from_numpy(obs.astype(np.float32)).to(dev)  # (E, S), unmasked
        s = raw * s_mask_t  # (E, S)
        s_l = agent.to_learners(s) * l_smask  # (P, S)
        unmasked = self.store_unmasked  # only with algorithm "ddpg" (config): P == E
        for _ in range(self.steps):
            a_l = learners.explore(s_l[:, None], self.noise)  # (P, A) in [-1, 1], masked
            a_e = agent.to_experiments(a_l[:, None])[:, 0] * a_mask_t  # (E, A)
            if self.teacher is not None:
                # thesis §9 / ch. 11: a teacher drives the actions not yet controlled
                taught = torch.from_numpy(self.teacher(obs).astype(np.float32)).to(dev)
                a_e = a_e + taught * (1.0 - a_mask_t)  # (E, A), as executed
            obs, reward, components = self.task.step(
                agent.scale(a_e).cpu().numpy().astype(np.float64)
            )
            raw2 = torch.from_numpy(obs.astype(np.float32)).to(dev)
            s2 = raw2 * s_mask_t
            s2_l = agent.to_learners(s2) * l_smask
            r_l = torch.from_numpy(agent.learner_rewards(reward, components).astype(np.float32))
            # a true terminal (the quadcopter's crash) is not bootstrapped through; an ended
            # instance stands absorbing (reward 0), so its later transitions teach Q = 0 there
            ended = self.task.terminated()  # (E,) or None: time limits only
            not_done = None
            if ended is not None:
                alive = torch.from_numpy((~ended).astype(np.float32)).to(dev)[:, None]
                not_done = agent.to_learners(alive)[:, 0]  # (P,)
            if unmasked:  # executed action, unmasked states (see __init__)
                self.replay.add(raw, a_e, r_l.to(dev), raw2, not_done)
            else:
                self.replay.add(s_l, a_l, r_l.to(dev), s2_l, not_done)  # masked (Alg. 3)
            if learn and len(self.replay) >= cfg.batch_size:
                for _ in range(cfg.updates_per_step):
                    metrics = learners.update(self.replay.sample(cfg.batch_size, self.old_fraction))
                    loss_sum += metrics.critic_loss
                    n_updates += 1
            returns += reward
            comps += components
            s_l, raw = s2_l, raw2
        return returns, comps, (loss_sum / max(n_updates, 1)).cpu().numpy()

    def saturation(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean |pre-tanh| and saturated fraction of the actor on the last episode's states
        (the newest transitions in the replay memory), per experiment (E,) (issue 10)."""
        replay = self.replay
        n = min(self.steps, len(replay))
        idx = (replay._next - 1 - torch.arange(n, device=replay.states.device)) % replay.capacity
        z_abs, saturated = self.agent.learners.saturation(replay.states[:, idx])  # (P,) each
        E = self.agent.E
        return (
            z_abs.view(E, -1).mean(dim=1).cpu().numpy(),
            saturated.view(E, -1).mean(dim=1).cpu().numpy(),
        )

    def check_finite(self, episode: int, critic_loss: np.ndarray, returns: np.ndarray) -> None:
        """Raise :class:`DivergedError` naming the first experiment whose learner went NaN/inf."""
        G = self.agent.G
        bad_loss = ~np.isfinite(critic_loss)
        bad_weights = ~self.agent.learners.finite().cpu().numpy()
        bad_return = np.repeat(~np.isfinite(returns), G)
        for what, bad in (
            ("critic loss", bad_loss),
            ("network weights", bad_weights),
            ("episode return", bad_return),
        ):
            if bad.any():
                raise DivergedError(episode, int(np.argmax(bad)) // G, what)

    def evaluate_now(self, episode: int) -> Evaluation:
        cfg = self.config
        n = cfg.eval_starts
        rngs = [
            np.random.default_rng(seed)
            for rng in self.eval_rngs
            for seed in rng.integers(0, 2**63 - 1, size=n)
        ]
        # the critic's calibration needs the visits only where an episode is longer than
        # the discount horizon (else it is none, and nothing is recorded)
        record = self.steps >= tail_horizon(cfg.gamma, TAIL_TOL)
        result = evaluate(self.agent, self.eval_task, rngs, self.steps, record=record)
        none: list[float | None] = [None] * self.agent.E
        q_ratio, q_pearson = none, list(none)
        if result.visits is not None:
            q_ratio, q_pearson = evaluation_calibration(self.agent, result.visits)
        return Evaluation(
            episode=episode,
            stage=self.agent.stage,
            returns=result.returns.mean(axis=1).tolist(),
            returns_std=result.returns.std(axis=1).tolist(),
            components=result.components.mean(axis=1).tolist(),
            q_ratio=q_ratio,
            q_pearson=q_pearson,
        )

    def eval_due(self, episode: int) -> bool:
        cfg = self.config
        last_of_stage = episode + 1 == cfg.episodes or self.curriculum.is_switch(episode + 1)
        return (episode + 1) % cfg.eval_interval == 0 or last_of_stage

    # -- the loop -------------------------------------------------------------------------
    def run(
        self,
        emit: Callable[[Event], None],
        stop: StopSignal | None = None,
        after_episode: Callable[[DDPGTrainer, Evaluation | None], None] | None = None,
    ) -> TrainResult:
        cfg = self.config
        started = RunStarted(
            experiments=self.agent.E,
            episodes=cfg.episodes,
            stages=[s.start_episode for s in self.curriculum.stages],
            start_episode=self.episode,
        )
        fresh_stage = True  # a (re)started run needs its stage entered and warmed up

        def play(ep: int) -> EpisodeEnd:
            nonlocal fresh_stage
            stage = self.curriculum.stage(ep)
            resume, self._resume = self._resume, None
            if resume is not None:  # exact resume (issue 24)
                self.replay.load_state_dict(resume["replay"])
                if not self.curriculum.is_switch(ep):  # mid-stage: no warm-up either
                    self.enter_stage(stage, resume)
                    fresh_stage = False
            if fresh_stage or self.curriculum.is_switch(ep):
                self.enter_stage(stage)
                if self.curriculum.is_switch(ep):  # not on a resume mid-stage
                    emit(StageSwitch(episode=ep, stage=stage))
                for _ in range(cfg.warmup_episodes):  # thesis Alg. 3: warm-up
                    self.run_episode(learn=False)
                fresh_stage = False
            self.schedule(ep)
            returns, comps, loss = self.run_episode(learn=True)
            self.check_finite(ep, loss, returns)
            preact_abs, saturated = self.saturation()
            return EpisodeEnd(
                episode=ep,
                stage=stage,
                returns=returns.tolist(),
                components=comps.tolist(),
                critic_loss=loss.reshape(self.agent.E, -1).sum(axis=1).tolist(),
                preact_abs=preact_abs.tolist(),
                saturated=saturated.tolist(),
            )

        return drive_episodes(self, self.agent, started, play, emit, stop, after_episode)


AGENTS: dict[str, type[DDPGAgent]] = {
    "ddpg": DDPGAgent,
    "decentralized": DDPGAgent,
    "td3": TD3Agent,  # Fujimoto et al. 2018: DDPG's loop, TD3's learners (agents/td3.py)
    "sac": SACAgent,  # Haarnoja et al. 2018: explores by its own policy (agents/sac.py)
}
"""The agent of each algorithm this trainer trains: the loop is DDPG's for all."""


def _agent_of(cls: type[DDPGAgent]) -> Callable[[ExperimentConfig, torch.device], DDPGAgent]:
    def make(config: ExperimentConfig, device: torch.device) -> DDPGAgent:
        return cls(config, device=device)

    return make


for _name, _agent in AGENTS.items():
    register_algorithm(_name, trainer=DDPGTrainer, agent=_agent_of(_agent))
