"""``flexrl studies``, ``flexrl study`` and ``flexrl report``: parse, call, print.

Registered in ``flexrl_core/cli.py``'s ``COMMANDS``; the work is in ``runner.py``,
``analysis.py`` and ``report.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from flexrl_core.commands import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    add_data_option,
)
from flexrl_core.studies.builtin import builtin_studies, builtin_study
from flexrl_core.studies.spec import SCALES, Study, StudyError, expand, load_study, scale_catalog


def resolve_study(what: str) -> Study:
    """A built-in study's name, or a TOML file."""
    if what.endswith(".toml") or Path(what).is_file():
        return load_study(what)
    return builtin_study(what)


def _err(command: str, msg: str) -> None:
    print(f"flexrl {command}: error: {msg}", file=sys.stderr)


# -- flexrl studies -----------------------------------------------------------------------
def cmd_studies(args: argparse.Namespace) -> int:
    from flexrl_core.cost import calibrate, estimate_seconds, shape_key

    rows: list[dict[str, Any]] = []
    calibrations: dict[str, Any] = {}
    if args.estimate:
        torch_threads(args.torch_threads)
    for s in builtin_studies().values():
        if args.study and s.name not in args.study:
            continue
        scales = {}
        for scale, (configs, info) in scale_catalog(s).items():
            scales[scale] = info
            if args.estimate:
                total = 0.0
                for c in configs.values():
                    key = shape_key(c)
                    if key not in calibrations:
                        calibrations[key] = calibrate(c)
                    total += estimate_seconds(c, calibrations[key])
                scales[scale]["estimated_s"] = total
        rows.append(
            {
                "name": s.name,
                "figure": s.figure,
                "title": s.title,
                "variants": [v.name for v in s.all_variants()],
                "claims": [c.text for c in s.claims],
                "scales": scales,
            }
        )
    if args.json:
        print(json.dumps(rows))
        return EXIT_OK
    for r in rows:
        print(f"{r['name']:<8} {r['figure']:<9} {r['title']}")
        print(f"{'':<18} variants: {', '.join(r['variants'])}")
        for scale, info in r["scales"].items():
            line = (
                f"{'':<18} {scale:<7} {info['seeds']} seeds x {info['episodes']} episodes of "
                f"{info['episode_steps']} steps"
            )
            if "estimated_s" in info:
                line += f": ~{_hours(info['estimated_s'])} of one process here"
            print(line)
    if args.estimate:
        import torch

        from flexrl_core.resources import cpu_model

        print(
            f"\nestimates: a short episode of each variant's networks timed now on {cpu_model()} "
            f"with {torch.get_num_threads()} torch thread(s): as loaded as the machine is now",
            file=sys.stderr,
        )
    print(f"\nRun one: flexrl study NAME|FILE.toml --scale {'|'.join(SCALES)}", file=sys.stderr)
    return EXIT_OK


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def torch_threads(n: int | None) -> None:
    import torch

    if n:
        torch.set_num_threads(n)


def add_studies(sub: Any) -> None:
    p = sub.add_parser("studies", help="list the built-in studies (the thesis's figures)")
    p.add_argument("study", nargs="*", help="only these studies")
    p.add_argument(
        "--estimate",
        action="store_true",
        help="time a short episode of every variant's networks here and print each scale's "
        "estimated time (seconds per distinct network; minutes for all studies)",
    )
    p.add_argument("--torch-threads", type=int, default=1, metavar="N", help="for --estimate")
    p.add_argument("--json", action="store_true", help="print JSON to stdout")
    p.set_defaults(func=cmd_studies)


