"""The thesis's experiments as configs: ``preset(name)``, ``presets()``.

Every hyperparameter not named here is Table 4's (the :class:`ExperimentConfig` defaults).
Episode counts come from the thesis's figures: TwoCartpoles 500 episodes (Fig. 5-5 and
7-3 show the final policies "after 500 episodes"; Fig. 7's axis is not in the text, we use
the same length), Reacher 300 (Figs. 14, 16, 17), the weakly observable Cartpole 300 with
the switch at 100 (Figs. 6-2, 6-3), sparse TwoCartpoles 500 with the switch at 200
(Figs. 7-2, 7-3). Experiment counts are the figure captions': 15 for TwoCartpoles (Fig. 7),
30 for the Reacher (Fig. 8); the chapters 5-7 experiments do not say, and use 15.

Each thesis preset has a ``<name>-quick`` variant (2 experiments, tens of episodes,
learning rates 1e-3 instead of Table 4's 1e-4, switch points scaled down) that runs on a
2-core CPU within minutes; it is a demonstration, not a reproduction. Measured (2 cores,
shared): the TwoCartpoles and weakly observable Cartpole quick runs learn visibly (cart 1
from ~100 to ~250-300 of 500 before the switch; the Cartpole from ~150 to ~320 after its
velocities open, as in Fig. 6-1). The Reacher quick runs (30 episodes of 250 steps, γ = 0.95 as
every Reacher preset) learn since issue 10's fixes: normal DDPG from 66 to 97-101 per
episode, flexible 110 and 90 in stage 0, 54 after the switch, then 77-100 (Fig. 8's
shape); the zero-action policy scores 24 (two links) and 37 (one link) per 250 steps
(300 starts; ``docs/reproduction/reacher-quick.json``, 2 experiments each). The sparse TwoCartpoles
quick runs do not improve within their episodes (the sparse reward needs most of the
thesis's 200-episode first stage): they are smoke tests of the protocol, and say so.
"""

from __future__ import annotations

import difflib
import math
from typing import Any, NamedTuple

from flexrl_core.config import ExperimentConfig


class Preset(NamedTuple):
    name: str
    description: str  # one line, citing the thesis figure / table
    config: ExperimentConfig


# -- curricula (thesis Appendix A and ch. 6), written over the tasks' entry names ---------
def _table_2(switch: int) -> list[dict[str, Any]]:
    """TwoCartpoles: cart 1 first (its 5 states and its force), then everything."""
    return [
        {"start_episode": 0, "states": ["cart1/*"], "actions": ["cart1/force"]},
        {"start_episode": switch, "states": ["*"], "actions": ["*"]},
    ]


def _table_3(switch: int) -> list[dict[str, Any]]:
    """Flexible Reacher: the inner link (4 states, its torque) first, then both links."""
    return [
        {"start_episode": 0, "states": ["inner/*"], "actions": ["inner/torque"]},
        {"start_episode": switch, "states": ["*"], "actions": ["*"]},
    ]


def _table_6_1(switch: int) -> list[dict[str, Any]]:
    """Weakly observable Cartpole: positions only (both velocities hidden), then all."""
    return [
        {
            "start_episode": 0,
            "states": ["cart/x", "cart/pole_cos", "cart/pole_sin"],
            "actions": ["*"],
        },
        {"start_episode": switch, "states": ["*"], "actions": ["*"]},
    ]


# Quick variants: few experiments and episodes; 1e-3 learning rates (on the pendulum DDPG
# balances after ~15 episodes at 1e-3 and not within 60 at Table 4's 1e-4).
_QUICK = {"experiments": 2, "actor_lr": 1e-3, "critic_lr": 1e-3, "eval_interval": 5}

_PRESETS: dict[str, Preset] = {}
# the quadcopter's length and switches (issue 40): see studies/builtin.py for how the
# length was found
QC_EPISODES, QC_SWITCH, QC_SWITCH_3 = 300, 40, 80


def _add(name: str, description: str, **fields: Any) -> None:
    _PRESETS[name] = Preset(name, description, ExperimentConfig(name=name, **fields))


