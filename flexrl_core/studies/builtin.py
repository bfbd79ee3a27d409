"""The thesis's figures with learning curves as studies: fig7, fig8, fig5-3, fig6-1, fig7-1;
chapter 2's preliminary study, fig2-maze and fig2-pendulum; and beyond-twocartpoles,
beyond-reacher: the thesis's recommendations measured (issue 15).

``medium`` scales are sized for a 2-core CPU from the speed measured on this machine
(TwoCartpoles, 5 experiments batched, 1000 steps, shared by five processes: 11-29 s per
training episode, twice that for decentralized DDPG with its two learners per
experiment). Each says in its ``note`` what was cut; only fig7's was run and timed.
"""

from __future__ import annotations

import difflib

from flexrl_core.studies.helmer import HELMER_QUADCOPTER
from flexrl_core.studies.modern import FIG7_MODERN, FIG8_MODERN
from flexrl_core.studies.spec import Claim, Scale, Study, StudyError, Sweep, Variant

_RETAINED = (
    "the stage-0 policy is partly retained after the switch (thesis ch. 5 of Part I, "
    "Fig. 7 discussion)"
)

# TwoCartpoles at medium scale (issue 25): normal DDPG must learn in it. Measured here, it
# (Table 4, 3 seeds x 200 episodes of 1000 steps) stayed flat at 131-183 through episode 160
# and reached 239-245 by episodes 170-200; at the old medium scale (80 episodes of 500
# steps) it never started, so every claim against it was inconclusive.
_COUPLED = (
    "with a single-column critic the final policy of cart 2 depends on cart 1's states (an "
    "unnecessary coordination, Fig. 5-1); with a multi-column critic it does so less "
    "(Fig. 5-4)"
)


def _coupled(suffix: str = "") -> Claim:
    """Figs. 5-1 / 5-4 as a claim (issue 21 §1): the actor's coupling index, cell
    (cart2/force, cart1), single- above multi-column."""
    return Claim(
        "single-couples-cart2-to-cart1",
        _COUPLED + suffix,
        "couples_more",
        a="single-column",
        b="multi-column",
        network="actor",
        action="cart2/force",
        group="cart1",
    )


_MEDIUM_TC_EPISODES = 250
_MEDIUM_TC_NOTE = (
    "5 seeds (thesis 15) x 250 episodes (thesis 500) of 1000 steps (the thesis's), switch "
    "at episode 50 (the thesis's), evaluation every 10 episodes from 10 starts (the "
    "thesis's): the shortest run in which normal DDPG learns (it rose only after episode "
    "160 in a 200-episode test). Several hours of one core (`flexrl studies --estimate`)."
)

_HORIZON_NOTE = (
    "the thesis's horizon: {episodes} episodes of 1000 steps, switch at episode {switch}, "
    "evaluation every 10 episodes from 10 starts, with 5 seeds (thesis 15). Many hours of "
    "one core (`flexrl studies --estimate`): it runs across sessions, in turns "
    "(`--chunk`), and resumes exactly (issue 24)."
)

FIG7 = Study(
    name="fig7",
    title="TwoCartpoles: normal vs flexible vs decentralized DDPG",
    figure="Fig. 7",
    comparison="normal DDPG, flexible DDPG (Table 2 curriculum; the thesis switches at "
    "episode 50) and decentralized DDPG on TwoCartpoles",
    variants=(
        Variant("normal", "two-cartpoles-ddpg", label="normal DDPG"),
        Variant("flexible", "two-cartpoles-flexible", label="flexible DDPG"),
        Variant("decentralized", "two-cartpoles-decentralized", label="decentralized DDPG"),
    ),
    claims=(
        Claim(
            "decentralized-beats-normal",
            "decentralized DDPG ≫ normal DDPG on TwoCartpoles (Fig. 7)",
            "greater",
            a="decentralized",
            b="normal",
        ),
        Claim(
            "decentralized-beats-flexible",
            "decentralized DDPG ≫ flexible DDPG on TwoCartpoles (Fig. 7)",
            "greater",
            a="decentralized",
            b="flexible",
        ),
        Claim(
            "flexible-similar-normal",
            "flexible DDPG ≈ normal DDPG on TwoCartpoles (Fig. 7)",
            "similar",
            a="flexible",
            b="normal",
        ),
        Claim("flexible-retains-cart1", _RETAINED, "retained", a="flexible", component="cart1"),
    ),
    scales={
        "medium": Scale(
            seeds=5,
            episodes=_MEDIUM_TC_EPISODES,
            eval_interval=10,
            note=_MEDIUM_TC_NOTE,
        ),
        "horizon": Scale(seeds=5, note=_HORIZON_NOTE.format(episodes=500, switch=50)),
    },
)

