"""bf16 weight copies (flexrl_core/mixed.py): the same bits as autocast alone, fewer casts.

A bf16 update that reads the copies written by the optimiser and the target update must be
exactly the update that casts every weight at every use: same parameters, same Adam
moments, bit for bit, for each critic kind (the multi-column critic's structural mask and
the progressive critic's laterals take other paths through the layer), and after a weight
is changed behind the copies' back (a checkpoint loaded).
"""

import pytest
import torch

from flexrl_core import resources
from flexrl_core.config import ExperimentConfig
from flexrl_core.mixed import HalfWeights
from flexrl_core.replay import Batch
from flexrl_core.trainers.ddpg import DDPGTrainer


@pytest.fixture(autouse=True)
def allow_emulated_bf16(monkeypatch):
    monkeypatch.setenv(resources.BF16_OVERRIDE, "1")  # bf16's bits, not its speed


def _without_copies(learners) -> None:
    """The learner set as it was before the copies: autocast casts at every use."""
    learners.half = None
    learners.actor_opt.half = learners.critic_opt.half = None
    for net in (learners.actor, learners.critic, learners.actor_target, learners.critic_target):
        net.net.half = None


def _trainer(critic: str) -> DDPGTrainer:
    cfg = ExperimentConfig(
        task="two_cartpoles",
        curriculum=[
            {"start_episode": 0, "states": ["cart1/*"], "actions": ["cart1/force"]},
            {"start_episode": 1, "states": ["*"], "actions": ["*"]},
        ],
        experiments=2,
        critic=critic,
        precision="bf16",
        actor_hidden=16,
        critic_hidden=24,
        critic_column_hidden=12,
        batch_size=16,
    )
    trainer = DDPGTrainer(cfg)
    trainer.enter_stage(1)  # both carts open: every input and column in play
    return trainer


def _batches(trainer: DDPGTrainer, n: int) -> list[Batch]:
    learners = trainer.agent.learners
    gen = torch.Generator().manual_seed(0)
    P, B, S, A = learners.P, 16, learners.S, learners.A

    def batch() -> Batch:
        return Batch(
            states=torch.randn(P, B, S, generator=gen),
            actions=torch.rand(P, B, A, generator=gen) * 2 - 1,
            rewards=torch.rand(P, B, generator=gen),
            next_states=torch.randn(P, B, S, generator=gen),
            not_done=torch.ones(P, B),
        )

    return [batch() for _ in range(n)]


def _state(learners) -> list[torch.Tensor]:
    nets = (learners.actor, learners.critic, learners.actor_target, learners.critic_target)
    out = [p.detach().clone() for net in nets for p in net.parameters()]
    for opt in (learners.actor_opt, learners.critic_opt):
        out += [s[k].clone() for s in opt.state.values() for k in ("exp_avg", "exp_avg_sq")]
    return out


@pytest.mark.parametrize("critic", ["single", "multi_column", "progressive"])
def test_bf16_copies_give_autocasts_bits(critic):
    with_copies, alone = _trainer(critic), _trainer(critic)
    _without_copies(alone.agent.learners)
    batches = _batches(alone, 6)
    for batch in batches:
        m1 = with_copies.agent.learners.update(batch)
        m2 = alone.agent.learners.update(batch)
        assert torch.equal(m1.critic_loss, m2.critic_loss)
        assert torch.equal(m1.actor_loss, m2.actor_loss)
    s1, s2 = _state(with_copies.agent.learners), _state(alone.agent.learners)
    assert len(s1) == len(s2) > 0
    for a, b in zip(s1, s2, strict=True):
        assert torch.equal(a, b)
    half = with_copies.agent.learners.half
    assert isinstance(half, HalfWeights) and len(half) > 0  # the copies were really read
    # every copy is its weight rounded, as the optimiser and the target update left it
    for weight, copy, version in half._entries.values():
        assert version == weight._version
        assert torch.equal(copy, weight.detach().to(torch.bfloat16))


def test_a_weight_changed_behind_the_copies_back_is_recopied():
    """A checkpoint loaded into a bf16 learner set: the next update reads the loaded
    weights, not the copies of the old ones."""
    source, target, reference = _trainer("single"), _trainer("single"), _trainer("single")
    _without_copies(reference.agent.learners)
    batches = _batches(source, 4)
    for batch in batches[:2]:
        source.agent.learners.update(batch)
        target.agent.learners.update(batches[3])  # target drifts elsewhere first
    saved = source.agent.learners.state_dict()
    target.agent.learners.load_state_dict(saved)
    reference.agent.learners.load_state_dict(saved)
    for batch in batches[2:]:
        target.agent.learners.update(batch)
        reference.agent.learners.update(batch)
    for a, b in zip(_state(target.agent.learners), _state(reference.agent.learners), strict=True):
        assert torch.equal(a, b)


def test_acting_stays_float32():
    """Outside a bf16 update (acting, evaluation) the actor reads its float32 weights."""
    trainer = _trainer("single")
    learners = trainer.agent.learners
    learners.update(_batches(trainer, 1)[0])
    s = torch.randn(learners.P, 5, learners.S)
    out = learners.actor(s)
    assert out.dtype == torch.float32
    _without_copies(learners)
    assert torch.equal(out, learners.actor(s))