def _add_pair(
    name: str,
    description: str,
    full: dict[str, Any],
    quick: dict[str, Any],
    learns: bool = True,
    measured: str = "",
) -> None:
    """``name`` and ``name-quick``; the quick one's description says what it shrank, and
    (``learns=False``) that it was measured not to improve within its few episodes, or
    (``measured``) what a measured run of it showed."""
    _add(name, description, **full)
    fields = {**full, **_QUICK, **quick}
    cfg = ExperimentConfig(**fields)
    switch = [s.start_episode for s in cfg.build_curriculum().stages[1:]]
    what = f"{cfg.experiments} experiments x {cfg.episodes} episodes"
    what += f" of {cfg.episode_steps} steps" if cfg.episode_steps else ""
    what += f", switch at {switch[0]}" if switch else ""
    cite = description[description.rfind("(") :] if description.endswith(")") else ""
    what += ", lr 1e-3" if learns else ", lr 1e-3, smoke test only (too short to learn)"
    what += f"; {measured}" if measured else ""
    _add(f"{name}-quick", f"quick demo of {name}: {what} {cite}".rstrip(), **fields)


# -- chapter 5 of Part I: TwoCartpoles (Fig. 7) and the Reacher (Fig. 8) ------------------
_TC = {"task": "two_cartpoles", "experiments": 15, "episodes": 500}
_TC_QUICK = {"episodes": 30}
_add_pair(
    "two-cartpoles-ddpg",
    "normal DDPG on TwoCartpoles (thesis Fig. 7)",
    _TC,
    _TC_QUICK,
)
_add_pair(
    "two-cartpoles-flexible",
    "flexible DDPG on TwoCartpoles, Table 2 curriculum, switch at episode 50 (thesis Fig. 7)",
    {**_TC, "curriculum": _table_2(50)},
    {**_TC_QUICK, "curriculum": _table_2(15)},
)
_add_pair(
    "two-cartpoles-decentralized",
    "decentralized DDPG, one agent per cartpole, critics 3x100 (thesis Fig. 7, §3-3)",
    {**_TC, "algorithm": "decentralized"},
    _TC_QUICK,
)
_add_pair(
    "two-cartpoles-multi-column",
    "flexible DDPG with the multi-column critic, 100 units per column (thesis Fig. 5-3)",
    {**_TC, "curriculum": _table_2(50), "critic": "multi_column"},
    {**_TC_QUICK, "curriculum": _table_2(15)},
)
_add_pair(
    "two-cartpoles-progressive",
    "variant: flexible DDPG with a progressive critic (thesis §5-1 end, ch. 9; Rusu 2016)",
    {**_TC, "curriculum": _table_2(50), "critic": "progressive"},
    {**_TC_QUICK, "curriculum": _table_2(15)},
)

# γ = 0.95 on the Reacher (issue 10; γ is not in Table 4, ExperimentConfig's 0.99 is the
# DDPG paper's). At 0.99 normal DDPG's critic, trained beside a learning actor at Table 4's
# 1e-4, overestimated 3-9x and lost all correlation with the returns (Q 56-100 against
# Monte-Carlo 9-17, correlation -0.4..0.2, 3 seeds, 40 episodes of 250 steps), and the
# policy fell to the zero-action level; with the actor frozen the same critic tracked the
# returns (correlation 0.78-0.80). At 0.95 (a 20-step, 0.4 s horizon, about one reach) it
# kept a correlation of 0.32-0.56 and the policy scored 60-89 against the zero-action 35.
_RE = {"task": "reacher", "experiments": 30, "episodes": 300, "gamma": 0.95}
# Quick Reacher runs: 5 s episodes (250 steps) instead of the task's 20 s, so 30 episodes
# fit a few minutes; a reach takes about 1 s, so most of a 20 s episode is holding.
_RE_QUICK = {"episodes": 30, "episode_steps": 250}
# What the quick runs showed (benchmarks/reacher_learning.py, 2 experiments, issue 10,
# docs/reproduction/reacher-quick.json); the zero-action policy scores 24 per 250 steps with
# two links, 37 with one (300 starts).
_add_pair(
    "reacher-ddpg",
    "normal DDPG on the two-link Reacher (thesis Fig. 8, Fig. 17)",
    _RE,
    _RE_QUICK,
    measured="measured: evaluation 66 to 97-101 against the zero-action 24",
)
_add_pair(
    "reacher-flexible-50",
    "flexible DDPG on the flexible Reacher, Table 3 curriculum, switch at 50 (Fig. 8, 13-14)",
    {**_RE, "curriculum": _table_3(50)},
    {**_RE_QUICK, "curriculum": _table_3(10)},
    measured="measured: 110 and 90 in stage 0, 54 after the switch, then 77-100",
)
_add_pair(
    "reacher-flexible-80",
    "flexible DDPG on the flexible Reacher, Table 3 curriculum, switch at 80 (Figs. 15-16)",
    {**_RE, "curriculum": _table_3(80)},
    {**_RE_QUICK, "curriculum": _table_3(15)},
    measured="measured at gamma 0.99 (not rerun at 0.95): 68 to 104 in stage 0, 79 after "
    "the switch, then 101",
)

