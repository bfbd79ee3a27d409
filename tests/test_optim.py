"""flexrl's Adams (``flexrl_core/optim.py``) against torch's: the same fused kernel, or the
same unfused operations, so the same steps bit for bit; checkpoints interchangeable; and a
process that trains never imports ``torch._dynamo`` (1.4-2.2 s per process on a 2-core
AVX2 EPYC, issue 23)."""

from __future__ import annotations

import io
import subprocess
import sys

import pytest
import torch

from flexrl_core.optim import Adam, FusedAdam

# flexrl's optimiser and the torch.optim one it must equal
PAIRS = [
    pytest.param(FusedAdam, lambda p, lr: torch.optim.Adam(p, lr=lr, fused=True), id="fused"),
    pytest.param(Adam, lambda p, lr: torch.optim.Adam(p, lr=lr), id="unfused"),
]


def _params(seed: int) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    shapes = [(3, 2, 5, 4), (3, 2, 1, 4), (7,), ()]
    return [torch.nn.Parameter(torch.randn(s, generator=g)) for s in shapes]


def _grads(params, step: int, skip: int | None = None) -> None:
    g = torch.Generator().manual_seed(100 + step)
    for i, p in enumerate(params):
        p.grad = None if i == skip else torch.randn(p.shape, generator=g) * 10 ** (i - 2)


@pytest.mark.parametrize(("mine", "torchs"), PAIRS)
def test_steps_equal_torch_adam_bit_for_bit(mine, torchs):
    ours, theirs = _params(0), _params(0)
    a = mine(ours, lr=3e-3)
    b = torchs(theirs, lr=3e-3)
    for step in range(12):
        skip = 2 if step in (3, 4) else None  # a parameter without a gradient counts no step
        for params, opt in ((ours, a), (theirs, b)):
            _grads(params, step, skip)
            opt.step()
        for p, q in zip(ours, theirs, strict=True):
            assert torch.equal(p, q), step
    assert a.state[ours[2]]["step"].item() == b.state[theirs[2]]["step"].item() == 10


def _saved(state: dict) -> dict:
    """Through a checkpoint file's bytes (torch.optim's own load keeps the tensors it is
    given, so an in-memory state would be shared with the optimiser it came from)."""
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf)


@pytest.mark.parametrize(("mine", "torchs"), PAIRS)
def test_state_dicts_load_both_ways_and_continue_identically(mine, torchs):
    ours, theirs = _params(1), _params(1)
    a = mine(ours, lr=1e-3)
    b = torchs(theirs, lr=1e-3)
    for step in range(3):
        for params, opt in ((ours, a), (theirs, b)):
            _grads(params, step)
            opt.step()
    assert a.state_dict()["param_groups"] == b.state_dict()["param_groups"]
    # swap: each optimiser continues from the other's state
    x, y = _params(1), _params(1)
    for p, q, src in zip(x, y, ours, strict=True):
        p.data.copy_(src.data)
        q.data.copy_(src.data)
    a2 = mine(x, lr=0.5)  # the state's lr wins, as in torch.optim
    a2.load_state_dict(_saved(b.state_dict()))
    b2 = torchs(y, lr=0.5)
    b2.load_state_dict(_saved(a.state_dict()))
    assert a2.lr == 1e-3
    for step in range(3, 6):
        for params, opt in ((x, a2), (y, b2), (ours, a)):
            _grads(params, step)
            opt.step()
        for p, q, r in zip(x, y, ours, strict=True):
            assert torch.equal(p, q) and torch.equal(p, r), step


def test_a_state_of_another_shape_is_refused_by_name():
    a = FusedAdam(_params(0), lr=1e-3)
    _grads(a.params, 0)
    a.step()
    state = a.state_dict()
    with pytest.raises(ValueError, match="4 parameters, this optimiser 3"):
        FusedAdam(_params(0)[:3], lr=1e-3).load_state_dict(state)
    other = _params(0)
    other[1] = torch.nn.Parameter(torch.zeros(3, 2, 1, 5))
    with pytest.raises(ValueError, match=r"exp_avg of parameter 1 is \(3, 2, 1, 4\)"):
        FusedAdam(other, lr=1e-3).load_state_dict(state)
    unfused = _saved(state)
    unfused["param_groups"][0]["fused"] = None  # as torch.optim.Adam() without fused=True
    with pytest.warns(UserWarning, match="unfused Adam.*not bit for bit"):
        FusedAdam(_params(0), lr=1e-3).load_state_dict(unfused)
    with pytest.warns(UserWarning, match="a fused Adam.*not bit for bit"):
        Adam(_params(0), lr=1e-3).load_state_dict(_saved(state))
    state["param_groups"][0]["betas"] = (0.5, 0.9)
    with pytest.raises(ValueError, match="betas"):
        FusedAdam(_params(0), lr=1e-3).load_state_dict(state)


NETS = {"ddpg": "actor_hidden=8, critic_hidden=8", "dqn": "algorithm='dqn'"}


@pytest.mark.parametrize("algorithm", list(NETS))
def test_training_does_not_import_torch_dynamo(algorithm):
    code = (
        "import sys\n"
        "from flexrl_core import ExperimentConfig, train\n"
        "train(ExperimentConfig(task='pendulum', experiments=1, episodes=2, episode_steps=20,"
        f" batch_size=8, eval_interval=1, eval_starts=1, device='cpu', {NETS[algorithm]}))\n"
        "print('dynamo' if 'torch._dynamo' in sys.modules else 'clean')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "clean", out.stdout[-2000:]