FIG8 = Study(
    name="fig8",
    title="Reacher: normal vs flexible DDPG switching at 50 and at 80",
    figure="Fig. 8",
    comparison="normal DDPG and flexible DDPG (Table 3 curriculum) switching at episode 50 "
    "and 80 on the two-link Reacher",
    variants=(
        Variant("normal", "reacher-ddpg", label="normal DDPG"),
        Variant("flexible", "reacher-flexible-50", label="flexible DDPG"),
    ),
    sweeps=(Sweep("flexible", "switch", (50, 80)),),
    claims=(
        Claim(
            "flexible-50-similar-normal",
            "Reacher: flexible (switch 50) ≈ or slightly below normal DDPG (Fig. 8)",
            "similar",
            a="flexible-switch=50",
            b="normal",
        ),
        Claim(
            "flexible-50-drop-recover",
            "Reacher: a drop at the switch and a steep recovery (Fig. 8, switch 50)",
            "drop_and_recover",
            a="flexible-switch=50",
        ),
        Claim(
            "flexible-80-drop-recover",
            "Reacher: a drop at the switch and a steep recovery (Figs. 15-16, switch 80)",
            "drop_and_recover",
            a="flexible-switch=80",
        ),
    ),
    scales={
        "medium": Scale(
            seeds=5,
            episodes=120,
            episode_steps=250,
            eval_interval=5,
            note="5 seeds (thesis 30) x 120 episodes (thesis 300) of 250 steps (5 s; the "
            "task's 1000, 20 s, are a choice: the thesis gives no episode length, and a reach "
            "takes about 1 s); switches kept at 50 and 80, so the switch-80 run gets 40 "
            "episodes of stage 1; evaluation every 5 episodes (thesis 10) from 10 starts "
            "(thesis). Measured: ~4.3 s of one core per episode of 5 batched seeds, ~26 min of "
            "CPU for the study (on a machine shared by five processes its wall time is "
            "several times that).",
        ),
        # issue 25 §3: the recovery after the switch, not reproduced at 120 episodes of 250
        # steps, at the thesis's 300 episodes and the task's 1000-step (20 s) episodes
        "horizon": Scale(
            seeds=5,
            note="the thesis's horizon: 300 episodes of 1000 steps (20 s, the task's; the "
            "thesis gives no episode length), switches at 50 and 80, evaluation every 10 "
            "episodes from 10 starts, with 5 seeds (thesis 30). About 3 h of one core here "
            "(`flexrl studies --estimate`): it runs across sessions, in turns (`--chunk`), "
            "and resumes exactly (issue 24).",
        ),
    },
)

FIG5_3 = Study(
    name="fig5-3",
    title="TwoCartpoles: single- vs multi-column critic",
    figure="Fig. 5-3",
    comparison="flexible DDPG on TwoCartpoles (switch 50) with the single-column and the "
    "multi-column critic",
    variants=(
        Variant("single-column", "two-cartpoles-flexible", label="single-column critic"),
        Variant("multi-column", "two-cartpoles-multi-column", label="multi-column critic"),
    ),
    claims=(
        Claim(
            "multi-column-faster",
            "the multi-column critic converges quicker than the single-column one (Fig. 5-3)",
            "faster",
            a="multi-column",
            b="single-column",
        ),
        Claim(
            "multi-column-retains-cart1", _RETAINED, "retained", a="multi-column", component="cart1"
        ),
        _coupled(),
    ),
    scales={
        "medium": Scale(
            seeds=5,
            episodes=_MEDIUM_TC_EPISODES,
            eval_interval=10,
            note=_MEDIUM_TC_NOTE,
        ),
        "horizon": Scale(seeds=5, note=_HORIZON_NOTE.format(episodes=500, switch=50)),
    },
)