# -- chapters 6 and 7 ---------------------------------------------------------------------
_add_pair(
    "cartpole-weakly-observable",
    "flexible DDPG, Cartpole, velocities hidden until episode 100 (Table 6-1, Figs. 6-1..6-3)",
    {"task": "cartpole", "experiments": 15, "episodes": 300, "curriculum": _table_6_1(100)},
    {"episodes": 30, "curriculum": _table_6_1(10)},
)
_SP = {"task": "two_cartpoles_sparse", "experiments": 15, "episodes": 500}
_add_pair(
    "two-cartpoles-sparse",
    "flexible DDPG on sparse TwoCartpoles, single critic, switch at 200 (Figs. 7-1..7-3)",
    {**_SP, "curriculum": _table_2(200)},
    {"episodes": 40, "curriculum": _table_2(25)},
    learns=False,
)
_add_pair(
    "two-cartpoles-sparse-multi-column",
    "flexible DDPG on sparse TwoCartpoles, multi-column critic, switch at 200 (Fig. 7-1)",
    {**_SP, "curriculum": _table_2(200), "critic": "multi_column"},
    {"episodes": 40, "curriculum": _table_2(25)},
    learns=False,
)


# -- Helmer et al.'s planar quadcopter (issue 40; the thesis's starting point) -------------
def _helmer(switch: int) -> list[dict[str, Any]]:
    """Helmer et al.'s curriculum: altitude (its two states, the thrust) first, then the
    rest. Their stage 1 adds pitch to a task without a horizontal part; here the task has
    one, and a run that never opened it would be judged on states it cannot see, so stage 1
    opens pitch and horizontal together and ends on the whole task, as normal DDPG sees it."""
    return [
        {"start_episode": 0, "states": ["altitude/*"], "actions": ["altitude/thrust"]},
        {"start_episode": switch, "states": ["*"], "actions": ["*"]},
    ]


def _helmer_3(pitch: int, horizontal: int) -> list[dict[str, Any]]:
    """One step beyond Helmer: altitude, then + pitch (Helmer's stage 1), then + horizontal."""
    return [
        {"start_episode": 0, "states": ["altitude/*"], "actions": ["altitude/thrust"]},
        {
            "start_episode": pitch,
            "states": ["altitude/*", "pitch/*"],
            "actions": ["altitude/thrust", "pitch/moment"],
        },
        {"start_episode": horizontal, "states": ["*"], "actions": ["*"]},
    ]


# 1e-3 learning rates: Table 4's 1e-4 learned a quarter as fast in the scale probe
# (studies/builtin.py, QC_SCALE_NOTE); 10 experiments; every variant the same episodes
_QC = {
    "task": "quadcopter2d",
    "experiments": 10,
    "episodes": QC_EPISODES,
    "actor_lr": 1e-3,
    "critic_lr": 1e-3,
}
_QC_QUICK = {"episodes": 30}
_add_pair(
    "quadcopter2d-ddpg",
    "normal DDPG on Helmer et al.'s planar quadcopter (beyond the thesis: its summary, §1)",
    _QC,
    _QC_QUICK,
)
_add_pair(
    "quadcopter2d-flexible",
    "flexible DDPG on the quadcopter, Helmer's curriculum: altitude, then everything at "
    f"episode {QC_SWITCH} (beyond the thesis: its summary, §1)",
    {**_QC, "curriculum": _helmer(QC_SWITCH)},
    {**_QC_QUICK, "curriculum": _helmer(10)},
)
_add_pair(
    "quadcopter2d-flexible-3",
    f"flexible DDPG on the quadcopter in three stages: altitude, + pitch at {QC_SWITCH}, + "
    f"horizontal at {QC_SWITCH_3} (beyond the thesis and Helmer: its summary, §1)",
    {**_QC, "curriculum": _helmer_3(QC_SWITCH, QC_SWITCH_3)},
    {**_QC_QUICK, "curriculum": _helmer_3(8, 16)},
)

