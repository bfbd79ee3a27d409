"""Committed study summaries brought to today's statistics without their run stores.

A summary (``flexrl report --summary``, a study folder's ``summary.json``) carries the
``stats_version`` that made it. When a rule changes (``stats.STATS_VERSION``), a summary
whose data folder is gone can still be brought up to date if it holds every seed's
evaluations (``per_seed``, stored from stats version 2 on)::

    python -m flexrl_core.studies.resummarize docs/beyond/beyond-reacher-medium.json

rewrites FILE.json by ``analysis.resummarize`` and, where they exist beside it, FILE.md
(``report.render_markdown``) and FILE.html (``report.render_report``): both are drawn from
the summary alone. A FILE.md with words added by hand (not what the renderer draws from the
old summary) is kept and named. A summary without per-seed curves (stats version 1) is
left untouched and named, with exit status 1: move it to an ``archive/`` folder
(docs/*/archive/README.md).

``--finals`` writes nothing: it prints what today's rules say of the claims that need only
each variant's final return per seed (``greater`` and ``similar``, when both variants end
at the same evaluation), from ``final_per_seed``, which every version stored, and which
``final_difference`` CIs change whether they exclude 0; for the record of a summary that
cannot be regenerated whole.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexrl_core.studies.analysis import NotRegenerableError, resummarize
from flexrl_core.studies.records import versions, write_json_atomic
from flexrl_core.studies.report import render_markdown, write_report
from flexrl_core.studies.stats import difference_ci
from flexrl_core.studies.verdicts import CurveData, judge, num

FINALS_ONLY = ("greater", "similar")  # claim kinds judged on final returns alone


def is_study_summary(data: object) -> bool:
    """A study's summary (its ``variants`` and ``claims``), not a benchmark's or a one-off
    measurement's JSON."""
    return isinstance(data, dict) and "variants" in data and "claims" in data


def study_summaries(folder: str | Path) -> list[Path]:
    """The study summaries directly in ``folder`` (not in its subfolders: ``archive/``)."""
    out = []
    for path in sorted(Path(folder).glob("*.json")):
        if is_study_summary(json.loads(path.read_text(encoding="utf-8"))):
            out.append(path)
    return out


def rewrite_with(
    path: str | Path,
    resummarize_fn: Callable[[dict[str, Any]], dict[str, Any]],
    render_md: Callable[[dict[str, Any]], str],
    write_html: Callable[[dict[str, Any], Path], Path],
) -> list[Path]:
    """Rewrite the summary at ``path`` by ``resummarize_fn``, with its ``.md`` and ``.html``
    siblings where they exist; returns the files written (a study's summary here, a
    search's in ``search.runner.rewrite_search``). A ``.md`` that is not what ``render_md``
    draws from the old summary holds words added by hand (docs/beyond/search-reacher.md
    has a note): it is kept, and not in the list. Raises ``analysis.NotRegenerableError``
    (writing nothing) for a summary without per-seed data."""
    path = Path(path)
    old = json.loads(path.read_text(encoding="utf-8"))
    summary = resummarize_fn(old)
    summary["resummarized"]["versions"] = versions()
    write_json_atomic(path, summary)
    written = [path]
    md, page = path.with_suffix(".md"), path.with_suffix(".html")
    if md.exists() and md.read_text(encoding="utf-8") == render_md(old):
        md.write_text(render_md(summary), encoding="utf-8")
        written.append(md)
    if page.exists():
        written.append(write_html(summary, page))
    return written


def rewrite(path: str | Path) -> list[Path]:
    """A study summary rewritten by today's statistics (:func:`rewrite_with`)."""
    return rewrite_with(path, resummarize, render_markdown, write_report)


def rewrite_each(paths: Sequence[Path], rewrite_fn: Callable[[Path], list[Path]]) -> int:
    """The command's loop, for study and search summaries alike: each file rewritten, or
    named when it cannot be; a hand-written ``.md`` named as kept. The exit status."""
    failed = 0
    for path in paths:
        try:
            written = rewrite_fn(path)
        except NotRegenerableError as exc:
            print(f"{path}: not regenerated: {exc}", file=sys.stderr)
            failed += 1
            continue
        print(f"{path}: rewritten ({', '.join(str(w) for w in written)})")
        md = path.with_suffix(".md")
        if md.exists() and md not in written:
            print(f"{md}: kept: it holds words added by hand; redraw it by hand", file=sys.stderr)
    return 1 if failed else 0


