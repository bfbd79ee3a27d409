"""``precision = "bf16"``: bf16 matmuls with float32 master weights and Adam.

What must hold exactly in bf16 too: the flexible-network invariants (thesis §4-1) — masked
inputs are exact zeros, zero times anything is zero in any precision, so weights from closed
inputs start and stay exactly zero under Adam. What holds within a tolerance: bf16 has an
8-bit significand (relative rounding 2^-9 ≈ 0.2%), the matmuls accumulate in float32, so
one forward pass through the 3-hidden-layer networks agrees with float32 to ~1% of the
output's scale, and a gradient points the same way (cosine ≥ 0.99). Learning itself is
checked by the slow test below (the pendulum of tests/test_learning.py in bf16) and by
benchmarks/precision_learning.py (dm_control cartpole, both precisions).
"""

import numpy as np
import pytest
import torch
from test_learning import SWING_UP, assert_swings_up  # tests/ is on sys.path

from flexrl_core import resources
from flexrl_core.agents.ddpg import DDPGAgent
from flexrl_core.config import ExperimentConfig
from flexrl_core.runs import train
from flexrl_core.trainers.ddpg import DDPGTrainer

SMALL = dict(
    actor_hidden=16, critic_hidden=24, critic_column_hidden=12, batch_size=16, warmup_episodes=1
)


@pytest.fixture(autouse=True)
def allow_emulated_bf16(monkeypatch):
    """These tests check bf16's numerics, which hold on emulated bf16 too: let them train
    on a CPU without native bf16 (where flexrl refuses it otherwise, tested below)."""
    monkeypatch.setenv(resources.BF16_OVERRIDE, "1")


MASKED_STATES = [2, 3, 5]  # twin pendulums: pole 2's states, closed in stage 0
MASKED_CRITIC_INPUTS = [2, 3, 5, 7]


@pytest.mark.parametrize(
    "flags, native", [(set(), False), ({"avx512f", "avx512_bf16"}, True), ({"amx_bf16"}, True)]
)
def test_bf16_is_refused_where_the_cpu_only_emulates_it(monkeypatch, flags, native):
    monkeypatch.delenv(resources.BF16_OVERRIDE)
    monkeypatch.setattr(resources, "cpu_flags", lambda: flags)
    config = ExperimentConfig(task="pendulum", precision="bf16", device="cpu", episodes=1)
    assert resources.native_bf16("cpu")[0] is native
    resources.check_precision(config.with_overrides(precision="fp32"))  # fp32 always runs
    if native:
        resources.check_precision(config)
        return
    with pytest.raises(resources.PrecisionError, match=r"precision: 'bf16'.*neither AVX-512"):
        resources.check_precision(config)
    with pytest.raises(resources.PrecisionError):  # before anything is trained or stored
        train(config)
    monkeypatch.setenv(resources.BF16_OVERRIDE, "1")
    resources.check_precision(config)


def test_precision_is_validated():
    with pytest.raises(ValueError, match="precision"):
        ExperimentConfig(task="pendulum", precision="fp16")


@pytest.mark.parametrize("critic", ["single", "multi_column", "progressive"])
def test_bf16_masked_weights_stay_exactly_zero_under_adam(twin_curriculum, critic):
    cfg = ExperimentConfig(
        task="twin_pendulums",
        curriculum=twin_curriculum,
        episodes=6,
        experiments=2,
        critic=critic,
        actor_lr=1e-2,
        critic_lr=1e-2,
        precision="bf16",
        **SMALL,
    )
    trainer = DDPGTrainer(cfg)
    trainer.enter_stage(0)
    trainer.run_episode(learn=False)
    w_actor0 = trainer.agent.learners.actor.net.weights[0].detach().clone()
    for _ in range(3):
        trainer.run_episode(learn=True)
    learners = trainer.agent.learners
    w_actor = learners.actor.net.weights[0].detach()
    w_critic = learners.critic.net.weights[0].detach()
    assert w_actor.dtype == torch.float32  # master weights stay float32
    assert torch.count_nonzero(w_actor[:, :, MASKED_STATES]) == 0
    assert torch.count_nonzero(w_critic[:, :, MASKED_CRITIC_INPUTS]) == 0
    torch.testing.assert_close(w_actor[:, 1], w_actor0[:, 1], rtol=0, atol=0)
    assert not torch.equal(w_actor[:, 0], w_actor0[:, 0])
    state = learners.actor_opt.state[learners.actor.net.weights[0]]
    assert state["exp_avg"].dtype == torch.float32
    assert torch.count_nonzero(state["exp_avg"][:, :, MASKED_STATES]) == 0


