"""Committed summaries stay true (issue 25 item 4): every study summary under docs/ was made
by today's statistics (``stats.STATS_VERSION``), and a summary that stores its seeds'
curves can be brought up to date without its run store (``studies/resummarize.py``)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from test_studies import tiny_study

from flexrl_core.search.report import render_markdown
from flexrl_core.search.resummarize import main as resummarize_main
from flexrl_core.search.runner import is_search_summary, resummarize_search, rewrite_search
from flexrl_core.studies import stats
from flexrl_core.studies.analysis import NotRegenerableError, resummarize, summarize_curves
from flexrl_core.studies.report import render_markdown as render_study_markdown
from flexrl_core.studies.resummarize import is_study_summary, rewrite, study_summaries
from flexrl_core.studies.verdicts import CurveData

DOCS = Path(__file__).resolve().parents[1] / "docs"
FOLDERS = [DOCS / "reproduction", DOCS / "beyond"]  # archive/ below each is not checked


def _search_summaries(folder: Path) -> list[Path]:
    paths = sorted(folder.glob("*.json"))
    return [p for p in paths if is_search_summary(json.loads(p.read_text()))]


def test_committed_study_summaries_are_of_todays_stats_version():
    stale = []
    for folder in FOLDERS:
        for path in study_summaries(folder):
            version = json.loads(path.read_text()).get("stats_version", "absent")
            if version != stats.STATS_VERSION:
                stale.append(f"{path.relative_to(DOCS.parent)} (stats_version {version})")
    assert not stale, (
        f"made under another stats version than today's {stats.STATS_VERSION}: "
        + ", ".join(stale)
        + ". Rewrite each with `python -m flexrl_core.studies.resummarize FILE.json`, or "
        "re-summarize it from its store (`flexrl report`), or move it to archive/ with a word "
        "in archive/README.md"
    )


def test_committed_search_summaries_are_of_todays_stats_version():
    """A search's summary holds its held-out study's, whose verdicts are a study's: it is
    as stale as that study's statistics (it escaped the check above until stats version
    3)."""
    searches = [p for folder in FOLDERS for p in _search_summaries(folder)]
    assert searches  # docs/beyond/search-reacher.json: the check can fail
    stale = []
    for path in searches:
        data = json.loads(path.read_text())
        versions = {data.get("stats_version"), data["heldout"]["summary"].get("stats_version")}
        if versions != {stats.STATS_VERSION}:
            made = ", ".join(sorted(map(str, versions)))
            stale.append(f"{path.relative_to(DOCS.parent)} (stats_version {made})")
    assert not stale, (
        f"made under another stats version than today's {stats.STATS_VERSION}: "
        + ", ".join(stale)
        + ". Rewrite each with `python -m flexrl_core.search.resummarize FILE.json`"
    )


def test_a_search_summary_is_rejudged_from_its_heldout_curves(tmp_path):
    """``resummarize_search`` re-judges the held-out study from its own per-seed curves and
    derives the search's verdict columns again; without per-seed curves it refuses."""
    committed = json.loads((DOCS / "beyond/search-reacher.json").read_text())
    old = copy.deepcopy(committed)
    old["stats_version"] = old["heldout"]["summary"]["stats_version"] = 2
    for claim in old["heldout"]["claims"]:
        claim["verdict"] = "made up"  # what an older rule said
    new = resummarize_search(old)
    assert new["stats_version"] == new["heldout"]["summary"]["stats_version"] == stats.STATS_VERSION
    got = [c["verdict"] for c in new["heldout"]["claims"]]
    assert got == [c["verdict"] for c in committed["heldout"]["claims"]]
    assert "made up" not in got
    assert new["heldout"]["goal"] == committed["heldout"]["goal"]
    assert new["trials"] == committed["trials"]  # the trace carries no verdict: kept
    for v in old["heldout"]["summary"]["variants"]:
        v.pop("per_seed", None)
    with pytest.raises(NotRegenerableError, match="no per-seed curves"):
        resummarize_search(old)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(old))
    assert resummarize_main([str(path)]) == 1  # named, left untouched
    assert json.loads(path.read_text()) == old
    # a .md drawn by the report is redrawn; one with words added by hand is kept
    plain, noted = tmp_path / "plain", tmp_path / "noted"
    for folder in (plain, noted):
        folder.mkdir()
        (folder / "s.json").write_text(json.dumps(committed))
        (folder / "s.md").write_text(render_markdown(committed))
    (noted / "s.md").write_text(render_markdown(committed) + "\nA note by hand.\n")
    assert rewrite_search(plain / "s.json") == [plain / "s.json", plain / "s.md"]
    assert rewrite_search(noted / "s.json") == [noted / "s.json"]
    assert (noted / "s.md").read_text().endswith("A note by hand.\n")


