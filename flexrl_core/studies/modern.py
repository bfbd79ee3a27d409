"""Does the curriculum help a modern learner? (issue 39 §3): the thesis's Figs. 7 and 8
with TD3 (Fujimoto et al. 2018) and SAC (Haarnoja et al. 2018) in DDPG's place.

Every variant is a preset of ``presets.py`` (Table 4's networks, learning rates and τ, so
that the learners differ from the DDPG studies beside them only in their update). The
claims are fixed here before any run of these studies was read (issue 39: "state the
claims before the runs"); they are Helmer's study's, per learner:

- flexible reaches 80 % of normal's final return in ≤ 0.7x normal's episodes, with the
  CI's upper end below 1 (``reaches_sooner``, stats version 3);
- flexible ends as high as normal (``not_below``).

On TwoCartpoles decentralized TD3 and SAC (``[td3] decentralized = true``: one learner
per cartpole, thesis §3-3) are a third variant, judged as Fig. 7 judged decentralized
DDPG: above normal. The Reacher's reward does not split by link, so it has no
decentralized variant (the config refuses one).
"""

from __future__ import annotations

from flexrl_core.studies.spec import Claim, Scale, Study, Variant

LEARNERS = {"td3": "TD3", "sac": "SAC"}

# How the scales were found (issue 39 §3: "at a scale where the normal learner learns").
# The Reacher: a probe of normal TD3 (the preset, 3 seeds x 120 episodes of 250 steps,
# fig8's medium scale, where normal DDPG learns: 48 -> 141) rose from 48.8 at episode 10
# to 78.8 at 120, still rising (2-core AMD EPYC, AVX2, beside the test suite): it learns
# there, more slowly than DDPG, so fig8's medium scale it is. TwoCartpoles: fig7's medium
# scale is the shortest in which normal DDPG learns (flat through episode 160 of a
# 200-episode probe); a probe of normal TD3 there reached 171.8 at episode 10 and was
# stopped at 15 (3 seeds x 1000 steps: hours of CPU for each of TD3 and SAC). The study
# runs at fig7's scale, so that its curves compare with fig7's DDPG, and its normal
# variants are the check: if they do not learn in 250 episodes, stats version 3 calls
# every claim against them inconclusive, and the scale must grow.
FIG7_MODERN_NOTE = (
    "fig7's medium scale: 5 seeds (thesis 15) x 250 episodes (thesis 500) of 1000 steps, "
    "switch at episode 50, evaluation every 10 episodes from 10 starts: the shortest in "
    "which normal DDPG learns; normal TD3 and SAC are checked by their own curves."
)
FIG8_MODERN_NOTE = (
    "fig8's medium scale: 5 seeds (thesis 30) x 120 episodes (thesis 300) of 250 steps "
    "(5 s), switch kept at 50, evaluation every 5 episodes from 10 starts; a probe of "
    "normal TD3 (3 seeds) rose from 49 to 79 there."
)


def _variants(**presets: str) -> tuple[Variant, ...]:
    """``kind-learner`` variants, for each learner, of the presets ``kind="name-{}"``."""
    return tuple(
        Variant(f"{kind}-{learner}", preset.format(learner), label=f"{kind} {name}")
        for learner, name in LEARNERS.items()
        for kind, preset in presets.items()
    )


def _sooner_and_as_high(learner: str, name: str) -> tuple[Claim, ...]:
    flexible, normal = f"flexible-{learner}", f"normal-{learner}"
    return (
        Claim(
            f"flexible-{learner}-reaches-sooner",
            f"flexible {name} reaches 80% of normal {name}'s final return in <= 0.7x its "
            "episodes, CI below 1 (issue 39 §3)",
            "reaches_sooner",
            a=flexible,
            b=normal,
            margin=0.7,
        ),
        Claim(
            f"flexible-{learner}-ends-as-high",
            f"flexible {name} ends as high as normal {name} (within 15% of the larger mean, "
            "or above)",
            "not_below",
            a=flexible,
            b=normal,
        ),
    )


def _fig7_claims(learner: str, name: str) -> tuple[Claim, ...]:
    return (
        *_sooner_and_as_high(learner, name),
        Claim(
            f"decentralized-{learner}-beats-normal",
            f"decentralized {name} > normal {name} on TwoCartpoles (as Fig. 7 found for DDPG)",
            "greater",
            a=f"decentralized-{learner}",
            b=f"normal-{learner}",
        ),
    )


FIG7_MODERN = Study(
    name="fig7-modern",
    title="TwoCartpoles: normal vs flexible vs decentralized TD3 and SAC",
    figure="Fig. 7, modern learners",
    comparison="normal, flexible (Table 2 curriculum, switch at episode 50) and "
    "decentralized TD3 and SAC on TwoCartpoles, Table 4's networks",
    variants=_variants(
        normal="two-cartpoles-{}",
        flexible="two-cartpoles-flexible-{}",
        decentralized="two-cartpoles-decentralized-{}",
    ),
    claims=tuple(c for learner, name in LEARNERS.items() for c in _fig7_claims(learner, name)),
    scales={"medium": Scale(seeds=5, episodes=250, eval_interval=10, note=FIG7_MODERN_NOTE)},
)

FIG8_MODERN = Study(
    name="fig8-modern",
    title="Reacher: normal vs flexible TD3 and SAC (switch at 50)",
    figure="Fig. 8, modern learners",
    comparison="normal and flexible (Table 3 curriculum, switch at episode 50) TD3 and SAC "
    "on the two-link Reacher, Table 4's networks",
    variants=_variants(normal="reacher-{}", flexible="reacher-flexible-{}-50"),
    claims=tuple(
        c for learner, name in LEARNERS.items() for c in _sooner_and_as_high(learner, name)
    ),
    scales={
        "medium": Scale(
            seeds=5, episodes=120, episode_steps=250, eval_interval=5, note=FIG8_MODERN_NOTE
        )
    },
)
