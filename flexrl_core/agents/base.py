"""What every algorithm's agent shares: the device a run trains on, and the seeds of its
learners. One file per algorithm holds its learners and its experiment-level agent:
:mod:`.ddpg` (normal, flexible and decentralized DDPG: the thesis's own method),
:mod:`.dqn`, :mod:`.mlac` and :mod:`.tabular` (chapter 2). Every experiment-level agent
offers ``act`` and ``q_value`` on (E, N, dim) arrays, ``set_stage``, ``curriculum``, ``E``
and ``learners`` (whose ``state_dict`` a checkpoint holds).
"""

from __future__ import annotations

import numpy as np
import torch


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' was asked for but torch sees no CUDA device")
    return torch.device(name)


def learner_seed(experiment_seed: int, learner: int) -> int:
    """The seed of learner ``learner`` of the experiment seeded ``experiment_seed``: one
    62-bit draw of numpy's SeedSequence of the pair, so that ``2 * seed + 1`` (actor and
    critic generators, ``agents/ddpg.py``) still fits torch's 64-bit seeds."""
    state = np.random.SeedSequence([experiment_seed, learner]).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(2))
