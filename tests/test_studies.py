"""Studies: grid expansion, statistics against direct computations, verdicts, the report
in a real browser, resuming a killed study, and the Ray Tune path on a local Ray."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import own_ray_trial_pids, tune_trial_progress  # tests/ on sys.path

from flexrl_core.store import RunStore
from flexrl_core.studies import (
    StudyError,
    builtin_studies,
    builtin_study,
    expand,
    load_study,
    run_study,
    stats,
    study_from_dict,
)
from flexrl_core.studies.spec import study_id
from flexrl_core.studies.verdicts import (
    INCONCLUSIVE,
    NOT_REPRODUCED,
    REPRODUCED,
    CurveData,
    judge,
)

CHROMIUM = "/usr/bin/chromium"

TINY = """
name = "tiny"
title = "pendulum at two critic learning rates"
comparison = "normal DDPG on the pendulum with two critic learning rates"

[[variants]]
name = "base"
preset = "pendulum-quick"
overrides = {{eval_interval = 2, eval_starts = 2}}

[[sweeps]]
variant = "base"
field = "critic_lr"
values = [1e-3, 3e-4]

[[claims]]
id = "faster-lr"
text = "the larger critic learning rate ends higher"
kind = "greater"
a = "base-critic_lr=0.001"
b = "base-critic_lr=0.0003"

[scales.medium]
seeds = 2
episodes = {episodes}
episode_steps = {steps}
"""


def tiny_study(tmp_path: Path, episodes: int = 4, steps: int = 40) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY.format(episodes=episodes, steps=steps))
    return path


# -- grid expansion -----------------------------------------------------------------------
def test_builtin_studies_expand_at_every_scale():
    assert set(builtin_studies()) == {
        "fig7",
        "fig8",
        "fig5-3",
        "fig6-1",
        "fig7-1",
        "fig2-maze",
        "fig2-pendulum",
        "beyond-twocartpoles",
        "beyond-reacher",
        "helmer-quadcopter",
        "fig7-modern",
        "fig8-modern",
    }
    for study in builtin_studies().values():
        for scale in ("smoke", "medium", "thesis"):
            configs = expand(study, scale)
            assert configs, study.name
            for c in configs.values():
                assert c.experiments >= (5 if scale != "smoke" else 2)


def test_beyond_studies_run_at_their_figures_medium_scale():
    """beyond-twocartpoles and beyond-reacher compare against fig7's and fig8's baselines:
    at medium scale their normal and flexible variants are those figures' configs (the
    Reacher's once ran 1000-step episodes, four times fig8's, evaluated half as often)."""
    for beyond, figure, flexible in (
        ("beyond-twocartpoles", "fig7", "flexible"),
        ("beyond-reacher", "fig8", "flexible-switch=50"),
    ):
        ours, theirs = (
            expand(builtin_study(beyond), "medium"),
            expand(builtin_study(figure), "medium"),
        )
        for a, b in (("normal", "normal"), ("flexible", flexible)):
            got = ours[a].model_dump(mode="json", exclude={"name"})
            assert got == theirs[b].model_dump(mode="json", exclude={"name"}), (beyond, a)


def test_fig8_sweeps_the_switch_episode():
    configs = expand(builtin_study("fig8"), "thesis")
    assert list(configs) == ["normal", "flexible-switch=50", "flexible-switch=80"]
    assert configs["normal"].curriculum is None
    assert configs["flexible-switch=50"].curriculum[1].start_episode == 50
    assert configs["flexible-switch=80"].curriculum[1].start_episode == 80
    assert {c.experiments for c in configs.values()} == {30}  # Fig. 8 caption
    assert {c.episodes for c in configs.values()} == {300}


def test_scales_cut_what_they_say():
    fig7 = builtin_study("fig7")
    thesis, medium, smoke = (expand(fig7, s) for s in ("thesis", "medium", "smoke"))
    assert thesis["flexible"].experiments == 15 and thesis["flexible"].episodes == 500
    assert thesis["flexible"].curriculum[1].start_episode == 50
    # medium: long enough that normal DDPG learns (issue 25), at the thesis's switch and length
    assert medium["flexible"].experiments == 5 and medium["flexible"].episodes == 250
    assert medium["flexible"].episode_length() == 1000
    assert medium["flexible"].curriculum[1].start_episode == 50
    horizon = expand(fig7, "horizon")
    assert {(c.experiments, c.episodes, c.episode_length()) for c in horizon.values()} == {
        (5, 500, 1000)
    }
    assert horizon["flexible"].curriculum[1].start_episode == 50
    # smoke: the switch is clamped into the 4-episode run, both stages are visited
    assert 0 < smoke["flexible"].curriculum[1].start_episode < smoke["flexible"].episodes
    assert medium["decentralized"].algorithm == "decentralized"


def test_study_id_is_stable_and_follows_the_configs(tmp_path):
    fig7 = builtin_study("fig7")
    a = study_id(fig7, "smoke", expand(fig7, "smoke"))
    assert a == study_id(fig7, "smoke", expand(fig7, "smoke"))
    assert a.startswith("fig7-smoke-")
    assert a != study_id(fig7, "medium", expand(fig7, "medium"))
    s1 = load_study(tiny_study(tmp_path, episodes=4))
    s2 = load_study(tiny_study(tmp_path, episodes=5))
    assert study_id(s1, "medium", expand(s1, "medium")) != study_id(
        s2, "medium", expand(s2, "medium")
    )


def test_toml_study_with_a_sweep(tmp_path):
    study = load_study(tiny_study(tmp_path, episodes=6, steps=30))
    configs = expand(study, "medium")
    assert list(configs) == ["base-critic_lr=0.001", "base-critic_lr=0.0003"]
    assert [c.critic_lr for c in configs.values()] == [1e-3, 3e-4]
    assert all(c.episodes == 6 and c.episode_steps == 30 for c in configs.values())
    assert all(c.experiments == 2 and c.eval_interval == 2 for c in configs.values())


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"name": "x", "variants": [{"name": "a", "preset": "nope"}]}, "unknown preset 'nope'"),
        ({"name": "x", "variants": [{"name": "a", "preset": "pendulum", "colour": 1}]},
         "unknown key(s) colour"),
        ({"name": "x", "variants": [{"name": "a", "preset": "pendulum",
                                     "overrides": {"critic_lrr": 1}}]},
         "unknown config field"),
        ({"name": "x", "variants": [{"name": "a", "preset": "pendulum",
                                     "overrides": {"critic_lr": -1}}]}, "critic_lr"),
        ({"name": "x", "variants": [{"name": "a", "preset": "pendulum"}],
          "claims": [{"id": "c", "text": "t", "kind": "greater", "a": "a", "b": "zz"}]},
         "no variant 'zz'"),
        ({"name": "x", "variants": [{"name": "a", "preset": "pendulum"}],
          "claims": [{"id": "c", "text": "t", "kind": "bigger", "a": "a"}]}, "unknown kind"),
        ({"name": "x"}, "at least one [[variants]]"),
        ({"name": "x", "variants": [{"name": "a", "preset": "pendulum"}], "scales": {"huge": {}}},
         "unknown scale"),
        *[({"name": "x", "variants": [{"name": "a", "preset": "pendulum"}],
            "scales": {"thesis": {"switch_factor": bad}}},
           "scales.thesis.switch_factor: a number in 0..1e+06")
          for bad in (float("nan"), float("inf"), 1e308, -1, "abc", True)],
        ({"name": "x", "variants": [{"name": "a", "preset": "pendulum"}],
          "sweeps": [{"variant": "a", "field": "critic_lr", "values": []}]},
         "sweeps[0].values: at least one value"),
    ],
)  # fmt: skip
def test_bad_study_definitions_name_the_problem(data, message):
    with pytest.raises(StudyError, match=None) as err:
        expand(study_from_dict(data, "test.toml"), "thesis")
    assert message in str(err.value)


def test_unknown_builtin_study_suggests():
    with pytest.raises(StudyError, match="Did you mean fig7"):
        builtin_study("fig-7")


# -- statistics against direct computations (independent oracles, fixed seeds) ------------
def _oracle_bootstrap(groups, statistic, n=20000, seed=123):
    """Percentile bootstrap written out: resample each group's rows with replacement."""
    rng = np.random.default_rng(seed)
    values = np.empty(n)
    for k in range(n):
        resampled = [g[rng.integers(0, len(g), len(g))] for g in groups]
        values[k] = statistic(*resampled)
    return np.percentile(values, [2.5, 97.5])