# -- issue 39: flexible TD3 and SAC -------------------------------------------------------
# On the thesis's tasks only the learner differs from the DDPG presets beside them: Table
# 4's networks, learning rates and τ, so that normal / flexible / decentralized compare as
# in Figs. 7 and 8. TD3 explores as its paper does, N(0, 0.1) in normalised actions
# (Fujimoto et al. 2018 §6.1): flexrl's OU noise with θ = 1. SAC explores by its policy.
_TD3 = {"algorithm": "td3", "ou_theta": 1.0, "ou_sigma": 0.1}
_SAC = {"algorithm": "sac"}
_BEYOND = "(beyond the thesis: its summary, §1)"
for _learner, _fields, _paper in (
    ("td3", _TD3, "Fujimoto et al. 2018"),
    ("sac", _SAC, "Haarnoja et al. 2018"),
):
    _n = _learner.upper()
    for _name, _what, _full, _quick in (
        ("two-cartpoles-{}", f"normal {_n} ({_paper}) on TwoCartpoles, Table 4's networks "
         "(thesis Fig. 7)", _TC, _TC_QUICK),
        ("two-cartpoles-flexible-{}", f"flexible {_n} on TwoCartpoles, Table 2 curriculum, "
         "switch at 50 (thesis Fig. 7)", {**_TC, "curriculum": _table_2(50)},
         {**_TC_QUICK, "curriculum": _table_2(15)}),
        ("two-cartpoles-decentralized-{}", f"decentralized {_n}, one agent per cartpole, "
         "critics 3x100 (thesis Fig. 7, §3-3)", {**_TC, _learner: {"decentralized": True}},
         _TC_QUICK),
        ("reacher-{}", f"normal {_n} ({_paper}) on the two-link Reacher, Table 4's networks "
         "(Fig. 8)", _RE, _RE_QUICK),
        ("reacher-flexible-{}-50", f"flexible {_n} on the flexible Reacher, Table 3 "
         "curriculum, switch at 50 (Fig. 8)", {**_RE, "curriculum": _table_3(50)},
         {**_RE_QUICK, "curriculum": _table_3(10)}),
        # issue 40 §2: Helmer's quadcopter with the modern learners, the DDPG presets' settings
        ("quadcopter2d-{}", f"normal {_n} ({_paper}) on Helmer et al.'s planar quadcopter "
         + _BEYOND, _QC, _QC_QUICK),
        ("quadcopter2d-flexible-{}", f"flexible {_n} on the quadcopter, Helmer's curriculum: "
         f"altitude, then everything at episode {QC_SWITCH} " + _BEYOND,
         {**_QC, "curriculum": _helmer(QC_SWITCH)}, {**_QC_QUICK, "curriculum": _helmer(10)}),
    ):  # fmt: skip
        _add_pair(_name.format(_learner), _what, {**_full, **_fields}, _quick)

# The papers' own settings, for the dm_control suite (issue 38's tasks) and the benchmark
# against published returns (benchmarks/modern_learners.py): two hidden layers of 256 ReLU
# units, Adam 3e-4, batch 256, τ = 0.005 (TD3: the authors' code since 2019, which the
# published dm_control numbers use; SAC: Haarnoja et al. 2018 Table 1); no pre-activation
# penalty (flexrl's DDPG default, issue 10, is in neither paper).
_PAPER = {
    "actor_hidden": 256, "actor_layers": 2, "critic_hidden": 256, "critic_layers": 2,
    "leaky_slope": 0.0, "actor_lr": 3e-4, "critic_lr": 3e-4, "batch_size": 256, "tau": 0.005,
    "actor_preact_penalty": 0.0, "buffer_size": 1_000_000,
}  # fmt: skip
_SWING = {"task": "dmc/cartpole-swingup", "experiments": 5, "episodes": 100, "eval_interval": 10}
_WALK = {"task": "dmc/walker-walk", "experiments": 5, "episodes": 500, "eval_interval": 10}


def _right_leg_first(switch: int) -> list[dict[str, Any]]:
    """Walker: the whole body observed, the right leg's three motors controlled first."""
    return [
        {"start_episode": 0, "states": ["*"], "actions": ["right_*"]},
        {"start_episode": switch, "states": ["*"], "actions": ["*"]},
    ]