# -- flexrl study -------------------------------------------------------------------------
def cmd_study(args: argparse.Namespace) -> int:
    from flexrl_core.studies.runner import run_study

    try:
        study = resolve_study(args.study)
        expand(study, args.scale)  # every variant validates before anything runs
    except StudyError as exc:
        _err("study", str(exc))
        return EXIT_USAGE

    def log(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    try:
        outcome = run_study(
            study,
            args.scale,
            args.data_dir,
            ray=args.ray,
            device=args.device,
            torch_threads=args.torch_threads,
            log=log,
            reuse=not args.no_reuse,
            **_turns(args.chunk),
            workers=_workers(args.workers, study, args.ray),
            batch=args.batch,
        )
    except StudyError as exc:
        _err("study", str(exc))
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("flexrl study: interrupted; run the same command again to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"study {outcome.study_id}: {outcome.status}; report {outcome.report}", file=sys.stderr)
    for v in outcome.summary.get("claims", []):
        print(f"  {v['verdict']:<15} {v['text']}", file=sys.stderr)
    if args.json:
        out = {
            "study_id": outcome.study_id,
            "status": outcome.status,
            "runs": list(outcome.runs.values()),
            "report": str(outcome.report),
        }
        print(json.dumps(out))
    return EXIT_OK if outcome.status == "finished" else EXIT_FAILED


def _workers(text: str, study: Study, ray: str | None) -> int:
    """``--workers``: a number, or ``auto`` (on this machine: a process per core, at most one
    per variant; with Ray: Ray places the trials)."""
    from flexrl_core.studies.turns import default_workers

    if text == "auto":
        return 1 if ray is not None else default_workers(len(study.all_variants()))
    return int(text)


def _turns(chunk: int | str) -> dict[str, Any]:
    """``run_study``'s ``chunk`` and ``balance`` from ``--chunk N|auto|whole``."""
    if isinstance(chunk, int):
        return {"chunk": chunk, "balance": True}
    return {"chunk": None, "balance": chunk == "auto"}


def _chunk_arg(text: str) -> int | str:
    if text in ("auto", "whole"):
        return text
    if text.isdigit() and int(text) >= 1:
        return int(text)
    raise argparse.ArgumentTypeError(f"expected auto, whole or a whole number >= 1, got {text!r}")


def _workers_arg(text: str) -> str:
    if text == "auto" or (text.isdigit() and int(text) >= 1):
        return text
    raise argparse.ArgumentTypeError(f"expected auto or a whole number >= 1, got {text!r}")


def add_study(sub: Any) -> None:
    p = sub.add_parser(
        "study",
        help="run (or resume) a study: a thesis figure with confidence intervals",
        description="Run a built-in study (`flexrl studies`) or a TOML study file. Each "
        "variant is one run in the data folder (its seeds batched as experiments). Running "
        "the same command again skips finished runs and resumes interrupted ones. Writes "
        "<data>/studies/<study_id>/{study.json,summary.json,report.html}.",
    )
    p.add_argument("study", metavar="NAME|FILE", help="a built-in study or a TOML file")
    p.add_argument("--scale", choices=SCALES, default="smoke", help="default: smoke")
    p.add_argument(
        "--ray",
        metavar="auto|ADDRESS",
        help="run each variant as a Ray Tune trial (needs `pip install flexrl[ray]`)",
    )
    p.add_argument("--device", help="auto, cpu or cuda (how runs execute; not in the id)")
    p.add_argument(
        "--no-reuse",
        action="store_true",
        help="train every variant, even where a finished run in the data folder has the "
        "same config (by default that run is reused)",
    )
    p.add_argument("--torch-threads", type=int, metavar="N", help="torch threads per run")
    p.add_argument(
        "--chunk",
        type=_chunk_arg,
        default="auto",
        metavar="N|auto|whole",
        help="train the variants in turns of N episodes, so a study stopped early has them "
        "all at about the same episode (exact resume: the numbers are those of one go); "
        "default auto: on workers that the variants outnumber, turns of a tenth of what a "
        "run has left, "
        "so that no worker idles while another trains the last variant, else whole runs; "
        "whole: each run to its end in one turn",
    )
    p.add_argument(
        "--workers",
        type=_workers_arg,
        default="auto",
        metavar="N|auto",
        help="train the variants in N processes at once, one variant each at a time, every "
        "run exactly as alone (default auto: one per core, at most one per variant; "
        "--torch-threads then defaults to the cores shared out among them)",
    )
    p.add_argument(
        "--batch",
        action="store_true",
        help="train variants whose networks and schedules are equal (most of the beyond-* "
        "studies') together as one batched network, each storing exactly what it stores "
        "alone; pays where a run is small for its device (few seeds, a GPU), not at 5 "
        "seeds on a CPU (README, benchmarks/batched_variants.py)",
    )
    p.add_argument("--json", action="store_true", help="print one final JSON line to stdout")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines on stderr")
    add_data_option(p)
    p.set_defaults(func=cmd_study)


# -- flexrl report ------------------------------------------------------------------------
def cmd_report(args: argparse.Namespace) -> int:
    from flexrl_core.studies.analysis import killed_sessions, summarize
    from flexrl_core.studies.records import read_study_record
    from flexrl_core.studies.report import write_report
    from flexrl_core.studies.runner import current_definition, study_cost

    try:
        record = current_definition(read_study_record(args.data_dir, args.study_id))
    except StudyError as exc:
        _err("report", str(exc))
        return EXIT_FAILED
    killed = killed_sessions(args.data_dir, record)
    summary = summarize(args.data_dir, record, killed)
    summary["cost"] = study_cost(args.data_dir, record, killed)
    out = Path(args.out)
    if out.is_dir():  # a folder: the report goes in it, named by the study
        out = out / f"{args.study_id}.html"
    try:
        write_report(summary, out)
        if args.summary:
            Path(args.summary).write_text(json.dumps(summary, indent=1) + "\n")
        if args.markdown:
            from flexrl_core.studies.report import render_markdown

            Path(args.markdown).write_text(render_markdown(summary))
    except OSError as exc:
        _err("report", f"cannot write {exc.filename}: {exc.strerror or exc}")
        return EXIT_FAILED
    print(f"report {out}", file=sys.stderr)
    return EXIT_OK


def add_report(sub: Any) -> None:
    p = sub.add_parser("report", help="write a study's HTML report (self-contained, offline)")
    p.add_argument("study_id", help="a study id (`<data>/studies/` lists them)")
    p.add_argument(
        "--out",
        "-o",
        metavar="FILE.html|DIR",
        required=True,
        help="a file, or a folder for <study_id>.html",
    )
    p.add_argument("--summary", metavar="FILE.json", help="also write the JSON summary here")
    p.add_argument("--markdown", metavar="FILE.md", help="also write claims + table as Markdown")
    add_data_option(p)
    p.set_defaults(func=cmd_report)


__all__ = ["add_report", "add_studies", "add_study", "cmd_report", "cmd_studies", "cmd_study"]