def _final_curves(variant: dict[str, Any]) -> CurveData:
    """A variant's final evaluation alone, per seed, as ``CurveData``."""
    finals = np.asarray(variant["final_per_seed"], dtype=float)[:, None]  # (seeds, 1)
    return CurveData(
        np.asarray([variant["final_episode"]]),
        finals,
        np.zeros((*finals.shape, 0)),
        [],
        list(variant.get("switches", [])),
        variant.get("run_status") == "finished",
    )


def rejudge_finals(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """Each claim's written verdict beside today's, for the claims today's rules can judge
    from ``final_per_seed`` alone; the others say why not (``new`` is ``None``)."""
    by_name = {v["name"]: v for v in summary["variants"]}
    out = []
    for claim in summary["claims"]:
        row: dict[str, Any] = {"id": claim["id"], "old": claim["verdict"], "new": None}
        a, b = by_name.get(claim["a"]), by_name.get(claim.get("b") or "")
        if claim["kind"] not in FINALS_ONLY:
            row["why"] = f"a {claim['kind']} claim needs every seed's curve"
        elif a is None or b is None or not a.get("evaluations") or not b.get("evaluations"):
            row["why"] = "a variant it needs has no evaluations"
        elif a["final_episode"] != b["final_episode"]:
            row["why"] = "the variants end at different evaluations (no common final)"
        else:
            data = {claim["a"]: _final_curves(a), claim["b"]: _final_curves(b)}
            judged = judge(claim, data)
            row.update(new=judged["verdict"], evidence=judged["evidence"])
            row["difference"] = judged["numbers"]["difference"]
        out.append(row)
    return out


def final_differences(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """Each variant's written ``final_difference`` against today's interval from
    ``final_per_seed`` (variants that end at the same evaluation)."""
    by_name = {v["name"]: v for v in summary["variants"]}
    out = []
    for v in summary["variants"]:
        for other, old in (v.get("final_difference") or {}).items():
            o = by_name[other]
            if o.get("final_episode") != v.get("final_episode"):
                continue
            a, b = (np.asarray(x["final_per_seed"], dtype=float) for x in (v, o))
            new = difference_ci(a, b).to_dict()
            out.append({"variant": v["name"], "other": other, "old": old, "new": new})
    return out


def _excludes_zero(d: dict[str, float]) -> bool:
    return d["low"] > 0 or d["high"] < 0


def _ci(d: dict[str, float]) -> str:
    return f"{num(d['point'])} [{num(d['low'])}, {num(d['high'])}]"


def _finals_report(path: Path) -> list[str]:
    summary = json.loads(path.read_text(encoding="utf-8"))
    lines = [f"{path} (stats version {summary.get('stats_version', 1)}):"]
    for r in rejudge_finals(summary):
        if r["new"] is None:
            lines.append(f"  {r['id']}: {r['old']} (not recomputable: {r['why']})")
            continue
        change = "unchanged" if r["new"] == r["old"] else "CHANGED"
        lines.append(
            f"  {r['id']}: {r['old']} -> {r['new']} ({change}); difference {_ci(r['difference'])}"
        )
    diffs = final_differences(summary)
    flipped = [d for d in diffs if _excludes_zero(d["old"]) != _excludes_zero(d["new"])]
    lines.append(
        f"  final_difference: {len(diffs)} recomputed, {len(flipped)} changing whether the "
        "CI excludes 0" + (":" if flipped else "")
    )
    for d in flipped:
        lines.append(
            f"    {d['variant']} - {d['other']}: {_ci(d['old'])} -> [{num(d['new']['low'])}, "
            f"{num(d['new']['high'])}]"
        )
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m flexrl_core.studies.resummarize",
        description="rewrite study summaries (and their .md/.html) by today's statistics",
    )
    p.add_argument("summaries", nargs="+", type=Path, metavar="FILE.json")
    p.add_argument(
        "--finals",
        action="store_true",
        help="write nothing; print today's verdicts of the claims on final returns alone",
    )
    args = p.parse_args(argv)
    if args.finals:
        for path in args.summaries:
            print("\n".join(_finals_report(path)))
        return 0
    return rewrite_each(args.summaries, rewrite)


if __name__ == "__main__":
    sys.exit(main())