_DMC_QUICK = {"experiments": 2, "episodes": 10, "episode_steps": 250}
for _learner, _fields, _paper in (
    ("ddpg", {}, "Lillicrap et al. 2016 §7, at the TD3 paper's sizes"),
    ("td3", _TD3, "Fujimoto et al. 2018 §6.1"),
    ("sac", _SAC, "Haarnoja et al. 2018 §5"),
):
    _name = _learner.upper()
    _add_pair(
        f"cartpole-swingup-{_learner}",
        f"{_name} on dm_control's cartpole swing-up, 100 episodes of 1000 steps, the "
        f"benchmark against published returns ({_paper})",
        {**_SWING, **_PAPER, **_fields},
        _DMC_QUICK,
    )
    _add_pair(
        f"walker-walk-{_learner}",
        f"normal {_name} on dm_control's walker-walk ({_paper})",
        {**_WALK, **_PAPER, **_fields},
        _DMC_QUICK,
    )
    _add_pair(
        f"walker-walk-flexible-{_learner}",
        f"flexible {_name} on walker-walk, a curriculum of our own: the right leg first, "
        f"both after episode 100 ({_paper})",
        {**_WALK, **_PAPER, **_fields, "curriculum": _right_leg_first(100)},
        {**_DMC_QUICK, "curriculum": _right_leg_first(5)},
    )

# -- the pendulum of Part II, Example 2.6 -------------------------------------------------
# 1e-3 learning rates, not Table 4's (which are for the MuJoCo tasks): measured to balance
# after ~15 episodes; with 1e-4 it does not within 60.
_PENDULUM = {"task": "pendulum", "actor_lr": 1e-3, "critic_lr": 1e-3}
_add(
    "pendulum",
    "normal DDPG swings up the hand-made pendulum (thesis Example 2.6, Figs. 2-22..2-24)",
    **_PENDULUM,
    experiments=5,
    episodes=60,
)
_add(
    "pendulum-quick",
    "quick demo: normal DDPG on the pendulum, 2 experiments x 30 episodes (Example 2.6)",
    **_PENDULUM,
    experiments=2,
    episodes=30,
    eval_interval=5,
)

# -- beyond the thesis: issue 15, the recommendations of Part I §9 and ch. 11 -------------
# Each method on the thesis's flexible DDPG (Table 2 / Table 3 curricula, switch at 50),
# everything else Table 4's. The quick variants shorten decays with the runs.
_LOW_NOISE = {  # σ of the stage-0 action 0.3 -> 0.1 over 20 episodes after the switch
    "noise_sigmas": [[0.3, 0.3], [0.1, 0.3]],
    "noise_schedule": "linear",
    "noise_decay_episodes": 20,
}
_KICK = {"distill_weight": 5.0, "distill_decay_episodes": 20}
_QUICK_DECAY = {"noise_decay_episodes": 5, "distill_decay_episodes": 5}
_METHODS: dict[str, tuple[str, dict[str, Any], bool]] = {
    # name: (what it is, with its source; config fields; TwoCartpoles only)
    "low-noise": (
        "stage-0 action's OU σ 0.3 -> 0.1 after the switch (§9, ch. 11)",
        _LOW_NOISE,
        False,
    ),
    "teacher": (
        "a scripted energy-pumping teacher drives cart 2 in stage 0, replay kept (§9, ch. 11)",
        {"teacher": "scripted", "replay_at_switch": "keep"},
        True,
    ),
    "keep-replay": (
        "replay kept at the switch, masks applied at sampling (§4-2 clears it; ch. 10)",
        {"replay_at_switch": "keep"},
        False,
    ),
    "mix-replay": (
        "replay kept, 25% of each batch from stage 0 (§4-2 clears it; ch. 10)",
        {"replay_at_switch": "mix", "replay_old_fraction": 0.25},
        False,
    ),
    "progressive-frozen": (
        "progressive critic with the stage-0 column frozen (§9, ch. 11; Rusu et al. 2016)",
        {"critic": "progressive", "critic_freeze_earlier": True},
        False,
    ),
    "kickstart": (
        "kickstarting: actor distilled towards its switch-time self, decaying (Schmitt et al. "
        "2018; §9 retention)",
        _KICK,
        False,
    ),
    "beyond": (
        "low noise + teacher + mixed replay + kickstarting together (§9, ch. 11)",
        {**_LOW_NOISE, **_KICK, "teacher": "scripted", "replay_at_switch": "mix"},
        True,
    ),
}
for _m, (_what, _fields, _cartpoles_only) in _METHODS.items():
    _add_pair(
        f"two-cartpoles-{_m}",
        f"beyond the thesis, flexible DDPG on TwoCartpoles: {_what}",
        {**_TC, "curriculum": _table_2(50), **_fields},
        {**_TC_QUICK, "curriculum": _table_2(15), **_QUICK_DECAY},
    )
    if _cartpoles_only:
        continue
    _add_pair(
        f"reacher-{_m}",
        f"beyond the thesis, flexible DDPG on the Reacher: {_what}",
        {**_RE, "curriculum": _table_3(50), **_fields},
        {**_RE_QUICK, "curriculum": _table_3(10), **_QUICK_DECAY},
    )
