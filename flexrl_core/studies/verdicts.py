"""The thesis's claims judged from the CIs: ``reproduced``, ``not reproduced`` or
``inconclusive`` (``pending`` while a run it needs has not finished; ``not judged`` at a
smoke scale, on one seed, or where a staged claim has fewer than two evaluations in stage
0: see :func:`unjudgeable`).

Each rule is a plain function of per-seed arrays (see ``stats.py``); a verdict is decided
only by where a 95% CI lies, never by a point estimate alone. The CIs are t-intervals
(``stats.py`` says why: they keep their 95% at 5 seeds, a percentile bootstrap does not):
Welch's for a difference between two variants, Student's (paired, for a gain or a drop of
the same seeds) for one variant's mean. Episodes in the evidence count from 1, as the
dashboard and the report's plots do: "episode N" is the policy after N training episodes
(a stored 0-based evaluation index e reads e + 1).

Pairwise claims compare the two variants at the last evaluation both have reached (their
common horizon: the end of the run once both finished).

- ``greater`` (a ≫ b): the CI of mean(final a) - mean(final b) lies above 0 -> reproduced,
  below 0 -> not reproduced, else inconclusive. ("≫" is judged as ">": how much more is in
  the evidence, not in the verdict.)
- ``similar`` (a ≈ b): with margin m = ``claim.margin`` x the larger |final mean|, the CI of
  the difference inside [-m, m] -> reproduced, wholly outside it -> not reproduced.
- ``faster`` (a learns faster than b): the same rule as ``greater`` on the area under the
  curve (the mean return over training).
- ``learns_after_switch``: gain within stage 0 (last stage-0 evaluation minus the first) has
  a CI inside ±m and the gain after the switch a CI above m -> reproduced; a stage-0 gain
  CI above m, or a post-switch gain CI below m, -> not reproduced. m = margin x |final|.
- ``component_not_learned``: the component's final return has a CI under m = margin x the
  best component's final mean, and another component was learned (its gain from the first
  evaluation to the last has a CI above m) -> reproduced; above m -> not reproduced. Under
  m while no other component was learned either -> inconclusive: a run that learned
  nothing says nothing about one part of the task (stats version 3; before, it counted as
  reproduced, as fig7-1 at 120 episodes showed).
- ``retained``: the component at the first evaluation after the switch, minus its value at
  the first evaluation of the run, has a CI above 0 -> reproduced (part of the stage-0
  skill survived), below or at 0 -> not reproduced; inconclusive when stage 0 did not
  itself learn (its gain CI reaches 0).
- ``drop_and_recover``: the drop at the switch has a CI above 0 and the mean curve regains
  its pre-switch level within the run -> reproduced; a drop CI below 0 (no drop) or no
  recovery -> not reproduced.
- ``not_below`` (a ends as high as b; issue 40): with m as in ``similar``, the CI of the
  final difference above -m -> reproduced, below -m -> not reproduced (non-inferiority:
  ending higher also counts).
- ``reaches_sooner`` (issue 40, Helmer et al.'s claim; the goal of issues 15 and 22): a's
  mean curve reaches 80% of b's final mean return, counted from a's last stage on, in at
  most ``margin`` x the episodes b's needs (``stats.episodes_to_threshold_ratio``): ratio
  <= margin with its CI's upper end below 1 -> reproduced; the CI's lower end above margin,
  or a never reaching it -> not reproduced; inconclusive where b did not learn (it stood
  at 80% at its first evaluation). The one verdict that rests on a percentile bootstrap
  (a ratio of first crossings has no t-form), which under-covers at 5 seeds: its evidence
  says so.
- ``couples_more`` (issue 21 §1; thesis Fig. 5-4, ch. 7): the coupling index's cell
  (``action`` row, sub-task ``group`` column, row-normalised) of a's network at its last
  checkpoint, minus b's: the same rule as ``greater``.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from flexrl_core.studies.spec import coupling_key
from flexrl_core.studies.stats import (
    Interval,
    auc,
    difference_ci,
    episodes_to_threshold_ratio,
    interval_estimate,
    mean,
    switch_effect,
)

THRESHOLD_FRACTION = 0.8  # reaches_sooner: the fraction of b's final mean return

REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE, PENDING, NOT_JUDGED = (
    "reproduced",
    "not reproduced",
    "inconclusive",
    "pending",
    "not judged",
)
STAGED = ("learns_after_switch", "retained", "drop_and_recover")
"""Claims that read a gain or a level within stage 0: they need two evaluations in it."""


def unjudgeable(claim: dict[str, Any], needed: list[CurveData], scale: str | None) -> str | None:
    """Why a claim cannot be judged by its own rule at all, or None (issue 41 §1). A smoke
    scale runs a few episodes to test the machinery, and its returns (about 0.001 after 4
    episodes of fig7) say nothing about the thesis; one seed gives no confidence interval;
    a gain within stage 0 needs two evaluations there. Such a claim gets ``not judged``,
    with what the rule alone would have read kept as ``provisional``, never a badge that
    reads as a finding."""
    if scale == "smoke":
        return "smoke scale tests the machinery, not the claim"
    seeds = min(x.returns.shape[0] for x in needed)
    if seeds < 2:
        return "one seed: no confidence interval to judge by"
    if claim["kind"] in STAGED:
        first_switch = min((s for x in needed for s in x.switches), default=None)
        before = [int((x.episodes < first_switch).sum()) for x in needed] if first_switch else []
        if first_switch is None or min(before) < 2:
            return "fewer than two evaluations before the switch: no gain within stage 0"
    return None


class CurveData:
    """One variant's evaluations: ``returns (seeds, points)``, ``components (seeds, points,
    C)`` at ``episodes (points,)``; ``switches`` are the stage start episodes after 0."""

    def __init__(
        self,
        episodes: np.ndarray,
        returns: np.ndarray,
        components: np.ndarray,
        component_names: list[str],
        switches: list[int],
        finished: bool,
        coupling: dict[str, np.ndarray] | None = None,
    ) -> None:
        self.episodes, self.returns, self.components = episodes, returns, components
        self.component_names, self.switches, self.finished = component_names, switches, finished
        self.coupling = coupling or {}
        """``coupling_key`` -> per-seed cell at the last checkpoint (``couples_more``)."""

    def component(self, name: str) -> np.ndarray:
        if name not in self.component_names:
            raise ValueError(
                f"no reward component {name!r}; components: {', '.join(self.component_names)}"
            )
        return self.components[:, :, self.component_names.index(name)]

    @property
    def final(self) -> np.ndarray:
        return self.returns[:, -1]

    def until(self, episode: int) -> CurveData:
        """The evaluations up to ``episode`` (to compare two runs at a common horizon)."""
        keep = self.episodes <= episode
        return CurveData(
            self.episodes[keep],
            self.returns[:, keep],
            self.components[:, keep],
            self.component_names,
            self.switches,
            self.finished,
            self.coupling,
        )


def common_horizon(a: CurveData, b: CurveData) -> int:
    """The last evaluated episode both curves have reached."""
    return int(min(a.episodes[-1], b.episodes[-1]))


def episode_number(index: int) -> int:
    """A stored 0-based episode index as the reports count it: the policy after index + 1
    training episodes (``static/js/format.js: episodeNumber``)."""
    return int(index) + 1


def num(x: float) -> str:
    """A return for reading: one decimal from 10 on, three significant digits below."""
    return f"{x:.1f}" if abs(x) >= 10 else f"{x:.3g}"


def _fmt(i: Interval) -> str:
    return f"{num(i.point)} [{num(i.low)}, {num(i.high)}]"


def equivalence(d: Interval, m: float) -> str:
    """The ``similar`` rule: the CI of a difference inside [-m, m] -> reproduced, wholly
    beyond one end -> not reproduced, else inconclusive (also bf16's learning parity,
    benchmarks/precision_learning.py)."""
    if -m <= d.low and d.high <= m:
        return REPRODUCED
    if d.low > m or d.high < -m:
        return NOT_REPRODUCED
    return INCONCLUSIVE


def _ordered(d: Interval, threshold: float = 0.0) -> str:
    if d.low > threshold:
        return REPRODUCED
    if d.high < threshold:
        return NOT_REPRODUCED
    return INCONCLUSIVE


def judge(
    claim: dict[str, Any], data: dict[str, CurveData], scale: str | None = None
) -> dict[str, Any]:
    """``{verdict, evidence, numbers}`` for one claim (a ``Claim`` as a dict); at a
    ``scale`` or on runs that cannot judge it (:func:`unjudgeable`), ``not judged``."""
    kind, margin = claim["kind"], float(claim.get("margin", 0.15))
    a = data.get(claim["a"])
    b = data.get(claim.get("b") or "")
    needed = [a] + ([b] if claim.get("b") else [])
    if any(x is None or x.returns.size == 0 for x in needed):
        return {"verdict": PENDING, "evidence": "no evaluations yet", "numbers": {}}
    assert a is not None  # checked just above, with every other run it needs
    present = cast("list[CurveData]", needed)
    out = _judge(kind, margin, claim, a, b)
    if not all(x.finished for x in present) and out["verdict"] != PENDING:
        out = {
            **out,
            "verdict": PENDING,
            "provisional": out["verdict"],
            "evidence": "so far (a run it needs has not finished): " + out["evidence"],
        }
    elif out["verdict"] != PENDING and (why := unjudgeable(claim, present, scale)):
        out = {
            **out,
            "verdict": NOT_JUDGED,
            "provisional": out["verdict"],
            "evidence": f"not judged: {why} (the rule alone would read {out['verdict']}: "
            f"{out['evidence']})",
        }
    return out


def _judge(
    kind: str, margin: float, claim: dict[str, Any], a: CurveData, b: CurveData | None
) -> dict[str, Any]:
    if kind == "reaches_sooner":
        assert b is not None
        return _reaches_sooner(margin, claim, a, b)
    if kind in ("greater", "similar", "faster", "not_below"):
        assert b is not None
        horizon = common_horizon(a, b)  # a run still training is compared where both are
        a, b = a.until(horizon), b.until(horizon)
        if kind == "faster":
            xa, xb = auc(a.returns, a.episodes), auc(b.returns, b.episodes)
            what = (
                f"area under the curve to episode {episode_number(horizon)} (mean return "
                "over training)"
            )
        else:
            xa, xb = a.final, b.final
            what = f"return at episode {episode_number(horizon)}"
        d = difference_ci(xa, xb)
        ia, ib = interval_estimate(xa, mean), interval_estimate(xb, mean)
        numbers = {
            "horizon": horizon,
            "a": ia.to_dict(),
            "b": ib.to_dict(),
            "difference": d.to_dict(),
        }
        text = f"{what}: {claim['a']} {_fmt(ia)}, {claim['b']} {_fmt(ib)}; difference {_fmt(d)}"
        if kind == "similar":
            m = margin * max(abs(ia.point), abs(ib.point))
            numbers["margin"] = m
            text += f"; equivalence margin ±{num(m)} ({margin:.0%} of the larger mean)"
            verdict = equivalence(d, m)
        elif kind == "not_below":
            m = margin * max(abs(ia.point), abs(ib.point))
            numbers["margin"] = m
            text += f"; non-inferiority margin -{num(m)} ({margin:.0%} of the larger mean)"
            verdict = _ordered(d, -m)
        else:
            verdict = _ordered(d)
        return {"verdict": verdict, "evidence": text, "numbers": numbers}

    if kind == "learns_after_switch":
        if not a.switches:
            return {
                "verdict": INCONCLUSIVE,
                "evidence": "the variant has no stage switch",
                "numbers": {},
            }
        sw = a.switches[0]
        ep = a.episodes
        i_end0 = np.nonzero(ep < sw)[0][-1]
        gain0 = interval_estimate(a.returns[:, i_end0] - a.returns[:, 0], mean)
        gain1 = interval_estimate(a.returns[:, -1] - a.returns[:, i_end0], mean)
        m = margin * abs(a.final.mean())
        text = (
            f"gain within stage 0 (episode {episode_number(ep[0])} to "
            f"{episode_number(ep[i_end0])}) {_fmt(gain0)}; gain after the switch (to episode "
            f"{episode_number(ep[-1])}) {_fmt(gain1)}; margin {num(m)}"
        )
        if gain0.low > m or gain1.high < m:
            verdict = NOT_REPRODUCED
        elif -m <= gain0.low and gain0.high <= m and gain1.low > m:
            verdict = REPRODUCED
        else:
            verdict = INCONCLUSIVE
        numbers = {"gain_stage0": gain0.to_dict(), "gain_after": gain1.to_dict(), "margin": m}
        return {"verdict": verdict, "evidence": text, "numbers": numbers}

    if kind == "component_not_learned":
        comp = a.component(claim["component"])[:, -1]
        best = max(float(a.components[:, -1, c].mean()) for c in range(len(a.component_names)))
        m = margin * best
        f = interval_estimate(comp, mean)
        text = (
            f"final {claim['component']} return {_fmt(f)}; threshold {num(m)} "
            f"({margin:.0%} of the best component's final mean {num(best)})"
        )
        numbers = {"final": f.to_dict(), "threshold": m}
        others = [c for c in a.component_names if c != claim["component"]]
        learned = None
        if others:  # the other component that learned most, by its gain over the run
            gains = {c: a.component(c)[:, -1] - a.component(c)[:, 0] for c in others}
            name = max(gains, key=lambda c: float(gains[c].mean()))
            learned = interval_estimate(gains[name], mean)
            text += (
                f"; {name} gained {_fmt(learned)} from episode {episode_number(a.episodes[0])} "
                f"to {episode_number(a.episodes[-1])}"
            )
            numbers["learned"] = {"component": name, **learned.to_dict()}
        if f.low > m:
            verdict = NOT_REPRODUCED
        elif f.high < m and (learned is None or learned.low > m):
            verdict = REPRODUCED
        else:
            verdict = INCONCLUSIVE
            if f.high < m:
                text += ": not clearly above the threshold, so nothing was shown learned"
        return {"verdict": verdict, "evidence": text, "numbers": numbers}

    if kind == "retained":
        if not a.switches:
            return {
                "verdict": INCONCLUSIVE,
                "evidence": "the variant has no stage switch",
                "numbers": {},
            }
        comp = a.component(claim["component"])
        eff = switch_effect(comp, a.episodes, a.switches[0])
        if eff is None:
            return {
                "verdict": PENDING,
                "evidence": "no evaluation after the switch yet",
                "numbers": {},
            }
        episodes = list(a.episodes)
        i, j = episodes.index(eff.before_episode), episodes.index(eff.after_episode)
        learned = interval_estimate(comp[:, i] - comp[:, 0], mean)
        kept = interval_estimate(comp[:, j] - comp[:, 0], mean)
        frac = kept.point / learned.point if learned.point else float("nan")
        first = episode_number(episodes[0])
        text = (
            f"{claim['component']}: stage 0 gained {_fmt(learned)} (episode {first} to "
            f"{episode_number(eff.before_episode)}); after the switch (episode "
            f"{episode_number(eff.after_episode)}) it is {_fmt(kept)} above episode {first}, "
            + (f"{frac:.0%} of the gain kept" if np.isfinite(frac) else "no gain to keep")
            + "; drop "
            f"{_fmt(eff.drop)}"
        )
        if learned.low <= 0:
            verdict = INCONCLUSIVE
            text += "; stage 0 did not learn clearly, so nothing to retain"
        else:
            verdict = (
                REPRODUCED if kept.low > 0 else NOT_REPRODUCED if kept.high <= 0 else INCONCLUSIVE
            )
        numbers = {
            "stage0_gain": learned.to_dict(),
            "kept": kept.to_dict(),
            "fraction_kept": frac if np.isfinite(frac) else None,
            "drop": eff.drop.to_dict(),
        }
        return {"verdict": verdict, "evidence": text, "numbers": numbers}

    if kind == "drop_and_recover":
        if not a.switches:
            return {
                "verdict": INCONCLUSIVE,
                "evidence": "the variant has no stage switch",
                "numbers": {},
            }
        eff = switch_effect(a.returns, a.episodes, a.switches[0])
        if eff is None:
            return {
                "verdict": PENDING,
                "evidence": "no evaluation after the switch yet",
                "numbers": {},
            }
        rec = eff.recovery_episodes
        text = (
            f"drop at the switch (episode {episode_number(eff.before_episode)} -> "
            f"{episode_number(eff.after_episode)}) "
            f"{_fmt(eff.drop)}; recovered to the pre-switch level "
            + (f"{rec} episodes after the switch" if rec is not None else "never, within the run")
        )
        if eff.drop.high < 0 or (eff.drop.low > 0 and rec is None):
            verdict = NOT_REPRODUCED
        elif eff.drop.low > 0:
            verdict = REPRODUCED
        else:
            verdict = INCONCLUSIVE
        return {
            "verdict": verdict,
            "evidence": text,
            "numbers": {"drop": eff.drop.to_dict(), "recovery_episodes": rec},
        }

    if kind == "couples_more":
        assert b is not None
        key = coupling_key(claim)
        ca, cb = a.coupling.get(key), b.coupling.get(key)
        if ca is None or cb is None or not len(ca) or not len(cb):
            return {"verdict": PENDING, "evidence": "no checkpoint measured yet", "numbers": {}}
        d = difference_ci(ca, cb)
        ia, ib = interval_estimate(ca, mean), interval_estimate(cb, mean)
        text = (
            f"{claim['network']} coupling of {claim['action']} on {claim['group']}'s states "
            f"(its share of the action's row) at the last checkpoint: {claim['a']} {_fmt(ia)}, "
            f"{claim['b']} {_fmt(ib)}; difference {_fmt(d)}"
        )
        numbers = {"a": ia.to_dict(), "b": ib.to_dict(), "difference": d.to_dict()}
        return {"verdict": _ordered(d), "evidence": text, "numbers": numbers}

    raise ValueError(f"unknown claim kind {kind!r}")


def _reaches_sooner(
    goal: float, claim: dict[str, Any], a: CurveData, b: CurveData
) -> dict[str, Any]:
    """The ``reaches_sooner`` rule (module docstring)."""
    r = episodes_to_threshold_ratio(
        a.returns,
        a.episodes,
        b.returns,
        b.episodes,
        fraction=THRESHOLD_FRACTION,
        from_episode=int(a.switches[-1]) if a.switches else 0,
    )
    learned = r.reference_learned(b.episodes)
    text = (
        f"episodes to {THRESHOLD_FRACTION:.0%} of {claim['b']}'s final mean return "
        f"({num(r.threshold)}): {claim['a']} {r.episodes:.0f}"
        + (" (never reached: a lower bound)" if r.censored else "")
        + f", {claim['b']} {r.reference_episodes:.0f}; ratio {_fmt(r.ratio)} (percentile "
        f"bootstrap, a rough range at few seeds); goal <= {goal:g} with the CI below 1"
    )
    if not learned:
        verdict = INCONCLUSIVE
        text += f"; {claim['b']} did not learn (at the threshold from its first evaluation)"
    elif r.censored or r.ratio.low > goal:
        verdict = NOT_REPRODUCED
    elif r.ratio.point <= goal and r.ratio.high < 1.0:
        verdict = REPRODUCED
    else:
        verdict = INCONCLUSIVE
    numbers = {
        "ratio": r.ratio.to_dict(),
        "goal": goal,
        "threshold": r.threshold,
        "episodes": r.episodes,
        "reference_episodes": r.reference_episodes,
        "censored": r.censored,
        "reference_learned": learned,
    }
    return {"verdict": verdict, "evidence": text, "numbers": numbers}


def variant_verdict(verdicts: list[str]) -> str:
    """One word per variant over the claims about it."""
    if not verdicts:
        return "no claim"
    if PENDING in verdicts:
        return PENDING
    verdicts = [v for v in verdicts if v != NOT_JUDGED]
    if not verdicts:
        return NOT_JUDGED
    if all(v == REPRODUCED for v in verdicts):
        return REPRODUCED
    if NOT_REPRODUCED in verdicts:
        return NOT_REPRODUCED
    return INCONCLUSIVE
