"""``flexrl export RUN``: a run's metrics per episode and experiment, with the stage, as CSV
or JSON (to stdout or a file). ``episode`` counts from 1 (the policy after that many
training episodes, as the page plots it); ``episode_index`` is the stored 0-based index."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from typing import Any, TextIO

from flexrl_core.commands import EXIT_OK, UsageError, add_data_option
from flexrl_core.store import RunRecord, RunStore


def cmd_export(args: argparse.Namespace) -> int:
    with RunStore(args.data_dir) as store:
        run = store.get_run(args.run)
        rows = store.metrics(run.id, args.kind)
    components = list(run.experiment_config().task_spec().reward_components)
    records = [
        {
            "run_id": m.run_id,
            "kind": m.kind,
            # counted from 1, as the page and the reports plot it (issue 41 §15)
            "episode": m.episode + 1,
            "episode_index": m.episode,
            "stage": m.stage,
            "experiment": m.experiment,
            "return": m.value,
            "return_std": m.std,
            **{f"return/{c}": v for c, v in zip(components, m.components, strict=True)},
            "critic_loss": m.critic_loss,
        }
        for m in rows
    ]
    if args.output:
        try:
            with open(args.output, "w", newline="") as f:
                _write_export(f, args.format, run, components, records)
        except OSError as exc:
            raise UsageError(f"--output {args.output}: {exc.strerror or exc}") from None
    else:
        _write_export(sys.stdout, args.format, run, components, records)
    return EXIT_OK


def _write_export(
    out: TextIO, fmt: str, run: RunRecord, components: list[str], records: list[dict[str, Any]]
) -> None:
    if fmt == "json":
        json.dump({"run": run.to_dict(), "reward_components": components, "metrics": records}, out)
        out.write("\n")
        return
    fields = ["run_id", "kind", "episode", "episode_index", "stage", "experiment", "return"]
    fields += ["return_std"]
    fields += [f"return/{c}" for c in components] + ["critic_loss"]
    writer = csv.DictWriter(out, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)


def add_export(sub: Any) -> None:
    p = sub.add_parser("export", help="metrics per episode and experiment, with the stage")
    p.add_argument("run", help="run id (or a unique prefix)")
    p.add_argument("--format", choices=("csv", "json"), default="csv")
    p.add_argument("--kind", choices=("train", "eval"), help="only training or evaluation rows")
    p.add_argument("--output", "-o", metavar="FILE", help="write here instead of stdout")
    add_data_option(p)
    p.set_defaults(func=cmd_export)