FIG6_1 = Study(
    name="fig6-1",
    title="Weakly observable Cartpole: velocities hidden in stage 0",
    figure="Fig. 6-1",
    comparison="flexible DDPG on the Cartpole with both velocities hidden until the switch",
    variants=(Variant("weakly-observable", "cartpole-weakly-observable", label="flexible DDPG"),),
    claims=(
        Claim(
            "no-learning-in-stage-0",
            "weakly observable Cartpole: no learning in stage 0, learning after the switch "
            "(Fig. 6-1)",
            "learns_after_switch",
            a="weakly-observable",
        ),
    ),
    scales={
        "medium": Scale(
            seeds=5,
            episodes=150,
            switch_factor=0.5,
            note="5 seeds (thesis 15) x 150 episodes (thesis 300) of 1000 steps; switch at 50 "
            "(thesis 100). Measured: 2 h of wall time at nice 19 on a 2-core AMD EPYC shared "
            "with another study (docs/reproduction/fig6-1-medium.*).",
        ),
        "horizon": Scale(seeds=5, note=_HORIZON_NOTE.format(episodes=300, switch=100)),
    },
)

FIG7_1 = Study(
    name="fig7-1",
    title="Sparse TwoCartpoles: single- and multi-column critics",
    figure="Fig. 7-1",
    comparison="flexible DDPG on sparse TwoCartpoles (switch 200) with the single-column and "
    "the multi-column critic",
    variants=(
        Variant("single-column", "two-cartpoles-sparse", label="single-column critic"),
        Variant("multi-column", "two-cartpoles-sparse-multi-column", label="multi-column critic"),
    ),
    claims=(
        Claim(
            "single-cart2-not-learned",
            "sparse TwoCartpoles: cart 2 is never learned (Fig. 7-1, single-column)",
            "component_not_learned",
            a="single-column",
            component="cart2",
        ),
        Claim(
            "multi-cart2-not-learned",
            "sparse TwoCartpoles: cart 2 is never learned (Fig. 7-1, multi-column)",
            "component_not_learned",
            a="multi-column",
            component="cart2",
        ),
        _coupled(" (judged here on sparse TwoCartpoles, as ch. 7 uses the multi-column critic)"),
    ),
    scales={
        "medium": Scale(
            seeds=5,
            episodes=120,
            switch_factor=0.4,
            note="5 seeds (thesis 15) x 120 episodes (thesis 500) of 1000 steps; switch at 80 "
            "(thesis 200). Too short for its claims: the sparse reward's cart 1 was barely "
            "learned in 120 episodes, so cart 2's not being learned says nothing (use "
            "horizon). Measured: 2.5 h of wall time at nice 19 on a 2-core AMD EPYC shared "
            "with another study (docs/reproduction/fig7-1-medium.*).",
        ),
        "horizon": Scale(seeds=5, note=_HORIZON_NOTE.format(episodes=500, switch=200)),
    },
)

# -- beyond the thesis (issue 15): its recommendations against normal and flexible DDPG ----
# Each summary's variants carry ``episodes_to_threshold_ratio`` (episodes to 80% of normal
# DDPG's final return over normal DDPG's, 95% CI) and ``final_difference`` (against
# normal and flexible DDPG). The goal: <= 0.7 with the CI below 1.0 on both tasks.
_BEYOND_CLAIM = Claim(
    "flexible-similar-normal",
    "flexible DDPG ≈ normal DDPG (Figs. 7 and 8), the baseline the methods should beat",
    "similar",
    a="flexible",
    b="normal",
)
_BEYOND_GOAL = (
    "episodes to 80% of normal DDPG's final return: each method (Part I §9, ch. 11) "
    "against the thesis's flexible DDPG and normal DDPG; the goal is a ratio <= 0.7 with "
    "its CI below 1.0"
)

