"""Flexible TD3 and SAC (issue 39): the thesis's invariants on the new learners (weights
from closed entries stay exactly zero in stage 0, a switch starts from the old functions),
what makes each the paper's algorithm (twin critics, clipped double Q, smoothing, delayed
actor; the squashed Gaussian's log-probability over the open actions only, the entropy
target per stage, α kept at a switch), and the run through the CLI and the store."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import TWIN_CURRICULUM  # tests/ is on sys.path (rootdir conftest)

from flexrl_core.agents.sac import GaussianActor, squash
from flexrl_core.config import ExperimentConfig
from flexrl_core.runs import load_agent, train
from flexrl_core.trainers import make_trainer

SMALL = dict(actor_hidden=16, critic_hidden=24, critic_column_hidden=12, batch_size=16,
             warmup_episodes=1, episode_steps=40)  # fmt: skip
MASKED_STATES = [2, 3, 5]  # p2/cos, p2/sin, p2/ang_vel: closed in stage 0
MASKED_CRITIC_INPUTS = [2, 3, 5, 7]  # ... and p2/torque


def twin(algorithm: str, **kw) -> ExperimentConfig:
    base = dict(task="twin_pendulums", algorithm=algorithm, episodes=4, experiments=2,
                curriculum=[dict(s) for s in TWIN_CURRICULUM], **SMALL)  # fmt: skip
    return ExperimentConfig(**{**base, **kw})


def critics(learners):
    return [learners.critic, learners.critic2]


@pytest.mark.parametrize("algorithm", ["td3", "sac"])
@pytest.mark.parametrize("critic", ["single", "multi_column"])
def test_weights_from_closed_entries_stay_exactly_zero_in_stage_0(algorithm, critic):
    """Invariant 2 of the thesis (§4-1) for both twin critics and, for SAC, both heads:
    hundreds of Adam updates at a large learning rate leave every weight from a closed
    input at exactly 0, and pole 2's column (its mean and log σ) does not move at all."""
    trainer = make_trainer(twin(algorithm, critic=critic, actor_lr=1e-2, critic_lr=1e-2))
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    actor = trainer.agent.learners.actor
    w0 = actor.net.weights[0].detach().clone()
    for _ in range(3):
        trainer.run_episode(learn=True)
    learners = trainer.agent.learners
    w = actor.net.weights[0].detach()
    assert torch.count_nonzero(w[:, :, MASKED_STATES]) == 0
    for c in critics(learners):
        assert torch.count_nonzero(c.net.weights[0].detach()[:, :, MASKED_CRITIC_INPUTS]) == 0
    torch.testing.assert_close(w[:, 1], w0[:, 1], rtol=0, atol=0)  # pole 2's column
    assert not torch.equal(w[:, 0], w0[:, 0])  # the open column learned
    assert not torch.equal(learners.critic.net.weights[0], learners.critic2.net.weights[0])


@pytest.mark.parametrize("algorithm", ["td3", "sac"])
def test_a_switch_starts_from_the_old_policy_and_twin_value(algorithm):
    trainer = make_trainer(twin(algorithm, actor_lr=1e-2, critic_lr=1e-2))
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    trainer.run_episode(learn=True)
    agent = trainer.agent
    rng = np.random.default_rng(1)
    s = rng.normal(size=(2, 64, 6)) * 2
    s[..., MASKED_STATES] = 0.0
    a = rng.uniform(-5, 5, size=(2, 64, 2))
    a[..., 1] = 0.0
    q0, pi0 = agent.q_value(s, a), agent.act(s)
    trainer.enter_stage(1)
    s_new, a_new = s.copy(), a.copy()
    s_new[..., MASKED_STATES] = rng.normal(size=(2, 64, 3)) * 5
    a_new[..., 1] = rng.uniform(-5, 5, size=(2, 64))
    np.testing.assert_allclose(agent.q_value(s_new, a_new), q0, rtol=0, atol=1e-5)
    np.testing.assert_allclose(agent.act(s_new)[..., 0], pi0[..., 0], rtol=0, atol=1e-6)
    # the twin value is the smaller critic's, on task actions
    L = agent.learners
    x, u = torch.as_tensor(s, dtype=torch.float32), torch.as_tensor(a / 5.0, dtype=torch.float32)
    with torch.no_grad():
        mins = torch.minimum(L.critic(x * L.state_mask, u * L.action_mask),
                             L.critic2(x * L.state_mask, u * L.action_mask))  # fmt: skip
    np.testing.assert_allclose(agent.q_value(s, a), mins.numpy(), rtol=1e-6, atol=1e-6)


def test_td3_moves_its_actor_and_targets_every_policy_delay_updates():
    trainer = make_trainer(twin("td3", td3={"policy_delay": 3}, curriculum=None))
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    L = trainer.agent.learners
    batch = trainer.replay.sample(16)
    actor0 = [p.detach().clone() for p in L.actor.parameters()]
    target0 = [p.detach().clone() for p in L.critic_target.parameters()]
    moved = []
    for _ in range(6):
        metrics = L.update(batch)
        moved.append(
            not all(torch.equal(a, b) for a, b in zip(actor0, L.actor.parameters(), strict=True))
        )
        assert math.isnan(float(metrics.actor_loss[0])) == (L.updates % 3 != 0)
    assert moved == [False, False, True, True, True, True]
    assert not all(
        torch.equal(a, b) for a, b in zip(target0, L.critic_target.parameters(), strict=True)
    )