_add_pair(
    "reacher-progressive",
    "variant: flexible DDPG on the Reacher with a progressive critic (§5-1 end, ch. 9; Rusu 2016)",
    {**_RE, "curriculum": _table_3(50), "critic": "progressive"},
    {**_RE_QUICK, "curriculum": _table_3(10)},
)
_add_pair(  # the Reacher's combination: no teacher (stage 0 has no outer link to drive)
    "reacher-beyond",
    "beyond the thesis, flexible DDPG on the Reacher: low noise + mixed replay + "
    "kickstarting together (§9, ch. 11)",
    {**_RE, "curriculum": _table_3(50), **_LOW_NOISE, **_KICK, "replay_at_switch": "mix"},
    {**_RE_QUICK, "curriculum": _table_3(10), **_QUICK_DECAY},
)


# -- Part II, chapter 2: the maze (Examples 2.1-2.3) ---------------------------------------
def episodes_to_epsilon(decay: float, epsilon: float = 0.1, start: float = 1.0) -> int:
    """Episodes until ε, starting at ``start`` and multiplied by ``decay`` after each, is
    down to ``epsilon``: the training length of chapter 2's examples, whose figures run
    "until ϵ is equal to 0.1" (captions of Figs. 2-8, 2-11, 2-14, 2-18)."""
    return math.ceil(math.log(epsilon / start) / math.log(decay))


# γ 0.95 and 100-step episodes (Tables A-1..A-3); evaluation as the figures: 10 episodes
# from the blue square with the ε-greedy policy. 5 experiments: the thesis shows one run.
_MAZE = {"task": "maze", "gamma": 0.95, "experiments": 5, "eval_policy": "behaviour"}
_add(
    "maze-monte-carlo",
    "first-visit Monte Carlo control on the maze, ε x0.9996 per episode (Example 2.1, "
    "Table A-1, Figs. 2-6..2-8)",
    **_MAZE,
    algorithm="monte_carlo",
    exploration_decay=0.9996,
    episodes=episodes_to_epsilon(0.9996),
    eval_interval=50,
)
_add(
    "maze-sarsa",
    "SARSA on the maze, α 0.2, ε x0.999 (Example 2.2, Table A-2, Figs. 2-9..2-11)",
    **_MAZE,
    algorithm="sarsa",
    alpha=0.2,
    exploration_decay=0.999,
    episodes=episodes_to_epsilon(0.999),
    eval_interval=20,
)
_add(
    "maze-sarsa-lambda",
    "backward SARSA(λ) on the maze, λ 0.7, α 0.2, ε x0.996 (Example 2.3, Table A-3, "
    "Figs. 2-12..2-14)",
    **_MAZE,
    algorithm="sarsa_lambda",
    alpha=0.2,
    trace_lambda=0.7,
    exploration_decay=0.996,
    episodes=episodes_to_epsilon(0.996),
    eval_interval=5,
)
_add(
    "maze-q-learning",
    "Q-learning on the maze (Alg. 4; no example in the thesis: Table A-2's α 0.2, ε x0.999)",
    **_MAZE,
    algorithm="q_learning",
    alpha=0.2,
    exploration_decay=0.999,
    episodes=episodes_to_epsilon(0.999),
    eval_interval=20,
)