BEYOND_TWOCARTPOLES = Study(
    name="beyond-twocartpoles",
    title="TwoCartpoles: the thesis's recommendations, measured",
    figure="Fig. 7, §9",
    comparison=_BEYOND_GOAL + " (TwoCartpoles, Table 2 curriculum, switch 50)",
    variants=(
        Variant("normal", "two-cartpoles-ddpg", label="normal DDPG"),
        Variant("flexible", "two-cartpoles-flexible", label="flexible DDPG (thesis)"),
        Variant("low-noise", "two-cartpoles-low-noise", label="lower σ on learned action"),
        Variant("teacher", "two-cartpoles-teacher", label="scripted teacher + kept replay"),
        Variant("keep-replay", "two-cartpoles-keep-replay", label="replay kept"),
        Variant("mix-replay", "two-cartpoles-mix-replay", label="replay kept, 25% old"),
        Variant("progressive", "two-cartpoles-progressive", label="progressive critic"),
        Variant(
            "progressive-frozen",
            "two-cartpoles-progressive-frozen",
            label="progressive critic, frozen column",
        ),
        Variant("kickstart", "two-cartpoles-kickstart", label="kickstarting"),
        Variant("beyond", "two-cartpoles-beyond", label="all combined"),
    ),
    claims=(_BEYOND_CLAIM,),
    scales={
        "medium": Scale(
            seeds=5,
            episodes=_MEDIUM_TC_EPISODES,
            eval_interval=10,
            note="fig7's medium scale for every variant: " + _MEDIUM_TC_NOTE,
        ),
        # issue 40 §3: the length at which the curriculum search (issue 22) found normal
        # DDPG learning on TwoCartpoles, so that the ratios measure learning
        "horizon": Scale(
            seeds=5,
            episodes=300,
            eval_interval=10,
            note="5 seeds x 300 episodes of 1000 steps, switch at 50, evaluation every 10 "
            "episodes from 10 starts: the length at which the curriculum search found that "
            "normal DDPG learns (docs/beyond/search-twocartpoles-horizon.md). Ten variants: "
            "many hours of both cores; it runs across sessions and resumes exactly.",
        ),
    },
)

BEYOND_REACHER = Study(
    name="beyond-reacher",
    title="Reacher: the thesis's recommendations, measured",
    figure="Fig. 8, §9",
    comparison=_BEYOND_GOAL + " (Reacher, Table 3 curriculum, switch 50; no teacher: the "
    "outer link does not exist in stage 0)",
    variants=(
        Variant("normal", "reacher-ddpg", label="normal DDPG"),
        Variant("flexible", "reacher-flexible-50", label="flexible DDPG (thesis)"),
        Variant("low-noise", "reacher-low-noise", label="lower σ on learned action"),
        Variant("keep-replay", "reacher-keep-replay", label="replay kept"),
        Variant("mix-replay", "reacher-mix-replay", label="replay kept, 25% old"),
        Variant("progressive", "reacher-progressive", label="progressive critic"),
        Variant(
            "progressive-frozen",
            "reacher-progressive-frozen",
            label="progressive critic, frozen column",
        ),
        Variant("kickstart", "reacher-kickstart", label="kickstarting"),
        Variant("beyond", "reacher-beyond", label="all combined"),
    ),
    claims=(_BEYOND_CLAIM,),
    scales={
        "medium": Scale(
            seeds=5,
            episodes=120,
            episode_steps=250,
            eval_interval=5,
            note="fig8's medium scale for every variant: 5 seeds (thesis 30) x 120 episodes "
            "(thesis 300) of 250 steps (5 s), switch kept at 50, evaluation every 5 "
            "episodes from 10 starts. Nine variants, about 9 min of one core each; run in fig8's "
            "data folder, normal and flexible reuse fig8's runs.",
        )
    },
)

# -- chapter 2, the preliminary study (§2-4): the maze and the pendulum ------------------
FIG2_MAZE = Study(
    name="fig2-maze",
    title="Maze: Monte Carlo, SARSA, SARSA(λ) and Q-learning",
    figure="Figs. 2-8, 2-11, 2-14",
    comparison="first-visit Monte Carlo control, SARSA, backward SARSA(λ) (Examples "
    "2.1-2.3, Tables A-1..A-3) and Q-learning (Table A-2's settings) on the maze, each with "
    "its own ε decay, evaluated with the ε-greedy policy of the moment as the figures are "
    "and, for the claims, greedily",
    variants=(
        Variant("monte-carlo", "maze-monte-carlo", label="Monte Carlo"),
        Variant("sarsa", "maze-sarsa", label="SARSA"),
        Variant("sarsa-lambda", "maze-sarsa-lambda", label="SARSA(λ)"),
        Variant("q-learning", "maze-q-learning", label="Q-learning"),
        # the same runs' greedy policies: the ε-greedy curves above are partly each
        # example's own ε decay (ε at episode 600: 0.79, 0.55, 0.09, 0.55); the claims
        # are about the policy learned, so they are judged on these
        *(
            Variant(f"{v}-greedy", f"maze-{v}", {"eval_policy": "greedy"}, label=f"{k}, greedy")
            for v, k in (
                ("monte-carlo", "Monte Carlo"),
                ("sarsa", "SARSA"),
                ("sarsa-lambda", "SARSA(λ)"),
                ("q-learning", "Q-learning"),
            )
        ),
    ),
    claims=(
        Claim(
            "sarsa-lambda-faster-sarsa",
            "SARSA(λ) converges to the optimal policy faster than SARSA (§2-4-7)",
            "faster",
            a="sarsa-lambda-greedy",
            b="sarsa-greedy",
        ),
        Claim(
            "sarsa-lambda-faster-monte-carlo",
            "SARSA(λ) converges to the optimal policy faster than Monte Carlo control (§2-4-7)",
            "faster",
            a="sarsa-lambda-greedy",
            b="monte-carlo-greedy",
        ),
    ),
    scales={
        "medium": Scale(
            seeds=10,
            episodes=600,
            eval_interval=10,
            note="10 seeds x 600 episodes for every learner (SARSA(λ)'s own budget, ε to "
            "0.1, is 575; SARSA's and Q-learning's 2301, Monte Carlo's 5755), evaluated "
            "every 10 episodes by 10 episodes from the blue square: the claims compare the "
            "greedy policies' learning over the first 600 episodes, where the thesis's "
            "figures show SARSA(λ) converged. A few minutes of one core.",
        )
    },
)