def test_the_squashed_gaussian_log_probability_counts_the_open_actions_only():
    """Against torch.distributions: a Normal through tanh, log-densities summed over the
    open actions; a closed action adds nothing and is exactly 0."""
    rng = torch.Generator().manual_seed(0)
    mean, log_std = torch.randn(3, 50, 2, generator=rng), torch.randn(3, 50, 2, generator=rng) * 0.5
    eps = torch.randn(3, 50, 2, generator=rng)
    mask = torch.tensor([1.0, 0.0])
    a, log_p = squash(mean, log_std, eps, mask)
    base = torch.distributions.Normal(mean, log_std.exp())
    u = mean + log_std.exp() * eps
    want = (base.log_prob(u) - torch.log(1 - torch.tanh(u) ** 2 + 1e-6))[..., 0]
    torch.testing.assert_close(log_p, want, rtol=1e-5, atol=1e-5)
    assert torch.count_nonzero(a[..., 1]) == 0
    _, both = squash(mean, log_std, eps, torch.ones(2))
    assert not torch.allclose(both, log_p)


def test_sacs_entropy_target_follows_the_stage_and_alpha_is_kept_at_a_switch():
    trainer = make_trainer(twin("sac", actor_lr=1e-2, critic_lr=1e-2))
    trainer.enter_stage(0)
    L = trainer.agent.learners
    assert L.target_entropy.tolist() == [-1.0, -1.0]  # one open action: −|open|
    trainer.run_episode(learn=False)
    trainer.run_episode(learn=True)
    alpha = L.alpha.clone()
    assert not torch.equal(alpha, torch.ones(2))  # tuned in stage 0
    trainer.enter_stage(1)
    assert L.target_entropy.tolist() == [-2.0, -2.0]
    torch.testing.assert_close(L.alpha, alpha, rtol=0, atol=0)  # kept (see agents/sac.py)
    assert isinstance(L.actor, GaussianActor)


def test_td3_and_sac_train_through_the_cli_and_reload(tmp_path):
    for algorithm, section in (("td3", {"policy_delay": 2}), ("sac", {"init_alpha": 0.5})):
        config = ExperimentConfig(
            task="pendulum",
            algorithm=algorithm,
            episodes=2,
            experiments=2,
            eval_interval=1,
            eval_starts=1,
            device="cpu",
            **SMALL,
        )  # fmt: skip  (a task the CLI's process knows)
        toml = tmp_path / f"{algorithm}.toml"
        plain = config.model_dump(exclude_none=True).items()
        body = "\n".join(
            f"{k} = {json.dumps(v)}" for k, v in plain if not isinstance(v, dict | list)
        )
        toml.write_text(
            body + f"\n[{algorithm}]\n" + "\n".join(f"{k} = {v}" for k, v in section.items())
        )
        done = subprocess.run(
            [sys.executable, "-m", "flexrl_core.cli", "--data", str(tmp_path), "train",
             "--config", str(toml), "--json"],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        run_id = json.loads(done.stdout.strip().splitlines()[-1])["run_id"]
        agent = load_agent(tmp_path, run_id)
        assert agent.config.algorithm == algorithm
        assert getattr(agent.config, algorithm).model_dump()[next(iter(section))] == next(
            iter(section.values())
        )
        assert agent.act(np.zeros((2, 3, 3))).shape == (2, 3, 1)


def test_sections_are_refused_for_another_learner_and_study_ids_keep():
    with pytest.raises(ValueError, match="td3: a section of algorithm 'td3'"):
        twin("sac", td3={"policy_delay": 3})
    with pytest.raises(ValueError, match="policy_dealy"):
        twin("td3", td3={"policy_dealy": 3})
    # a run stored before the sections existed loads, and dumps without them
    plain = ExperimentConfig(task="pendulum")
    assert "td3" not in plain.model_dump(exclude_none=True)


def test_td3_and_sac_learn_the_pendulum_a_little():
    """Not a benchmark (benchmarks/modern_learners.py is): a short run whose evaluation
    must rise above its first, so that a learner that does nothing fails."""
    for algorithm in ("td3", "sac"):
        config = ExperimentConfig(task="pendulum", algorithm=algorithm, episodes=14,
                                  experiments=2, eval_interval=7, eval_starts=3,
                                  actor_lr=1e-3, critic_lr=1e-3, batch_size=64,
                                  actor_hidden=64, critic_hidden=64, leaky_slope=0.0,
                                  warmup_episodes=1, device="cpu")  # fmt: skip
        evals = train(config).evaluations
        first, last = np.mean(evals[0].returns), np.mean(evals[-1].returns)
        assert last > first + 10, (algorithm, first, last)
