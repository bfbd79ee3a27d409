"""``flexrl search FILE.toml`` and ``flexrl searches [SEARCH_ID]``: parse, call, print.
The work is in ``runner.py`` and ``listing.py``.

Registered like the study commands, in ``flexrl_core/cli.py``'s ``COMMANDS``
(``add_search``, ``add_searches``)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from flexrl_core.commands import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    add_data_option,
    print_table,
)
from flexrl_core.search.builtin import builtin_searches, load_search_or_builtin
from flexrl_core.search.spec import SearchError
from flexrl_core.studies.spec import SCALES, StudyError


def cmd_search(args: argparse.Namespace) -> int:
    from flexrl_core.search.runner import SearchRunner

    def log(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    try:
        search = load_search_or_builtin(args.file)
        runner = SearchRunner(
            search,
            args.scale,
            args.data_dir,
            seed=args.seed,
            budget=args.budget,
            torch_threads=args.torch_threads,
            log=log,
        )
    except (SearchError, StudyError) as exc:
        print(f"flexrl search: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        outcome = runner.run(args.ray)
    except (SearchError, StudyError) as exc:
        print(f"flexrl search: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("flexrl search: interrupted; run the same command again to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    held = outcome.summary["heldout"]
    print(f"search {outcome.search_id}: {outcome.status}; report {outcome.report}", file=sys.stderr)
    for c in held["claims"]:
        print(f"  {c['verdict']:<15} {c['text']}", file=sys.stderr)
    print(f"  {held['goal']['verdict']:<15} goal: {held['goal']['why']}", file=sys.stderr)
    if args.json:
        out = {
            "search_id": outcome.search_id,
            "status": outcome.status,
            "best": outcome.summary["best"],
            "runs": [t["run_id"] for t in outcome.summary["trials"] if t["run_id"]],
            "heldout_study": held["study_id"],
            "goal": held["goal"]["verdict"],
            "report": str(outcome.report),
            "summary": str(outcome.folder / "summary.json"),
        }
        print(json.dumps(out))
    return EXIT_OK if outcome.status == "finished" else EXIT_FAILED


def add_search(sub: Any) -> None:
    p = sub.add_parser(
        "search",
        help="search a curriculum's schedule on Ray Tune, then re-run the best on held-out seeds",
        description="Run (or resume) a curriculum search from a TOML file with kind = "
        '"search" (flexrl_core/search/spec.py): trials on Ray Tune with ASHA, each an '
        "ordinary run tagged with the search; then the best schedule, normal DDPG and the "
        "thesis's flexible DDPG on held-out seeds as a study. Writes "
        "<data>/searches/<search_id>/{search.json,summary.json,report.html}.",
    )
    p.add_argument(
        "file",
        metavar="FILE.toml|NAME",
        help='a search file (kind = "search"), or a built-in search: '
        + ", ".join(builtin_searches()),
    )
    p.add_argument("--scale", choices=SCALES, default="smoke", help="default: smoke")
    p.add_argument("--seed", type=int, default=0, help="fixes the sampled trials and every seed")
    p.add_argument(
        "--ray",
        metavar="auto|ADDRESS",
        default="auto",
        help="auto: a local Ray on this machine's cores (or $RAY_ADDRESS); else a cluster",
    )
    p.add_argument(
        "--budget",
        type=int,
        metavar="STEPS",
        help="stop the search once its trials' experiment-steps reach STEPS (default: none)",
    )
    p.add_argument("--torch-threads", type=int, default=1, metavar="N", help="per trial (1)")
    p.add_argument("--json", action="store_true", help="print one final JSON line to stdout")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines on stderr")
    add_data_option(p)
    p.set_defaults(func=cmd_search)


def cmd_searches(args: argparse.Namespace) -> int:
    from flexrl_core.search import listing

    if args.search_id is None:
        found = listing.list_searches(args.data_dir)
        if args.json:
            print(json.dumps(found))
        elif not found:
            print(f"no curriculum search in {args.data_dir}", file=sys.stderr)
        else:
            rows = [
                (s["search_id"], _status(s), _trials(s["trials"]), str(s["scale"]),
                 str(s["seed"]), str(s["objective"]), _best(s["best"]))
                for s in found
            ]  # fmt: skip
            header = ("SEARCH", "STATUS", "TRIALS", "SCALE", "SEED", "OBJECTIVE", "BEST")
            print_table(header, rows)
        return EXIT_OK
    try:
        view = listing.search_view(args.data_dir, args.search_id)
    except listing.UnknownSearchError as exc:
        print(f"flexrl searches: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json.dumps(view))
        return EXIT_OK
    print(f"{view['search_id']}: {view['title'] or view['name']}; {_status(view)}; "
          f"objective {view['objective']}; best {_best(view['best'])}")  # fmt: skip
    names = [d["name"] for d in view["space"]]
    print_table(
        ("TRIAL", *(n.upper() for n in names), "OBJECTIVE", "EPISODES", "STATUS", "RUN"),
        [_trial_row(t, names) for t in view["trials"]],
    )
    held = view["heldout"]
    if held.get("study_id"):
        seeds = ", ".join(map(str, held.get("seeds") or []))
        study = held["study_id"]
        print(f"held-out study {study} (seeds {seeds}); its report: {held.get('report') or '-'}")
    return EXIT_OK


def _status(s: dict[str, Any]) -> str:
    phase = s.get("phase")
    return f"{s['status']} ({phase})" if phase and s["status"] != "finished" else str(s["status"])


def _trials(counts: dict[str, int]) -> str:
    return f"{counts['ended']}/{counts['total']} ended, {counts['started']} started"


def _best(best: dict[str, Any] | None) -> str:
    return f"trial {best['trial']} ({best['objective']:.4g})" if best else "-"


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return value if isinstance(value, str) else json.dumps(value)


def _trial_row(t: dict[str, Any], names: list[str]) -> tuple[str, ...]:
    if t.get("objective") is not None:
        score = f"{t['objective']:.4g}"
    elif t.get("objective_so_far") is not None:
        score = f"{t['objective_so_far']:.4g} so far"
    else:
        score = "-"
    stopped = {"asha": "stopped early (ASHA)", "budget": "stopped (budget)"}
    by = t.get("stopped") or ""
    ended = stopped.get(by) or by or t.get("run_status") or "finished"
    episodes = t.get("episodes") if t.get("run_id") else None  # not started
    return (str(t["trial"]), *(_cell(t["params"].get(n)) for n in names), score,
            "-" if episodes is None else str(episodes), ended, t.get("run_id") or "-")  # fmt: skip


def add_searches(sub: Any) -> None:
    p = sub.add_parser(
        "searches",
        help="list the curriculum searches in the data folder, or one search's trials",
        description="Without SEARCH_ID: every search in the data folder, newest first. With "
        "it: its trials (parameters, objective, or while a trial trains its objective so far, "
        "episodes, status, run id) and its held-out study. It changes none of a search's "
        "files (opening the store marks runs whose process died interrupted, as `flexrl "
        "runs` does).",
    )
    p.add_argument("search_id", nargs="?", metavar="SEARCH_ID", help="a search's id")
    p.add_argument("--json", action="store_true", help="print JSON (what /api/searches serves)")
    add_data_option(p)
    p.set_defaults(func=cmd_searches)


__all__ = ["add_search", "add_searches", "cmd_search", "cmd_searches"]