# -- Part II, chapter 2: the pendulum in (θ, θ̇) (Examples 2.4-2.6, Tables A-4..A-6) --------
# Evaluation from rest hanging down (the task's evaluation start), 10 episodes, as the
# captions of Figs. 2-18, 2-21 and 2-24. Batch size 64 (Table 4; Tables omit it).
_add(
    "pendulum-dqn",
    "DQN on the (θ, θ̇) pendulum, 3 torques, 2x400 ReLU, lr 5e-4, target copied every 100 "
    "steps (Table A-4: 10, which diverges here), ε x0.98 (Example 2.4, Table A-4, "
    "Figs. 2-16..2-18)",
    task="pendulum_theta",
    algorithm="dqn",
    experiments=5,
    episodes=episodes_to_epsilon(0.98),
    gamma=0.99,
    critic_lr=5e-4,
    buffer_size=100_000,
    episode_steps=200,  # 10 s
    # Departure from Table A-4 (10): with a copy every 10 updates the TD targets chase the
    # network; Q at rest grows past 1e5 (rewards <= 1, so |Q| <= 100) and the TD loss to 1e8
    # within 30 episodes on 3 of 3 seeds. Every 100 (Table A-6's DDPG setting) or 500 stays
    # bounded and balances; 100 learns faster. Measured in docs/reproduction/fig2.md.
    target_update_steps=100,
    critic_hidden=400,
    critic_layers=2,
    leaky_slope=0.0,  # ReLU
    discrete_actions=3,
    exploration_decay=0.98,
    eval_policy="behaviour",
)

_add(
    "pendulum-mlac",
    "MLAC on the (θ, θ̇) pendulum: 12 normalised RBFs per dimension, width 4/11, α actor "
    "0.1 / critic 0.01 / model 0.1, λ 0.7, tanh actor, σ x0.999 (Example 2.5, Table A-5, "
    "Figs. 2-19..2-21)",
    task="pendulum_theta",
    algorithm="mlac",
    experiments=5,
    episodes=episodes_to_epsilon(0.999),
    gamma=0.99,
    trace_lambda=0.7,
    actor_lr=0.1,
    critic_lr=0.01,
    model_lr=0.1,
    rbf_per_dim=12,
    rbf_width=4 / 11,
    episode_steps=200,  # 10 s
    ou_sigma=1.0,  # σ of the Gaussian exploration, normalised (not in Table A-5: ours)
    exploration_decay=0.999,
    eval_policy="behaviour",
    eval_interval=20,
)
_add(
    "pendulum-ddpg-a6",
    "DDPG on the (θ, θ̇) pendulum as Table A-6 sets it: 15 s episodes, lr actor 1e-4 / "
    "critic 1e-3 (the table prints them the other way round), 2x400 ReLU, hard target "
    "copies every 100 steps, noise x0.98 (Example 2.6, Figs. 2-22..2-24)",
    task="pendulum_theta",
    experiments=5,
    episodes=episodes_to_epsilon(0.98),
    gamma=0.99,
    # Table A-6 prints α_actor 0.001 and α_critic 0.0001, the reverse of the DDPG paper's
    # (Lillicrap et al.: actor 1e-4, critic 1e-3). As printed, 2 of 3 seeds balance from rest
    # by episode 90 and one never swings up; the other way round, 3 of 3 balance by episode
    # 30, as Example 2.6's "after about 60 episodes". We read the table as swapped; the
    # fig2-pendulum study runs both (docs/reproduction/README.md, chapter 2).
    actor_lr=1e-4,
    critic_lr=1e-3,
    buffer_size=100_000,
    episode_steps=300,  # 15 s
    target_update_steps=100,
    actor_hidden=400,
    actor_layers=2,
    critic_hidden=400,
    critic_layers=2,
    leaky_slope=0.0,  # ReLU
    exploration_decay=0.98,
)


def presets() -> dict[str, Preset]:
    """Every preset by name, in a stable order (thesis experiments, then the pendulum)."""
    return dict(_PRESETS)


def preset(name: str) -> ExperimentConfig:
    """The config of preset ``name``; an unknown name raises ``ValueError`` listing them."""
    try:
        return _PRESETS[name].config
    except KeyError:
        close = difflib.get_close_matches(name, _PRESETS, n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown preset {name!r}.{hint} Presets: {', '.join(_PRESETS)}") from None


__all__ = ["Preset", "preset", "presets"]
