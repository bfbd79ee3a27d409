"""``flexrl search FILE.toml``: parse, call, print. The work is in ``runner.py``.

Registered like the study commands, in ``flexrl_core/cli.py``'s ``COMMANDS``
(``add_search``)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from flexrl_core.commands import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, add_data_option
from flexrl_core.search.spec import SearchError, load_search
from flexrl_core.studies.spec import SCALES, StudyError


def cmd_search(args: argparse.Namespace) -> int:
    from flexrl_core.search.runner import SearchRunner

    def log(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    try:
        search = load_search(args.file)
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
    p.add_argument("file", metavar="FILE.toml", help='a search file (kind = "search")')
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


__all__ = ["add_search", "cmd_search"]