FIG2_PENDULUM = Study(
    name="fig2-pendulum",
    title="Pendulum swing-up: DQN against DDPG",
    figure="Figs. 2-18, 2-24",
    comparison="DQN (Example 2.4, Table A-4; target copied every 100 steps, not 10) and "
    "DDPG as Table A-6 sets it (Example 2.6; actor 1e-4, critic 1e-3, and as printed, "
    "1e-3 and 1e-4) on the (θ, θ̇) pendulum, evaluated from rest hanging down; all over "
    "10 s episodes so their returns compare",
    variants=(
        # DDPG evaluates its deterministic policy; DQN's greedy one is the like for like.
        # The thesis evaluates both "stochastic ... until ε is 0.1" (Figs. 2-18, 2-24):
        # dqn-behaviour is DQN's so.
        Variant("dqn", "pendulum-dqn", {"eval_policy": "greedy"}, label="DQN, greedy"),
        Variant("dqn-behaviour", "pendulum-dqn", label="DQN, ε-greedy (Fig. 2-18)"),
        # Table A-6 has 15 s episodes; 10 s here, as DQN's, so that both returns count the
        # same 200 steps (the thesis plots each against its own scale)
        Variant("ddpg", "pendulum-ddpg-a6", {"episode_steps": 200}, label="DDPG (A-6)"),
        Variant(
            "ddpg-as-printed",
            "pendulum-ddpg-a6",
            {"episode_steps": 200, "actor_lr": 1e-3, "critic_lr": 1e-4},
            label="DDPG, Table A-6's rates as printed",
        ),
    ),
    claims=(
        Claim(
            "ddpg-faster-dqn",
            "DDPG balances after about 60 episodes, DQN after about 100 (Examples 2.4, "
            "2.6): DDPG learns faster",
            "faster",
            a="ddpg",
            b="dqn",
        ),
        Claim(
            "ddpg-similar-dqn",
            "both end balancing the pendulum (Figs. 2-18, 2-24): final returns alike",
            "similar",
            a="ddpg",
            b="dqn",
        ),
    ),
    scales={
        "medium": Scale(
            seeds=5,
            eval_interval=5,
            note="5 seeds x the thesis's 114 episodes (ε or σ x0.98 down to 0.1), evaluated "
            "every 5 episodes by 10 episodes from rest. DDPG's episodes are 10 s (Table "
            "A-6: 15 s) so that both learners' returns count the same steps.",
        )
    },
)

_BUILTIN: dict[str, Study] = {
    s.name: s
    for s in (
        FIG7,
        FIG8,
        FIG5_3,
        FIG6_1,
        FIG7_1,
        FIG2_MAZE,
        FIG2_PENDULUM,
        BEYOND_TWOCARTPOLES,
        BEYOND_REACHER,
        HELMER_QUADCOPTER,
        FIG7_MODERN,
        FIG8_MODERN,
    )
}


def builtin_studies() -> dict[str, Study]:
    return dict(_BUILTIN)


def builtin_study(name: str) -> Study:
    try:
        return _BUILTIN[name]
    except KeyError:
        close = difflib.get_close_matches(name, _BUILTIN, n=2)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise StudyError(
            f"unknown study {name!r}.{hint} Studies: {', '.join(_BUILTIN)} (or a TOML file)"
        ) from None