def test_only_study_summaries_are_checked_and_the_archive_says_what_it_holds():
    """The check reads study summaries (``variants`` and ``claims``), not the benchmark
    JSONs or the Reacher's one-off measurements; archived summaries are the older
    version's, each archive with a README naming it."""
    assert not is_study_summary(json.loads((DOCS / "reproduction/reacher-quick.json").read_text()))
    assert not is_study_summary(json.loads((DOCS / "benchmarks/throughput.json").read_text()))
    for folder in FOLDERS:
        archived = study_summaries(folder / "archive")
        assert archived, folder  # the test above would have failed them: it can fail
        assert all("stats_version" not in json.loads(p.read_text()) for p in archived)
        readme = (folder / "archive/README.md").read_text()
        assert all(p.name in readme for p in archived)


# -- regenerating a summary from its own per-seed data ---------------------------------------
EPISODES = np.arange(4, 40, 5)  # 8 evaluations, after 5, 10, ... 40 episodes


def _study() -> tuple[dict, dict, dict]:
    """A study record, its curves and runs, with a claim of every kind and a variant of
    each state (finished, still without evaluations, missing from the store)."""
    rng = np.random.default_rng(7)
    ramp = np.linspace(0, 1, len(EPISODES))

    def curves(final: float, switches: list[int]) -> CurveData:
        base = final * ramp[None, :] + rng.normal(0, 5, (5, len(EPISODES)))
        comps = np.stack([0.6 * base, 0.4 * base + rng.normal(0, 1, base.shape)], axis=2)
        return CurveData(EPISODES, base, comps, ["cart1", "cart2"], switches, True)

    data = {"normal": curves(100.0, []), "flexible": curves(110.0, [20])}
    data["late"] = CurveData(
        np.zeros(0, int), np.zeros((0, 0)), np.zeros((0, 0, 2)), ["cart1", "cart2"], [20], False
    )
    kinds = [
        {"kind": "greater", "a": "flexible", "b": "normal"},
        {"kind": "similar", "a": "flexible", "b": "normal", "margin": 0.15},
        {"kind": "faster", "a": "flexible", "b": "normal"},
        {"kind": "learns_after_switch", "a": "flexible"},
        {"kind": "component_not_learned", "a": "flexible", "component": "cart2"},
        {"kind": "retained", "a": "flexible", "component": "cart1"},
        {"kind": "drop_and_recover", "a": "flexible"},
        {"kind": "greater", "a": "late", "b": "normal"},
    ]
    claims = [{"id": f"c{k}", "text": f"claim {k}", **c} for k, c in enumerate(kinds)]
    stages = [
        {"start_episode": 0, "states": [1, 0], "actions": [1, 0]},
        {"start_episode": 20, "states": [1, 1], "actions": [1, 1]},
    ]
    record = {
        "study_id": "tiny-medium-00000000",
        "name": "tiny",
        "title": "a study",
        "figure": "Fig. 0",
        "scale": "medium",
        "scale_spec": {"note": "cut"},
        "status": "finished",
        "wall_s": 12.0,
        "sessions": [{"started_at": 1.0, "ended_at": 13.0, "backend": "process"}],
        "created_at": 1.0,
        "definition": {
            "comparison": "normal vs flexible",
            "variants": [{"name": "normal", "label": "normal DDPG"}, {"name": "flexible"}],
            "claims": claims,
        },
        "configs": {"normal": {}, "flexible": {"curriculum": stages}, "late": {}, "gone": {}},
        "runs": {"normal": "r1", "flexible": "r2", "late": "r3", "gone": "r4"},
    }
    done = {"run_status": "finished", "episodes_done": 40, "episodes_total": 40}
    runs = {
        "normal": done,
        "flexible": done,
        "late": {"run_status": "running", "episodes_done": 2, "episodes_total": 40},
        "gone": {"run_status": "missing"},
    }
    return record, data, runs