def _iqm_direct(x):
    s = np.sort(np.ravel(x))
    q = len(s) // 4
    return s[q : len(s) - q].mean()


def test_iqm_is_the_mean_of_the_middle_half():
    assert stats.iqm(np.arange(1, 9)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    x = np.random.default_rng(0).normal(size=40)
    assert stats.iqm(x) == pytest.approx(_iqm_direct(x))
    assert stats.iqm(np.array([0, 0, 0, 100.0])) == pytest.approx(0.0)  # robust to outliers


def test_mean_ci_is_students_t_interval():
    # scipy's one-sample t-test interval is the oracle (stats.py: t-intervals at every n)
    from scipy import stats as sps

    x = np.random.default_rng(1).normal(10.0, 2.0, size=5)
    got = stats.interval_estimate(x, stats.mean)
    oracle = sps.ttest_1samp(x, 0.0).confidence_interval(0.95)
    assert got.point == pytest.approx(x.mean())
    assert (got.low, got.high) == pytest.approx((oracle.low, oracle.high), rel=1e-12)
    half = sps.t.ppf(0.975, 4) * x.std(ddof=1) / np.sqrt(5)  # written out
    assert (got.high - got.low) / 2 == pytest.approx(half, rel=1e-12)


def test_iqm_ci_of_one_sample_is_the_trimmed_mean_t_interval():
    # Tukey-McLaughlin (Wilcox's trimci) written out for 5 seeds: one trimmed from each end
    from scipy import stats as sps

    x = np.array([3.0, 9.0, 4.0, 1.0, 7.0])
    got = stats.interval_estimate(x, stats.iqm)
    assert got.point == pytest.approx((3 + 4 + 7) / 3)
    winsorized = np.array([3.0, 7.0, 4.0, 3.0, 7.0])  # 1 -> 3, 9 -> 7
    half = sps.t.ppf(0.975, 5 - 2 - 1) * winsorized.std(ddof=1) / (0.5 * np.sqrt(5))
    assert (got.low, got.high) == pytest.approx((got.point - half, got.point + half))


def test_the_bootstrap_is_refused_where_too_few_runs_keep_its_promise():
    few = np.random.default_rng(4).normal(size=(5, 2))  # (runs, tasks)
    with pytest.raises(ValueError, match="under-covers"):
        stats.interval_estimate(few, stats.iqm)
    with pytest.raises(ValueError, match="under-covers"):
        stats.difference_ci(few[:, 0], few[:, 1], stats.iqm)


def test_stratified_iqm_ci_resamples_within_each_task():
    rng = np.random.default_rng(2)
    scores = np.stack([rng.normal(0, 1, 12), rng.normal(50, 5, 12)], axis=1)  # (runs, tasks)
    got = stats.interval_estimate(scores, stats.iqm)
    lo, hi = _oracle_bootstrap(
        [scores[:, 0], scores[:, 1]], lambda a, b: _iqm_direct(np.concatenate([a, b]))
    )
    assert got.point == pytest.approx(_iqm_direct(scores))
    assert got.low == pytest.approx(lo, abs=0.3) and got.high == pytest.approx(hi, abs=0.3)


def test_curve_ci_per_point_and_difference_ci():
    from scipy import stats as sps

    rng = np.random.default_rng(3)
    curves = rng.normal(size=(5, 4)) + np.arange(4)
    curves[:, 0] = 2.0  # every seed equal at the first evaluation: no spread
    m, lo, hi = stats.curve_ci(curves)
    assert np.allclose(m, curves.mean(axis=0))
    assert lo[0] == hi[0] == 2.0
    for p in (1, 3):
        oracle = sps.ttest_1samp(curves[:, p], 0.0).confidence_interval(0.95)
        assert (lo[p], hi[p]) == pytest.approx((oracle.low, oracle.high), rel=1e-12)
    a, b = rng.normal(3, 1, 5), rng.normal(0, 3, 7)
    d = stats.difference_ci(a, b)
    welch = sps.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert d.point == pytest.approx(a.mean() - b.mean())
    assert (d.low, d.high) == pytest.approx((welch.low, welch.high), rel=1e-12)
    assert stats.difference_ci(np.full(5, 1.0), np.full(5, 1.0)) == (0.0, 0.0, 0.0)


def test_one_seed_gives_a_point_interval():
    got = stats.interval_estimate(np.array([4.0]), stats.mean)
    assert got == (4.0, 4.0, 4.0)


def test_auc_threshold_and_switch_effect_on_known_curves():
    episodes = np.array([9, 19, 29, 39, 49])
    ramp = np.vstack([np.array([0, 10, 20, 30, 40.0]), np.array([0, 10, 20, 30, 40.0]) + 2])
    assert stats.auc(ramp, episodes) == pytest.approx([20.0, 22.0])  # mean of a line
    assert stats.episodes_to_threshold(ramp.mean(axis=0), episodes, 25.0) == 39
    assert stats.episodes_to_threshold(ramp.mean(axis=0), episodes, 1e6) is None
    # a drop of 30 at a switch at episode 30 (last stage-0 eval 29, first after 39),
    # back at the pre-switch level at episode 49: 20 episodes after the switch
    dip = np.vstack([[10, 40, 50, 20, 60.0], [10, 40, 50, 20, 55.0]])
    eff = stats.switch_effect(dip, episodes, 30)
    assert (eff.before_episode, eff.after_episode) == (29, 39)
    assert eff.drop.point == pytest.approx(30.0)
    assert eff.recovery_episodes == 20
    assert stats.switch_effect(dip, episodes, 100) is None


# -- verdicts from constructed curves -----------------------------------------------------
def _curves(finals, switches=(), components=None, episodes=(9, 19, 29)):
    finals = np.asarray(finals, dtype=float)
    P = len(episodes)
    returns = np.linspace(0, 1, P)[None, :] * finals[:, None]
    comps = components if components is not None else returns[:, :, None]
    names = [f"c{k}" for k in range(comps.shape[2])]
    return CurveData(np.asarray(episodes), returns, comps, names, list(switches), True)


def test_greater_and_similar_verdicts_follow_the_cis():
    high = _curves([100, 104, 98, 101, 99])
    low = _curves([50, 52, 49, 51, 48])
    mixed = _curves([0, 200, 10, 150, 90])
    claim = {"id": "c", "text": "", "kind": "greater", "a": "h", "b": "l"}
    data = {"h": high, "l": low, "m": mixed}
    assert judge(claim, data)["verdict"] == REPRODUCED
    assert judge({**claim, "a": "l", "b": "h"}, data)["verdict"] == NOT_REPRODUCED
    assert judge({**claim, "b": "m"}, data)["verdict"] == INCONCLUSIVE
    similar = {"id": "s", "text": "", "kind": "similar", "a": "h", "b": "h2", "margin": 0.15}
    close = _curves([101, 103, 99, 100, 100])
    assert judge(similar, {"h": high, "h2": close})["verdict"] == REPRODUCED
    assert judge({**similar, "b": "l"}, data)["verdict"] == NOT_REPRODUCED


def test_not_below_counts_ending_higher_and_refuses_clearly_lower():
    high = _curves([100, 104, 98, 101, 99])
    close = _curves([97, 99, 95, 98, 96])  # a little lower: within a 15% margin
    low = _curves([50, 52, 49, 51, 48])
    mixed = _curves([0, 200, 10, 150, 90])
    claim = {"id": "n", "text": "", "kind": "not_below", "a": "a", "b": "b", "margin": 0.15}
    assert judge(claim, {"a": high, "b": low})["verdict"] == REPRODUCED  # higher counts
    assert judge(claim, {"a": close, "b": high})["verdict"] == REPRODUCED
    assert judge(claim, {"a": low, "b": high})["verdict"] == NOT_REPRODUCED
    assert judge(claim, {"a": mixed, "b": high})["verdict"] == INCONCLUSIVE


def test_reaches_sooner_is_the_ratio_goal_with_its_ci():
    """a reaches 80% of b's final return at episode 20 of b's 80: reproduced; a curve that
    never gets there is not; against a b that stood at its final level from the start
    (it learned nothing) the ratio says nothing."""
    episodes = np.arange(9, 100, 10)  # evaluations after 10, 20, ..., 100 episodes
    rng = np.random.default_rng(0)
    b_curve = np.clip((episodes + 1) / 80.0, 0, 1) * 100  # at 80 by episode 64, 100 at 80
    b = b_curve[None] + rng.normal(0, 1, (5, len(episodes)))
    fast = np.clip((episodes + 1) / 20.0, 0, 1)[None] * 100 + rng.normal(0, 1, (5, 10))
    never = np.full((5, 10), 30.0) + rng.normal(0, 1, (5, 10))
    flat = np.full((5, 10), 100.0) + rng.normal(0, 1, (5, 10))

    def data(x):
        return CurveData(episodes, x, x[:, :, None], ["c"], [], True)

    claim = {"id": "r", "text": "", "kind": "reaches_sooner", "a": "a", "b": "b", "margin": 0.7}
    out = judge(claim, {"a": data(fast), "b": data(b)})
    assert out["verdict"] == REPRODUCED, out["evidence"]
    assert out["numbers"]["ratio"]["point"] == pytest.approx(20 / 70)  # first hit at 20 vs 70
    assert judge(claim, {"a": data(never), "b": data(b)})["verdict"] == NOT_REPRODUCED
    assert judge(claim, {"a": data(b), "b": data(b)})["verdict"] == NOT_REPRODUCED  # ratio 1
    flat_out = judge(claim, {"a": data(fast), "b": data(flat)})
    assert flat_out["verdict"] == INCONCLUSIVE and "did not learn" in flat_out["evidence"]


def test_retained_and_drop_and_recover_verdicts():
    episodes = (9, 19, 29, 39, 49)
    # component 0 learns to 100 in stage 0, drops to 60 after the switch at 30, climbs back
    comp = np.array([[0, 50, 100, 60, 110.0], [2, 48, 96, 58, 108.0], [1, 52, 98, 62, 105.0]])
    data = CurveData(np.asarray(episodes), comp, comp[:, :, None], ["cart1"], [30], True)
    retained = {"id": "r", "text": "", "kind": "retained", "a": "f", "component": "cart1"}
    out = judge(retained, {"f": data})
    assert out["verdict"] == REPRODUCED
    assert out["numbers"]["fraction_kept"] == pytest.approx(59 / 98, rel=0.02)
    assert "(episode 10 to 30); after the switch (episode 40)" in out["evidence"]
    drop = {"id": "d", "text": "", "kind": "drop_and_recover", "a": "f"}
    assert judge(drop, {"f": data})["verdict"] == REPRODUCED
    lost = comp.copy()
    lost[:, 3:] = lost[:, :1]  # back to the start after the switch, never recovers
    lost_data = CurveData(np.asarray(episodes), lost, lost[:, :, None], ["cart1"], [30], True)
    assert judge(retained, {"f": lost_data})["verdict"] == NOT_REPRODUCED
    assert judge(drop, {"f": lost_data})["verdict"] == NOT_REPRODUCED


def test_component_not_learned_and_learns_after_switch():
    episodes = np.array([9, 19, 29, 39])
    cart1 = np.array([[10, 200, 300, 400.0]] * 3) + np.arange(3)[:, None]
    cart2 = np.array([[0, 1, 0, 2.0], [1, 0, 1, 1], [0, 0, 2, 1]])
    comps = np.stack([cart1, cart2], axis=2)
    d = CurveData(episodes, cart1 + cart2, comps, ["cart1", "cart2"], [20], True)
    claim = {"id": "n", "text": "", "kind": "component_not_learned", "a": "v", "component": "cart2"}
    assert judge(claim, {"v": d})["verdict"] == REPRODUCED
    assert judge({**claim, "component": "cart1"}, {"v": d})["verdict"] == NOT_REPRODUCED
    # nothing learned at all (fig7-1 at 120 episodes: cart 1 at 0-108, cart 2 at 0-1): cart
    # 2 is under the threshold only because the threshold is, too -> inconclusive
    idle1 = np.array([[0, 2, 0, 60.0], [0, 0, 3, 0], [1, 0, 0, 2], [0, 1, 0, 30]])
    idle2 = np.array([[0, 0, 0, 1.0], [0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]])
    nothing = CurveData(
        episodes, idle1 + idle2, np.stack([idle1, idle2], axis=2), ["cart1", "cart2"], [20], True
    )
    out = judge(claim, {"v": nothing})
    assert out["verdict"] == INCONCLUSIVE, out
    assert out["numbers"]["learned"]["component"] == "cart1"
    assert "nothing was shown learned" in out["evidence"]
    flat_then_up = np.array([[100, 101, 300, 400.0], [99, 100, 310, 390], [101, 99, 305, 410]])
    w = CurveData(episodes, flat_then_up, flat_then_up[:, :, None], ["cart"], [20], True)
    after = {"id": "w", "text": "", "kind": "learns_after_switch", "a": "v"}
    assert judge(after, {"v": w})["verdict"] == REPRODUCED
    assert judge(after, {"v": d})["verdict"] == NOT_REPRODUCED  # d learns within stage 0


def test_pairwise_claims_compare_at_the_common_horizon():
    # a is ahead at episode 19, but has trained on to 49 where it is far ahead; b stopped
    # at 19: the claim is judged at 19, where they are equal
    ep_a, ep_b = np.array([9, 19, 29, 39, 49]), np.array([9, 19])
    a_ret = np.array([[1, 10, 100, 200, 300.0], [2, 11, 110, 210, 310], [1, 9, 90, 190, 290]])
    b_ret = np.array([[1, 10.0], [2, 11], [1, 9]])
    a = CurveData(ep_a, a_ret, a_ret[:, :, None], ["c"], [], True)
    b = CurveData(ep_b, b_ret, b_ret[:, :, None], ["c"], [], False)
    claim = {"id": "g", "text": "", "kind": "greater", "a": "a", "b": "b"}
    out = judge(claim, {"a": a, "b": b})
    assert out["numbers"]["horizon"] == 19
    assert "return at episode 20:" in out["evidence"]  # counted from 1, as the reports do
    assert out["numbers"]["difference"]["point"] == pytest.approx(0.0)
    assert out["verdict"] == "pending" and out["provisional"] == INCONCLUSIVE


def test_unfinished_runs_give_pending_verdicts():
    d = _curves([100, 104, 98])
    d.finished = False
    claim = {"id": "c", "text": "", "kind": "greater", "a": "h", "b": "l"}
    out = judge(claim, {"h": d, "l": _curves([1, 2, 3])})
    assert out["verdict"] == "pending" and out["provisional"] == REPRODUCED


# -- running studies ----------------------------------------------------------------------
def _cli(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "flexrl_core.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        **kw,
    )


def _dom_after_js(path: Path) -> str:
    """The report's DOM after its scripts ran, in a real headless chromium, offline."""
    out = subprocess.run(
        [
            CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
            "--host-resolver-rules=MAP * ~NOTFOUND", "--virtual-time-budget=5000",
            "--dump-dom", path.as_uri(),
        ],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    return out.stdout


@pytest.mark.slow
def test_cli_study_json_and_report_open_offline(tmp_path):
    data = tmp_path / "data"
    p = _cli("study", str(tiny_study(tmp_path)), "--scale", "smoke", "--data", str(data),
             "--json", "--torch-threads", "1")  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert set(out) == {"study_id", "status", "runs", "report"}
    assert out["status"] == "finished" and len(out["runs"]) == 2
    folder = data / "studies" / out["study_id"]
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["scale"] == "smoke"
    assert [v["verdict"] for v in summary["variants"]]  # each variant carries a verdict
    # issue 41 §1: a smoke scale tests the machinery and judges no claim; what the rule
    # alone would have read is kept beside it
    claim = summary["claims"][0]
    assert claim["verdict"] == "not judged"
    assert claim["provisional"] in (REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE)
    assert claim["evidence"].startswith("not judged: smoke scale tests the machinery")
    assert all(v["verdict"] in ("not judged", "no claim") for v in summary["variants"])
    with RunStore(data) as store:  # ordinary runs, tagged with the study
        tagged = store.list_runs(study=out["study_id"])
        assert sorted(r.id for r in tagged) == sorted(out["runs"])
        # the summary's numbers are the store's: final mean of the first variant
        first = summary["variants"][0]
        finals = [m.value for m in store.metrics(first["run_id"], "eval")
                  if m.episode == first["final_episode"]]  # fmt: skip
        assert first["final_mean"]["point"] == pytest.approx(np.mean(finals))
    html = Path(out["report"]).read_text()
    assert "<script src=" not in html.replace('src=""', "")
    assert "the larger critic learning rate ends higher" in html
    assert "not judged: smoke scale tests the machinery" in html  # no finding-like badge
    # what it cost (issue 24 §5), with the precision it trained in
    steps = summary["cost"]["experiment_steps"]
    assert steps > 0 and f"{steps:,} experiment-steps" in html
    assert "Matmul precision: fp32 in every variant" in html
    # rewrite it elsewhere, then open it from disk in chromium with no network
    again = tmp_path / "again.html"
    p = _cli("report", out["study_id"], "--out", str(again), "--data", str(data))
    assert p.returncode == 0, p.stderr
    # a folder for --out: the report goes in it, named by the study, nothing left beside
    folder = tmp_path / "reports"
    folder.mkdir()
    p = _cli("report", out["study_id"], "--out", str(folder), "--data", str(data))
    assert p.returncode == 0, p.stderr
    assert [f.name for f in folder.iterdir()] == [f"{out['study_id']}.html"]
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (make chromium)")
    dom = _dom_after_js(again)
    assert "main-svg" in dom  # plotly drew the figure from the inlined plotly.js
    assert "base-critic_lr=0.001" in dom


@pytest.mark.slow
def test_killed_study_resumes(tmp_path):
    data = tmp_path / "data"
    study = tiny_study(tmp_path, episodes=6, steps=80)
    args = [sys.executable, "-m", "flexrl_core.cli", "study", str(study), "--scale", "medium",
            "--data", str(data), "--json", "--torch-threads", "1"]  # fmt: skip
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 180
        first = None
        while time.time() < deadline:  # kill it mid-way through the first variant
            time.sleep(0.5)
            records = list((data / "studies").glob("*/study.json"))
            if not records:
                continue
            runs = json.loads(records[0].read_text())["runs"]
            if len(runs) < 2:
                continue
            first = runs["base-critic_lr=0.001"]
            with RunStore(data) as store:
                if store.get_run(first).episodes_done >= 2:
                    break
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert first is not None
    record = json.loads(records[0].read_text())
    assert record["status"] == "running"  # killed: nothing could mark it
    # its process is gone: a store opened after that marks it. The study's workers die
    # with it (PR_SET_PDEATHSIG), a moment later on a loaded machine: wait for that.
    deadline = time.time() + 60
    while True:
        with RunStore(data) as store:
            killed = store.get_run(first)
        if killed.status != "running" or time.time() > deadline:
            break
        time.sleep(0.5)
    assert killed.status == "interrupted"
    assert 2 <= killed.episodes_done < 6
    p = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert f"({first}): resume" in p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["status"] == "finished"
    assert sorted(out["runs"]) == sorted(record["runs"].values())  # the same runs, no new
    with RunStore(data) as store:
        assert all(store.get_run(r).status == "finished" for r in out["runs"])
        kinds = [e.kind for e in store.events_after(first)]
        assert "resumed" in kinds
        evals = {m.episode for m in store.metrics(first, "eval")}
        assert evals == {1, 3, 5}  # the whole curve, across the kill
    # a third run skips everything
    p = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and p.stderr.count(": skip") == 2, p.stderr


@pytest.mark.slow
def test_ray_tune_path_records_in_the_driver_and_retries_a_killed_trial(tmp_path):
    """Each variant is a trial; the driver's store gets its events and checkpoints. One
    trial's worker is SIGKILLed mid-run: Tune retries it from its last checkpoint. Every
    variant then either equals the in-process run number for number (same seeds), or is
    the killed one and shows the resume."""
    ray = pytest.importorskip("ray")
    import threading

    # 10 episodes, one trial killed with 2 to 6 checkpoints written: it still has several
    # episodes left (with 6 episodes a kill could land as a trial reported its last one,
    # and it was not retried: seen under load)
    study = load_study(tiny_study(tmp_path, episodes=10, steps=60))
    local = run_study(study, "medium", tmp_path / "local", torch_threads=1)
    killed: list[int] = []

    def kill_one_trial() -> None:
        deadline = time.time() + 240
        while time.time() < deadline and not killed:
            time.sleep(0.05)
            mine = own_ray_trial_pids()
            trials = (tmp_path / "ray" / "studies").glob("*/ray/*/*/result.json")
            for done, pid in tune_trial_progress(t.parent for t in trials):
                # a trial that has written a checkpoint, by its own folder, and is mid-run
                # (killed as it reported its last episode, it was not retried: a race; by
                # the store, which lags, one trial started late was killed before its first
                # report, and Tune rightly ran it again from episode 0)
                if 2 <= done <= 6 and pid in mine:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    break

    killer = threading.Thread(target=kill_one_trial, daemon=True)
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        killer.start()
        remote = run_study(study, "medium", tmp_path / "ray", ray="auto", torch_threads=1)
    finally:
        ray.shutdown()
        killer.join(timeout=1)
    assert killed, "no trial was killed: the test did not exercise the retry"
    assert local.status == remote.status == "finished"
    assert local.study_id == remote.study_id
    resumed = 0
    with RunStore(tmp_path / "local") as a, RunStore(tmp_path / "ray") as b:
        for variant in local.runs:
            ra, rb = local.runs[variant], remote.runs[variant]
            assert b.get_run(rb).study == remote.study_id
            assert b.get_run(rb).status == "finished"
            starts = [e.data["start_episode"] for e in b.events_after(rb) if e.kind == "started"]
            ma = [(m.kind, m.episode, m.experiment, m.value) for m in a.metrics(ra)]
            mb = [(m.kind, m.episode, m.experiment, m.value) for m in b.metrics(rb)]
            assert [x[:3] for x in ma] == [x[:3] for x in mb]  # every episode recorded
            if len(starts) > 1:  # the killed trial: retried from a checkpoint, not from 0
                resumed += 1
                assert starts[0] == 0 and 0 < starts[-1] <= 10
            else:
                assert ma == mb  # same seeds, same numbers, recorded by the driver
            tags = {c.tag for c in b.checkpoints(rb)}
            assert {"latest", "stage-0-end", "eval-5"} <= tags  # checkpoints copied back
            assert any(e.kind == "checkpoint" for e in b.events_after(rb))
    assert resumed == 1
    record = json.loads((remote.folder / "study.json").read_text())
    assert record["sessions"][-1]["backend"] == "ray"


# -- the dashboard's Studies routes -------------------------------------------------------
def test_studies_api_serves_list_summary_and_report(tmp_path):
    from fastapi.testclient import TestClient

    from flexrl_app.main import create_app
    from flexrl_app.settings import Settings

    data = tmp_path / "data"
    study = load_study(tiny_study(tmp_path, episodes=2, steps=10))
    done = run_study(study, "medium", data, torch_threads=1)
    settings = Settings(data_dir=data, viewer_port=None, trusted_hosts=None)
    with TestClient(create_app(settings)) as client:
        listed = client.get("/api/studies").json()
        assert [s["study_id"] for s in listed] == [done.study_id]
        assert listed[0]["status"] == "finished"
        summary = client.get(f"/api/studies/{done.study_id}/summary").json()
        assert summary["variants"][0]["final_mean"] == done.summary["variants"][0]["final_mean"]
        page = client.get(f"/api/studies/{done.study_id}/report")
        assert page.status_code == 200 and "the larger critic learning rate" in page.text
        missing = client.get("/api/studies/nope/summary")
        assert missing.status_code == 404 and "no study 'nope'" in missing.json()["detail"]
        assert client.post(f"/api/studies/{done.study_id}/resume").status_code == 409  # done
        progress = client.get(f"/api/studies/{done.study_id}/progress").json()
        assert progress["resumable"] is False
        # one of its runs deleted (the dashboard's Delete): the study has a variant to train
        # again, its Resume button shows, and Resume trains it (it answered 409 "finished:
        # nothing to run")
        deleted = done.runs["base-critic_lr=0.001"]
        assert client.delete(f"/api/runs/{deleted}").status_code == 204
        progress = client.get(f"/api/studies/{done.study_id}/progress").json()
        assert progress["resumable"] is True
        resumed = client.post(f"/api/studies/{done.study_id}/resume")
        assert resumed.status_code == 202, resumed.text
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            with RunStore(data) as store:
                runs = {r.name.split("/")[-1]: r for r in store.list_runs(study=done.study_id)}
            again = runs.get("base-critic_lr=0.001")
            if again is not None and again.status == "finished":
                break
            time.sleep(0.5)
        assert again is not None and again.id != deleted and again.status == "finished"
        progress = client.get(f"/api/studies/{done.study_id}/progress").json()
        assert progress["status"] in ("running", "finished")  # its job writes the end last


def test_studies_command_lists_every_figure(capsys):
    from flexrl_core.cli import main

    assert main(["studies", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    by_name = {r["name"]: r for r in rows}
    thesis = by_name["fig7"]["scales"]["thesis"]
    assert thesis == {
        "seeds": 15,
        "episodes": 500,
        "episode_steps": 1000,
        # 3 variants x 15 seeds x (500 episodes + 1 warm-up, + 1 more at flexible's switch)
        "experiment_steps": 15 * 1000 * (501 + 502 + 501),
        "note": thesis["note"],
    }
    assert "5 seeds" in by_name["fig7"]["scales"]["medium"]["note"]  # says what was cut
    assert set(by_name["fig7"]["scales"]) == {"smoke", "medium", "horizon", "thesis"}
    assert "horizon" in by_name["fig8"]["scales"]  # issue 25 §3: 300 episodes of 1000 steps
    assert "horizon" not in by_name["fig2-maze"]["scales"]  # only where a study defines it

    from flexrl_app.study_jobs import builtin_catalog

    # the dashboard's launch form lists the same scales, from the same code
    assert {s["name"]: s["scales"] for s in builtin_catalog()} == {
        name: r["scales"] for name, r in by_name.items()
    }


def test_report_uses_todays_claims_while_the_configs_are_unchanged():
    from flexrl_core.studies.runner import current_definition

    fig7 = builtin_study("fig7")
    sid = study_id(fig7, "medium", expand(fig7, "medium"))
    old = {"study_id": sid, "name": "fig7", "scale": "medium", "title": "old",
           "definition": {"claims": []}}  # fmt: skip
    assert current_definition(old)["title"] == fig7.title
    assert len(current_definition(old)["definition"]["claims"]) == len(fig7.claims)
    moved = {**old, "study_id": "fig7-medium-00000000"}  # other configs: left as stored
    assert current_definition(moved)["title"] == "old"


def test_rerun_skips_finished_runs_and_retrains_a_deleted_one(tmp_path):
    study = load_study(tiny_study(tmp_path, episodes=2, steps=10))
    first = run_study(study, "medium", tmp_path, torch_threads=1)
    assert first.status == "finished"
    gone = first.runs["base-critic_lr=0.001"]
    kept = first.runs["base-critic_lr=0.0003"]
    with RunStore(tmp_path) as store:
        store.delete_run(gone)
        kept_updated = store.get_run(kept).updated_at
    second = run_study(study, "medium", tmp_path, torch_threads=1)
    assert second.status == "finished"
    assert second.runs["base-critic_lr=0.0003"] == kept
    assert second.runs["base-critic_lr=0.001"] != gone
    with RunStore(tmp_path) as store:
        assert store.get_run(kept).updated_at == kept_updated  # not trained again
        assert store.get_run(second.runs["base-critic_lr=0.001"]).status == "finished"
    record = json.loads((second.folder / "study.json").read_text())
    assert len(record["sessions"]) == 2 and record["status"] == "finished"


def _renamed(tmp_path: Path, name: str, values: str) -> Path:
    """The tiny study under another name, sweeping the critic learning rate over ``values``."""
    path = tmp_path / f"{name}.toml"
    text = TINY.format(episodes=2, steps=10).replace('name = "tiny"', f'name = "{name}"')
    text = text[: text.index("[[claims]]")] + text[text.index("[scales.medium]") :]
    path.write_text(text.replace("values = [1e-3, 3e-4]", f"values = {values}"))
    return path


def test_a_study_reuses_a_finished_run_of_the_same_config_and_only_that(tmp_path):
    first = run_study(load_study(tiny_study(tmp_path, episodes=2, steps=10)), "medium", tmp_path)
    shared = first.runs["base-critic_lr=0.001"]
    with RunStore(tmp_path) as store:
        before = {r.id: r.updated_at for r in store.list_runs()}
    second = run_study(load_study(_renamed(tmp_path, "other", "[1e-3, 1e-4]")), "medium", tmp_path)
    assert second.status == "finished"
    assert second.runs["base-critic_lr=0.001"] == shared  # the same config: not trained again
    record = json.loads((second.folder / "study.json").read_text())
    assert list(record["reused"]) == ["base-critic_lr=0.001"]
    entry = record["reused"]["base-critic_lr=0.001"]
    assert entry["run"] == shared and entry["study"] == first.study_id
    assert entry["name"] == f"{first.study_id}/base-critic_lr=0.001"
    assert f"base-critic_lr=0.001: run {shared} of {first.study_id}" in (second.report.read_text())
    with RunStore(tmp_path) as store:
        assert store.get_run(shared).updated_at == before[shared]
        new = second.runs["base-critic_lr=0.0001"]
        assert new not in before and store.get_run(new).status == "finished"
    # --no-reuse trains its own, also where an earlier session of the study reused
    again = _cli("study", str(tmp_path / "other.toml"), "--scale", "medium", "--no-reuse",
                 "--quiet", "--json", "--data", str(tmp_path))  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout.splitlines()[-1])["study_id"] == second.study_id
    record = json.loads((second.folder / "study.json").read_text())
    own = record["runs"]["base-critic_lr=0.001"]
    assert "reused" not in record and own not in (shared, new)
    # a reused run deleted later: the study trains the variant and forgets the reuse
    third = run_study(load_study(_renamed(tmp_path, "third", "[1e-3]")), "medium", tmp_path)
    assert third.runs["base-critic_lr=0.001"] in (shared, own)
    with RunStore(tmp_path) as store:
        store.delete_run(third.runs["base-critic_lr=0.001"])
    third_again = run_study(
        load_study(_renamed(tmp_path, "third", "[1e-3]")), "medium", tmp_path, reuse=False
    )
    record = json.loads((third_again.folder / "study.json").read_text())
    assert "reused" not in record
    assert third_again.runs["base-critic_lr=0.001"] not in (shared, own)


def test_a_run_stored_without_a_field_that_changes_training_is_not_reused(tmp_path):
    """A config stored by a version that lacked a field is the same experiment only if the
    field's default does what that version did (config.NEUTRAL_WHEN_ABSENT): issue 15's
    teacher is; the actor's pre-activation penalty, added with a nonzero default, is not."""
    first = run_study(load_study(tiny_study(tmp_path, episodes=2, steps=10)), "medium", tmp_path)
    old, older = first.runs["base-critic_lr=0.001"], first.runs["base-critic_lr=0.0003"]
    db = sqlite3.connect(tmp_path / "flexrl.db")
    for run_id, field in ((old, "teacher"), (older, "actor_preact_penalty")):
        config = json.loads(
            db.execute("SELECT config FROM runs WHERE id = ?", (run_id,)).fetchone()[0]
        )
        del config[field]
        db.execute("UPDATE runs SET config = ? WHERE id = ?", (json.dumps(config), run_id))
    db.commit()
    db.close()
    second = run_study(load_study(_renamed(tmp_path, "later", "[1e-3, 3e-4]")), "medium", tmp_path)
    assert second.runs["base-critic_lr=0.001"] == old
    assert second.runs["base-critic_lr=0.0003"] != older


# -- the coupling claim (issue 21 §1: thesis Figs. 5-1 / 5-4 judged from CIs) -------------
COUPLED = """
name = "coupled"
comparison = "single- vs multi-column critic, a few steps"

[[variants]]
name = "single-column"
preset = "two-cartpoles-flexible-quick"
[variants.overrides]
actor_hidden = 8
critic_hidden = 8
critic_column_hidden = 8
batch_size = 8
eval_interval = 2
eval_starts = 1
episode_steps = 30

[[variants]]
name = "multi-column"
preset = "two-cartpoles-multi-column-quick"
[variants.overrides]
actor_hidden = 8
critic_hidden = 8
critic_column_hidden = 8
batch_size = 8
eval_interval = 2
eval_starts = 1
episode_steps = 30

[[claims]]
id = "couples"
text = "a single-column critic couples cart 2's action to cart 1's states more"
kind = "couples_more"
a = "single-column"
b = "multi-column"
network = "actor"
action = "{action}"
group = "cart1"

[scales.medium]
seeds = 2
episodes = 3
switch_factor = 0.1
"""


def _couples(a, b) -> dict:
    curve = lambda cells: CurveData(  # noqa: E731
        np.array([0]), np.ones((len(cells), 1)), np.ones((len(cells), 1, 0)), [], [], True,
        {"actor:cart2/force<-cart1": np.asarray(cells)},
    )  # fmt: skip
    claim = dict(kind="couples_more", a="s", b="m", network="actor", action="cart2/force",
                 group="cart1")  # fmt: skip
    data = {} if a is None else {"s": curve(a), "m": curve(b)}
    return judge(claim, data)


def test_the_coupling_rule_is_greaters_on_the_cell():
    assert (
        _couples([0.4, 0.45, 0.5, 0.42, 0.47], [0.1, 0.12, 0.09, 0.11, 0.1])["verdict"]
        == REPRODUCED
    )
    assert (
        _couples([0.1, 0.12, 0.09, 0.11, 0.1], [0.4, 0.45, 0.5, 0.42, 0.47])["verdict"]
        == NOT_REPRODUCED
    )
    assert (
        _couples([0.1, 0.5, 0.2, 0.4, 0.3], [0.3, 0.2, 0.4, 0.1, 0.35])["verdict"] == INCONCLUSIVE
    )
    assert _couples(None, None)["verdict"] == "pending"


def test_a_coupling_claim_is_measured_at_each_runs_last_checkpoint(tmp_path):
    from flexrl_core.diagnostics import coupling_index, visit
    from flexrl_core.runs import load_agent
    from flexrl_core.studies.analysis import resummarize

    bad = tmp_path / "bad.toml"
    bad.write_text(COUPLED.format(action="cart3/force"))
    with pytest.raises(StudyError, match=r"no action 'cart3/force'; actions: cart1/force"):
        expand(load_study(bad), "medium")
    good = tmp_path / "good.toml"
    good.write_text(COUPLED.format(action="cart2/force"))
    done = run_study(load_study(good), "medium", tmp_path / "data", torch_threads=1)
    summary = json.loads((done.folder / "summary.json").read_text())
    (claim,) = summary["claims"]
    assert claim["verdict"] in (REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE), claim
    for variant in summary["variants"]:  # each seed's cell, as the library computes it
        agent = load_agent(tmp_path / "data", variant["run_id"])
        cells = []
        for e in range(agent.E):
            v = visit(agent, e, range(3))
            c = coupling_index(agent, e, v.states.reshape(-1, v.states.shape[-1]), "subtasks")
            cells.append(c.matrix[c.action_names.index("cart2/force"), c.groups.index("cart1")])
        stored = variant["per_seed"]["coupling"]["actor:cart2/force<-cart1"]
        np.testing.assert_allclose(stored, cells, rtol=1e-6)
    again = resummarize(summary)["claims"][0]  # from the stored cells, no store
    assert again["verdict"] == claim["verdict"] and again["numbers"] == claim["numbers"]


@pytest.mark.parametrize("name", ["maze-sarsa", "pendulum-dqn", "pendulum-quick"])
def test_calibrate_times_every_kind_of_learner(name: str) -> None:
    """`flexrl studies --estimate` times chapter 2's learners too: a tabular one has no
    replay memory, so the short run sets no replay size (it once refused the maze)."""
    from flexrl_core.cost import calibrate
    from flexrl_core.presets import preset

    c = calibrate(preset(name).with_overrides(experiments=2, torch_threads=1), steps=10)
    assert c.train_step_s > 0 and c.eval_step_s > 0
