"""It learns: normal DDPG on the flexible Reacher's two-link arm beats doing nothing (issue 10).

Before issue 10 DDPG ended *below* the zero-action policy on the Reacher, for two reasons
found in turn. First, Adam drove the actor's pre-tanh outputs to |z| ≈ 20-35 within a few
thousand updates (97 % of actions saturated at ±1), so the arm spun at full torque: fixed
by the actor's pre-tanh penalty (``ExperimentConfig.actor_preact_penalty``, default 0.01)
and the Reacher's offsets in units of the reward radius (``flexrl_core/tasks/reacher.py``).
Second, at γ = 0.99 the critic, chasing a learning actor, overestimated 3-9x with no
correlation left to the returns (``docs/reproduction/reacher-critic-isolation.json``):
fixed by the Reacher presets' γ = 0.95 (``flexrl_core/presets.py``), used here.

The oracle is independent of the agent: the zero-action policy's mean return, measured here
from 300 random starts of the real task (Table 1's start distribution) with the same
episode length. A reaching policy scores several times more; we ask that at least two of
three seeds score at least twice the zero-action return (measured: 22 per 200 steps; the
three seeds scored 74.8, 48.9 and 62.2 with γ = 0.95, against 2 of 3 above twice it, with
thin margins, at 0.99; 57 s of CPU outside pytest). Re-measured for issue 23 on a 2-core
AVX2 EPYC (seeds 0-5, the test's evaluation starts): 52.2, 52.9, 57.1, 43.1, 50.1, 45.5 at
20 episodes, against twice the zero action's 44; not fewer episodes: at 15, 46.6, 34.6,
57.1, 27.6, 40.2, 42.0. Nor narrower nets: with 32 actor / 64 critic units, 52.0, 53.2,
25.3, 42.1, 48.5, 34.3 at 20.

Settings are Table 4's (networks, batch, τ, OU noise) except γ and, to fit a CI budget, the
learning rates (1e-3 instead of 1e-4, as in the ``-quick`` presets) and the episodes
(20 of 200 steps, 4 s each, instead of the task's 1000): 4 000 steps per seed.
"""

import numpy as np
import pytest

from flexrl_core.config import ExperimentConfig
from flexrl_core.runs import train
from flexrl_core.tasks import make_task
from flexrl_core.trainers.ddpg import DDPGTrainer

STEPS = 200


def zero_action_return(steps: int, starts: int = 300) -> tuple[float, float]:
    """Mean and std of the all-zero action's return on the two-link Reacher."""
    task = make_task("reacher", starts)
    task.reset([np.random.default_rng([2024, i]) for i in range(starts)])
    total = np.zeros(starts)
    for _ in range(steps):
        total += task.step(np.zeros((starts, 2))).reward
    return float(total.mean()), float(total.std())


@pytest.mark.slow
def test_ddpg_beats_the_zero_action_policy_on_the_reacher():
    zero, zero_std = zero_action_return(STEPS)
    assert 5.0 < zero < 60.0, f"zero-action return {zero:.1f} ± {zero_std:.1f} per {STEPS} steps"
    config = ExperimentConfig(
        task="reacher",
        experiments=3,
        seed=0,
        episodes=20,
        episode_steps=STEPS,
        actor_lr=1e-3,
        critic_lr=1e-3,
        gamma=0.95,  # the Reacher presets' (flexrl_core/presets.py, issue 10)
        eval_interval=20,
        eval_starts=30,  # the zero-action return varies widely with the start
    )
    result = train(config)
    assert result.status == "finished"
    final = np.array(result.final_evaluation().returns)
    print(f"zero-action {zero:.1f} ± {zero_std:.1f}, final evaluation {final.round(1)}")
    beats = final >= 2 * zero
    assert beats.sum() >= 2, f"final returns {final.round(1)} against zero-action {zero:.1f}"


def saturated_fraction(trainer: DDPGTrainer, steps: int) -> float:
    """Fraction of the actor's open actions with |tanh z| > 0.99 on the last ``steps``
    states of the replay, computed here from the actor's pre-tanh outputs."""
    learners = trainer.agent.learners
    end = len(trainer.replay)  # the replay has not wrapped in these short runs
    states = trainer.replay.states[:, end - steps : end] * learners.state_mask
    z = learners.actor.preactivation(states).detach()  # (E, T, A), every action open
    return float((z.tanh().abs() > 0.99).float().mean())


@pytest.mark.slow
@pytest.mark.parametrize("penalty", [0.0, 0.01])
def test_the_preact_penalty_keeps_the_actor_out_of_saturation(penalty: float):
    """The cause of issue 10, as a regression: 1 000 Adam updates on the Reacher saturate
    most actions without the penalty and almost none with it; every EpisodeEnd event
    reports the fraction."""
    config = ExperimentConfig(
        task="reacher",
        experiments=2,
        episodes=5,
        episode_steps=STEPS,
        actor_lr=1e-3,
        critic_lr=1e-3,
        eval_interval=5,
        eval_starts=1,
        actor_preact_penalty=penalty,
    )
    trainer = DDPGTrainer(config)
    episodes = []
    trainer.run(lambda e: episodes.append(e) if e.kind == "episode" else None)
    assert len(episodes) == 5
    reported = np.array(episodes[-1].saturated)  # (E,)
    assert reported.shape == (2,) and np.all((reported >= 0) & (reported <= 1))
    saturated = saturated_fraction(trainer, STEPS)
    assert reported.mean() == pytest.approx(saturated, abs=1e-6)
    assert np.all(np.array(episodes[-1].preact_abs) > 0)
    if penalty:
        assert saturated < 0.2, f"{saturated:.0%} of actions saturated with the penalty"
    else:
        assert saturated > 0.5, f"only {saturated:.0%} saturated: the regression proves nothing"