def _learners(precision: str):
    cfg = ExperimentConfig(task="two_cartpoles", experiments=3, precision=precision)
    return DDPGAgent(cfg).learners  # Table 4 sizes, same seeds: same initial weights


def test_bf16_forward_and_gradients_agree_with_fp32():
    """Same weights, same batch: bf16 Q within 2% of the Q scale, gradients aligned."""
    fp32, bf16 = _learners("fp32"), _learners("bf16")
    for p32, p16 in zip(fp32.critic.parameters(), bf16.critic.parameters(), strict=True):
        torch.testing.assert_close(p32, p16, rtol=0, atol=0)
    gen = torch.Generator().manual_seed(0)
    s = torch.randn(3, 64, fp32.S, generator=gen)
    a = torch.rand(3, 64, fp32.A, generator=gen) * 2 - 1
    # give the critic weights a non-trivial last layer so Q has a scale worth comparing
    with torch.no_grad():
        for net in (fp32.critic.net, bf16.critic.net):
            net.weights[-1].copy_(torch.randn(net.weights[-1].shape, generator=gen.manual_seed(1)))
    q32 = fp32.critic(s, a)
    with bf16._mixed():
        q16 = bf16.critic(s, a).float()
    scale = q32.abs().max()
    assert (q16 - q32).abs().max() <= 2e-2 * scale
    assert not torch.equal(q16, q32)  # bf16 really was used
    for learners, q in ((fp32, q32), (bf16, q16)):
        learners.critic.zero_grad()
        q.pow(2).mean().backward()
    for p32, p16 in zip(fp32.critic.parameters(), bf16.critic.parameters(), strict=True):
        g32, g16 = p32.grad.flatten(1), p16.grad.flatten(1)  # per learner
        assert g16.dtype == torch.float32
        cos = torch.nn.functional.cosine_similarity(g32, g16, dim=1)
        assert torch.all(cos >= 0.99), cos


def test_bf16_batched_experiments_equal_separate_runs():
    """Thesis eq. 8-6 in bf16: E = 3 batched gives each experiment what E = 1 gives, within
    the fp32 test's 1e-4 (measured: 3e-8; the bf16 kernels compute each batch entry alike)."""
    kw = dict(
        task="pendulum",
        episodes=3,
        episode_steps=30,
        eval_interval=3,
        eval_starts=2,
        precision="bf16",
        **SMALL,
    )
    batched = train(ExperimentConfig(experiments=3, seed=7, **kw))
    for e in range(3):
        alone = train(ExperimentConfig(experiments=1, seed=7 + e, **kw))
        np.testing.assert_allclose(
            np.array(batched.episode_returns)[:, e],
            np.array(alone.episode_returns)[:, 0],
            rtol=1e-4,
            atol=1e-4,
        )


@pytest.mark.slow
def test_bf16_ddpg_learns_pendulum_swing_up():
    """tests/test_learning.py's run and threshold, in bf16. Only where flexrl lets a user
    train in bf16 (native bf16: AVX-512 BF16, AMX, or a GPU with bf16): emulated, the
    run (then 30 episodes of Table 4's widths) took 549 s on a 2-core AVX2 EPYC, 9 minutes
    of a 10-minute suite, for a precision flexrl refuses there. bf16's numerics are
    checked everywhere by the tests above."""
    native, found = resources.native_bf16("cpu")
    if not native:
        pytest.skip(f"flexrl refuses bf16 here ({found}); it learns where it runs natively")
    assert_swings_up(SWING_UP.with_overrides(precision="bf16"))


def _parity():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "precision_learning.py"
    spec = importlib.util.spec_from_file_location("precision_learning", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.parity


def test_precision_parity_verdict():
    """Issue 24 §4's rule: bf16 stands in for fp32 only where the Welch interval of the
    final-return difference lies inside ±10 % of the fp32 mean."""
    parity = _parity()
    rng = np.random.default_rng(0)
    fp32 = 700 + 20 * rng.standard_normal(30)
    close = parity(fp32, fp32 + 5 + 20 * rng.standard_normal(30))
    assert close["verdict"] == "within"
    assert close["margin"] == pytest.approx([-0.1 * fp32.mean(), 0.1 * fp32.mean()])
    assert close["margin"][0] < close["difference_ci"][0] < close["difference_ci"][1]
    assert parity(fp32, fp32 - 200 + 20 * rng.standard_normal(30))["verdict"] == "outside"
    noisy = parity(fp32[:3], fp32[:3] - 80 + 150 * rng.standard_normal(3))  # 3 seeds
    assert noisy["verdict"] == "inconclusive"
    with pytest.raises(ValueError, match="at least 2"):
        parity([700.0], [690.0, 710.0])