def _written(summary: dict) -> dict:
    """The summary as a file holds it."""
    return json.loads(json.dumps(summary))


def test_resummarize_rebuilds_the_summary_from_its_own_seeds():
    written = _written(summarize_curves(*_study()))
    assert written["stats_version"] == stats.STATS_VERSION
    assert {c["verdict"] for c in written["claims"]} >= {"pending"}  # "late" has no evals
    again = resummarize(copy.deepcopy(written))
    assert again.pop("resummarized")["from_stats_version"] == stats.STATS_VERSION
    assert _written(again) == written


def test_resummarize_replaces_stale_intervals_and_verdicts():
    written = _written(summarize_curves(*_study()))
    stale = copy.deepcopy(written)
    stale["stats_version"] = 1
    stale["stats_method"] = "percentile bootstrap"
    stale["claims"][0].update(verdict="reproduced", evidence="old")
    flexible = stale["variants"][1]
    flexible["final_mean"] = {"point": 0.0, "low": 0.0, "high": 0.0}
    flexible["curve"]["low"] = [0.0] * len(EPISODES)
    again = resummarize(stale)
    assert again.pop("resummarized")["from_stats_version"] == 1
    assert _written(again) == written


def test_a_summary_without_per_seed_curves_is_not_regenerated(tmp_path):
    written = _written(summarize_curves(*_study()))
    for v in written["variants"]:
        v.pop("per_seed", None)
    path = tmp_path / "old.json"
    path.write_text(json.dumps(written))
    with pytest.raises(NotRegenerableError, match="no per-seed curves for normal, flexible"):
        rewrite(path)
    assert json.loads(path.read_text()) == written  # untouched


def test_rewrite_writes_the_summary_and_its_markdown_and_report(tmp_path):
    written = _written(summarize_curves(*_study()))
    written["stats_version"] = 1
    path = tmp_path / "study.json"
    path.write_text(json.dumps(written))
    drawn = render_study_markdown(written)  # the .md as the report drew it
    (tmp_path / "study.md").write_text(drawn)
    (tmp_path / "study.html").write_text("old report")
    out = rewrite(path)
    assert out == [path, tmp_path / "study.md", tmp_path / "study.html"]
    assert json.loads(path.read_text())["stats_version"] == stats.STATS_VERSION
    assert "| claim | verdict |" in (tmp_path / "study.md").read_text()
    page = (tmp_path / "study.html").read_text()
    assert "statistics recomputed" in page and f"Stats version {stats.STATS_VERSION}" in page
    # a .md with words by hand is kept, and the file list says so by leaving it out
    path.write_text(json.dumps(written))
    (tmp_path / "study.md").write_text("old table, with a note by hand")
    assert rewrite(path) == [path, tmp_path / "study.html"]
    assert (tmp_path / "study.md").read_text() == "old table, with a note by hand"


def test_a_study_summary_from_the_store_regenerates_to_itself(tmp_path):
    """The real path: ``summarize`` reads a run store; the summary it writes holds what
    ``resummarize`` needs to give back the same numbers without that store."""
    from flexrl_core.studies import load_study, run_study

    study = load_study(tiny_study(tmp_path, episodes=2, steps=10))
    done = run_study(study, "medium", tmp_path / "data", torch_threads=1)
    written = _written(done.summary)
    assert written["stats_version"] == stats.STATS_VERSION
    assert all(len(v["per_seed"]["returns"]) == 2 for v in written["variants"])
    again = resummarize(copy.deepcopy(written))
    again.pop("resummarized")
    assert _written(again) == written
