"""The episode loop of chapter 2's learners (thesis §2-4): no curriculum, no warm-up; a
training episode, an :class:`~flexrl_core.events.EpisodeEnd`, an evaluation every
``eval_interval`` episodes, and exploration decayed once per episode (Tables A-1..A-6).

It emits the same events and offers the run store the same hooks (``episode``,
``curriculum``, ``config``, ``state_dict``) as :class:`flexrl_core.trainers.ddpg.DDPGTrainer`, so
runs of these learners are recorded, checkpointed, resumed and shown like any other.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from flexrl_core.config import ExperimentConfig
from flexrl_core.curriculum import Curriculum
from flexrl_core.events import EpisodeEnd, Evaluation, Event, RunStarted
from flexrl_core.tasks import make_task
from flexrl_core.training import DivergedError, StopSignal, TrainResult, drive_episodes

# Stream names for the per-experiment generators, as flexrl_core.training's.
ENV, EVAL, EXPLORE = 1, 2, 3


class EpisodeLoop(abc.ABC):
    """One run of a chapter-2 learner over E experiments."""

    agent: Any  # the experiment-level agent (act / q_value on (E, N, dim))

    def __init__(self, config: ExperimentConfig, agent: Any) -> None:
        self.config = config
        self.spec = config.task_spec()
        self.agent = agent
        self.learners = agent.learners  # the batched learners; their state is checkpointed
        E = config.experiments
        self.task = make_task(config.task, E)
        self.eval_task = make_task(
            config.task, E * config.eval_starts, **self.spec.evaluation_kwargs
        )
        self.curriculum: Curriculum = config.build_curriculum()  # one stage: everything
        self.steps = config.episode_length()
        self.episode = 0  # next training episode
        seeds = [config.seed + e for e in range(config.experiments)]
        self.env_rngs = [np.random.default_rng([s, ENV]) for s in seeds]
        self.eval_rngs = [np.random.default_rng([s, EVAL]) for s in seeds]
        self.explore_rngs = [np.random.default_rng([s, EXPLORE]) for s in seeds]

    # -- what a learner provides ----------------------------------------------------------
    @abc.abstractmethod
    def run_episode(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One training episode of every experiment, learning as it goes.
        Returns (returns (E,), component returns (E, C), mean loss (E,))."""

    @abc.abstractmethod
    def evaluate(self, rngs: Sequence[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
        """Evaluation episodes from ``rngs`` (E x n, experiment-major): returns (E, n) and
        component returns (E, n, C)."""

    def learner_state(self) -> dict[str, Any]:
        state: dict[str, Any] = self.learners.state_dict()
        return state

    def load_learner_state(self, state: dict[str, Any]) -> None:
        self.learners.load_state_dict(state)

    def exploration(self, episode: int) -> float:
        """ε (or σ) of ``episode``: the initial value times the decay per episode."""
        return self.initial_exploration() * self.config.exploration_decay**episode

    def initial_exploration(self) -> float:
        return self.config.epsilon

    def extra_state(self) -> dict[str, list[Any]]:
        """More generators to checkpoint, by name."""
        return {}

    def resume_state(self) -> dict[str, Any]:
        """What only a continuation needs (a replay memory), written into the ``latest``
        checkpoint alone (issue 24: exact resume)."""
        return {}

    def load_resume_state(self, resume: dict[str, Any]) -> None:  # noqa: B027 (optional)
        """The inverse of :meth:`resume_state`."""

    # -- checkpoints ----------------------------------------------------------------------
    def _generators(self) -> dict[str, list[np.random.Generator]]:
        return {
            "env": self.env_rngs,
            "eval": self.eval_rngs,
            "explore": self.explore_rngs,
            **self.extra_state(),
        }

    def state_dict(self) -> dict[str, Any]:
        state = {
            "episode": self.episode,
            "stage": 0,
            "learners": self.learner_state(),
            "rngs": {k: [g.bit_generator.state for g in v] for k, v in self._generators().items()},
        }
        resume = self.resume_state()
        return {**state, "resume": resume} if resume else state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_learner_state(state["learners"])
        for key, rngs in self._generators().items():
            for g, st in zip(rngs, state["rngs"][key], strict=True):
                g.bit_generator.state = st
        self.episode = int(state["episode"])
        self._resumed_with_memory = "resume" in state
        if "resume" in state:
            self.load_resume_state(state["resume"])

    @property
    def resumes_exactly(self) -> bool:
        """Whether the loaded state continues the run bit for bit: from the start, with the
        resume part (a replay memory) loaded, or for a learner that keeps none."""
        loaded = getattr(self, "_resumed_with_memory", False)
        return self.episode == 0 or loaded or not self.resume_state()

    # -- evaluation -----------------------------------------------------------------------
    def evaluate_now(self, episode: int) -> Evaluation:
        n = self.config.eval_starts
        rngs = [
            np.random.default_rng(seed)
            for rng in self.eval_rngs
            for seed in rng.integers(0, 2**63 - 1, size=n)
        ]
        returns, components = self.evaluate(rngs)
        return Evaluation(
            episode=episode,
            stage=0,
            returns=returns.mean(axis=1).tolist(),
            returns_std=returns.std(axis=1).tolist(),
            components=components.mean(axis=1).tolist(),
        )

    def eval_due(self, episode: int) -> bool:
        cfg = self.config
        return (episode + 1) % cfg.eval_interval == 0 or episode + 1 == cfg.episodes

    # -- the loop -------------------------------------------------------------------------
    def run(
        self,
        emit: Callable[[Event], None],
        stop: StopSignal | None = None,
        after_episode: Callable[[Any, Evaluation | None], None] | None = None,
    ) -> TrainResult:
        cfg = self.config
        started = RunStarted(
            experiments=cfg.experiments,
            episodes=cfg.episodes,
            stages=[0],
            start_episode=self.episode,
        )

        def play(ep: int) -> EpisodeEnd:
            returns, comps, loss = self.run_episode()
            bad = ~np.isfinite(returns) | ~np.isfinite(loss)
            if bad.any():
                raise DivergedError(ep, int(np.argmax(bad)), "episode return or loss")
            return EpisodeEnd(
                episode=ep,
                stage=0,
                returns=returns.tolist(),
                components=comps.tolist(),
                critic_loss=loss.tolist(),
            )

        return drive_episodes(self, self.agent, started, play, emit, stop, after_episode)
