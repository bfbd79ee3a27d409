"""Beyond the thesis (issue 40): Helmer et al.'s planar quadcopter, the coupled task where
a curriculum is meant to pay (the thesis cites their result, its summary and Part I §1,
but never runs flexible DDPG on it)."""

from __future__ import annotations

from flexrl_core.studies.spec import Claim, Scale, Study, Variant

# -- beyond the thesis (issue 40): Helmer et al.'s quadcopter, where flexible should win ---
# How the scale was found (issue 40 §2): normal DDPG, 3 seeds x 60 episodes of 250 steps,
# evaluated every 10 episodes from 10 starts (2-core AMD EPYC, AVX2, shared with the test
# suite). At Table 4's 1e-4 learning rates it rose from 5.9 to 27 of 250; at 1e-3 from 14
# to 116 at episode 60 and still climbing (the zero-action policy crashes, 76-113). So:
# 1e-3, and five times the probe's length, 300 episodes, the Reacher presets' horizon.
QC_SCALE_NOTE = (
    "5 seeds x 300 episodes of 250 steps (5 s), learning rates 1e-3, switches at 40 (and "
    "80 for three stages), evaluation every 5 episodes from 10 starts; every variant the "
    "same episodes. Found by a probe: normal DDPG at 1e-3 climbed from 14 to 116 of 250 in "
    "60 episodes and was still rising; at Table 4's 1e-4 it reached 27."
)
# Claims fixed before the runs (issue 40 §2). Every variant runs the same episodes, so the
# curriculum cannot look better by being shorter; episodes to the threshold count from the
# run's start, but only from the last stage on (the altitude stage alone scores its own
# reward, not the whole task's).
_HELMER_CLAIMS = (
    Claim(
        "flexible-reaches-sooner",
        "Helmer et al. (2018): flexible learning reaches normal's level in fewer iterations; "
        "here: 80% of normal DDPG's final return in <= 0.7x its episodes, CI below 1",
        "reaches_sooner",
        a="flexible",
        b="normal",
        margin=0.7,
    ),
    Claim(
        "flexible-3-reaches-sooner",
        "one stage beyond Helmer: the three-stage curriculum reaches it in <= 0.7x as well",
        "reaches_sooner",
        a="flexible-3",
        b="normal",
        margin=0.7,
    ),
    Claim(
        "flexible-ends-as-high",
        "flexible DDPG ends as high as normal DDPG (within 15% of the larger mean, or above)",
        "not_below",
        a="flexible",
        b="normal",
    ),
    Claim(
        "flexible-3-ends-as-high",
        "the three-stage curriculum ends as high as normal DDPG",
        "not_below",
        a="flexible-3",
        b="normal",
    ),
    Claim(
        "flexible-keeps-altitude",
        "the stage-0 altitude policy is kept after the switch (its reward component stays "
        "above its untrained level)",
        "retained",
        a="flexible",
        component="altitude",
    ),
    # the coupling index of the final policies, for the report's sentence: does the policy
    # that learned altitude alone first use the altitude states less for its pitch moment,
    # and the pitch states less for its thrust, than normal DDPG's? (No thesis claim: the
    # quadcopter's sub-tasks are coupled, a level hover at a tilt needs more thrust.)
    Claim(
        "normal-couples-moment-to-altitude",
        "normal DDPG's pitch moment depends on the altitude states more than flexible's",
        "couples_more",
        a="normal",
        b="flexible",
        network="actor",
        action="pitch/moment",
        group="altitude",
    ),
    Claim(
        "normal-couples-thrust-to-pitch",
        "normal DDPG's thrust depends on the pitch states more than flexible's",
        "couples_more",
        a="normal",
        b="flexible",
        network="actor",
        action="altitude/thrust",
        group="pitch",
    ),
)

HELMER_QUADCOPTER = Study(
    name="helmer-quadcopter",
    title="Quadcopter: normal vs flexible DDPG (Helmer et al.'s curriculum, and three stages)",
    figure="beyond: Helmer et al. 2018",
    comparison="normal DDPG, flexible DDPG with Helmer et al.'s curriculum (altitude, then "
    "everything) and a three-stage curriculum (altitude, + pitch, + horizontal) on the planar "
    "quadcopter, all for the same episodes",
    variants=(
        Variant("normal", "quadcopter2d-ddpg", label="normal DDPG"),
        Variant("flexible", "quadcopter2d-flexible", label="flexible DDPG (Helmer)"),
        Variant("flexible-3", "quadcopter2d-flexible-3", label="flexible DDPG, 3 stages"),
    ),
    claims=_HELMER_CLAIMS,
    scales={
        "medium": Scale(
            seeds=5,
            eval_interval=5,
            note=QC_SCALE_NOTE,
        ),
    },
)
