"""The ``flexrl`` command line: presets, train, runs, show, resume, export.

Every command works on one data folder (``--data``, else ``$FLEXRL_DATA``, else
``./flexrl-data``; see ``flexrl_core/store.py``). Progress and messages go to stderr;
``--json`` output goes to stdout, so it can be piped.

Exit codes: 0 finished (or the command succeeded), 1 a run failed or diverged or the
command could not be done (unknown run id, damaged store), 2 an invalid config or
command line (the message names the field), 130 stopped by Ctrl-C (resumable).

This module only parses, formats and wires: training is ``flexrl_core.train``, storage is
``flexrl_core.store``, terminal progress ``flexrl_core.progress``. A new command is one
``_add_<name>`` function in :data:`COMMANDS`; a command from outside the library (``flexrl
serve``, by the web dashboard) registers in the :data:`COMMAND_GROUP` entry-point group.
"""

from __future__ import annotations

import argparse
import difflib
import json
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from flexrl_core.commands import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    UsageError,
    add_data_option,
    print_table,
)
from flexrl_core.config import (
    LEARNER_SECTIONS,
    ExperimentConfig,
    config_to_toml,
    parse_config,
    read_toml,
    validation_problems,
)
from flexrl_core.export import add_export
from flexrl_core.policies import add_policy_commands
from flexrl_core.presets import preset, presets
from flexrl_core.progress import ProgressView
from flexrl_core.resources import PrecisionError, TooLargeError, check_fits, check_precision
from flexrl_core.search.commands import add_search, add_searches
from flexrl_core.store import (
    RUN_STATUSES,
    STARTABLE,
    RunRecord,
    RunStore,
    StoreError,
    default_data_dir,
)
from flexrl_core.studies.commands import add_report, add_studies, add_study
from flexrl_core.task_commands import add_tasks

REPLAY_NOTE = (
    "The latest checkpoint holds everything the next episode depends on (replay memory, "
    "optimiser moments, every generator), so a resumed run continues bit for bit as if it "
    "had never stopped, whether it was stopped by Ctrl-C, a kill or a full disk."
)


# -- configs from presets, files and flags ------------------------------------------------
def parse_literal(raw: str) -> Any:
    """A ``--set`` value: a TOML literal (``1e-3``, ``true``, ``[1, 0]``,
    ``[{start_episode = 0}]``), else JSON (``null``), else the plain string."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        pass
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """``["key=value", ...]`` -> {key: value}; keys must be ExperimentConfig fields."""
    fields = list(ExperimentConfig.model_fields)
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise UsageError(f"--set {item!r}: write key=value, e.g. --set critic_lr=1e-3")
        section, dot, sub = key.partition(".")
        if dot and section in LEARNER_SECTIONS:  # --set td3.policy_delay=3
            out.setdefault(section, {})[sub] = parse_literal(raw.strip())
            continue
        if key not in fields:
            close = difflib.get_close_matches(key, fields, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise UsageError(f"--set {key}: unknown field{hint}; fields are: {', '.join(fields)}")
        out[key] = parse_literal(raw.strip())
    return out


def describe_validation(exc: ValidationError, source: str) -> str:
    """One line per problem, naming the field, its allowed values and what was given."""
    lines = []
    for problem in validation_problems(exc):
        loc = ".".join(str(p) for p in problem.loc)
        msg = problem.msg
        if problem.type == "extra_forbidden":
            msg = f"unknown field; fields are: {', '.join(ExperimentConfig.model_fields)}"
        elif loc and problem.type != "missing":
            msg += f" (got {problem.input!r})"
        lines.append(f"{source}: {loc + ': ' if loc else ''}{msg}")
    return "\n".join(lines)


def build_config(args: argparse.Namespace) -> ExperimentConfig:
    """Preset or TOML file, then the flag overrides, then ``--set``; validated once."""
    if args.preset:
        try:
            base = preset(args.preset).model_dump()
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        source = f"preset {args.preset}"
    else:
        path = Path(args.config)
        try:
            base = read_toml(path)
        except ValueError as exc:
            raise UsageError(f"--config {exc}") from None
        source = str(path)
    flags = {
        "experiments": args.experiments,
        "episodes": args.episodes,
        "episode_steps": args.episode_steps,
        "seed": args.seed,
        "device": args.device,
    }
    overrides = {k: v for k, v in flags.items() if v is not None}
    overrides.update(parse_assignments(args.set or []))
    if overrides.get("device") == "cuda":
        from flexrl_core.agents.base import resolve_device  # torch: only when asked for

        try:
            resolve_device("cuda")
        except ValueError as exc:
            raise UsageError(f"device: {exc} (allowed: auto, cpu, cuda)") from None
    if overrides:
        source += " with " + ", ".join(f"{k}={v!r}" for k, v in overrides.items())
    try:
        return parse_config({**base, **overrides})
    except ValidationError as exc:
        raise UsageError(describe_validation(exc, source)) from None


@contextmanager
def _stop_on_signals(stop: threading.Event, say: Callable[[str], None]) -> Iterator[None]:
    """First Ctrl-C (or SIGTERM): stop after the current episode, cleanly (``cancelled``,
    resumable). A second one: stop now (``interrupted``, resumable from the last
    checkpoint)."""

    def handler(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        say("stopping after the current episode (press Ctrl-C again to stop at once)")

    if threading.current_thread() is not threading.main_thread():
        yield  # signals can only be handled in the main thread
        return
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


# -- commands -----------------------------------------------------------------------------
def _run_training(args: argparse.Namespace, run: RunRecord, config: ExperimentConfig | None) -> int:
    """Train ``run`` (new or resumed) with progress and Ctrl-C handling; the exit code."""
    from flexrl_core.runs import train

    view = ProgressView(run.id)
    stop = threading.Event()
    status = "interrupted"
    crash: Exception | None = None
    try:
        with _stop_on_signals(stop, view.say):
            result = train(
                config,
                data_dir=args.data_dir,
                on_event=view.on_event,
                stop=stop,
                run_id=run.id,
                keep_resume=getattr(args, "keep_resume", 1),
            )
        status = result.status
    except KeyboardInterrupt:
        pass
    except StoreError:
        raise
    except Exception as exc:  # the run is marked failed (its traceback is in the store)
        crash = exc
    finally:
        view.close()
    with RunStore(args.data_dir) as store:
        final = store.get_run(run.id)
        if crash is not None and final.status in ("queued", "running"):
            # it failed before training started (e.g. building the task)
            store.set_status(run.id, "failed", f"{type(crash).__name__}: {crash}")
            final = store.get_run(run.id)
        summary = store.latest_evaluation(run.id)
    line = f"run {final.id} {final.status} after {final.episodes_done}/{final.episodes} episodes"
    if summary is not None:
        # episodes count from 1 for people, as on the dashboard (flexrl_app.labels)
        n = summary.episode + 1
        line += f"; evaluation at episode {n}: {summary.mean:.1f} ± {summary.std:.1f}"
    if final.status in ("cancelled", "interrupted"):
        if final.error and "flexrl resume" in final.error:
            line += f": {final.error}"
        else:
            line += f". `flexrl resume {final.id}` continues it."
    elif final.error:
        line += f": {final.error.splitlines()[0]}"
    print(line, file=sys.stderr)
    if args.json:
        out = {
            "run_id": final.id,
            "status": final.status,
            "episodes": final.episodes_done,
            "final_eval_mean": summary.mean if summary else None,
            "final_eval_std": summary.std if summary else None,
        }
        print(json.dumps(out), flush=True)
    if status == "finished":
        return EXIT_OK
    if final.status in ("cancelled", "interrupted"):
        return EXIT_INTERRUPTED
    return EXIT_FAILED


def cmd_presets(args: argparse.Namespace) -> int:
    table = presets()
    if args.name:
        try:
            print(config_to_toml(preset(args.name)), end="")
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        return EXIT_OK
    if args.json:
        print(json.dumps([{"name": p.name, "description": p.description} for p in table.values()]))
        return EXIT_OK
    width = max(len(n) for n in table)
    for p in table.values():
        print(f"{p.name:<{width}}  {p.description}")
    return EXIT_OK


def cmd_train(args: argparse.Namespace) -> int:
    config = build_config(args)
    if args.dry_run:
        print(config_to_toml(config), end="")
        return EXIT_OK
    try:  # refused before the run exists (exit 2)
        check_precision(config)
        check_fits(config)
    except (TooLargeError, PrecisionError) as exc:
        raise UsageError(str(exc)) from None
    with RunStore(args.data_dir) as store:
        run = store.create_run(config, name=args.name or config.name or args.preset)
    return _run_training(args, run, config)


def cmd_resume(args: argparse.Namespace) -> int:
    with RunStore(args.data_dir) as store:
        run = store.get_run(args.run)
        if run.status not in (*STARTABLE, "running"):  # before a banner that promises one
            raise StoreError(
                f"run {run.id} is {run.status}; only {', '.join(STARTABLE)} runs can be resumed"
            )
        config = run.experiment_config()
        if args.device:
            config = config.with_overrides(device=args.device)
        # the latest checkpoint continues it bit for bit; train() warns where it cannot
        # (that checkpoint damaged, or one without the replay memory)
        print(f"resuming run {run.id} ({run.status}). {REPLAY_NOTE}", file=sys.stderr)
    return _run_training(args, run, config if args.device else None)


def _eval_cell(store: RunStore, run: RunRecord) -> str:
    s = store.latest_evaluation(run.id)
    # counted from 1, as train's last line and the dashboard count (show and tags: from 0)
    return "" if s is None else f"{s.mean:.1f} ± {s.std:.1f} (episode {s.episode + 1})"


def cmd_runs(args: argparse.Namespace) -> int:
    with RunStore(args.data_dir) as store:
        runs = store.list_runs(args.status)
        if args.json:
            out = []
            for r in runs:
                d = r.to_dict()
                s = store.latest_evaluation(r.id)
                d["latest_evaluation"] = s._asdict() if s else None
                out.append(d)
            print(json.dumps(out))
            return EXIT_OK
        if not runs:
            print(f"no runs in {store.data_dir}", file=sys.stderr)
            return EXIT_OK
        rows = [
            (
                r.id,
                r.name,
                r.task,
                r.status,
                f"{r.episodes_done}/{r.episodes}",
                str(r.experiments),
                _eval_cell(store, r),
                time.strftime("%Y-%m-%d %H:%M", time.localtime(r.created_at)),
            )
            for r in runs
        ]
    print_table(("ID", "NAME", "TASK", "STATUS", "EPISODES", "E", "EVAL", "CREATED"), rows)
    return EXIT_OK


def cmd_show(args: argparse.Namespace) -> int:
    with RunStore(args.data_dir) as store:
        run = store.get_run(args.run)
        evals = store.evaluations(run.id)
        checkpoints = store.checkpoints(run.id)
    config = run.experiment_config()
    if args.toml:
        print(config_to_toml(config), end="")
        return EXIT_OK
    if args.json:
        out = run.to_dict()
        out["evaluations"] = [e._asdict() for e in evals]
        out["checkpoints"] = [{**c._asdict(), "path": str(c.path)} for c in checkpoints]
        print(json.dumps(out))
        return EXIT_OK
    spec = config.task_spec()
    print(f"run {run.id}  {run.name}")
    print(
        f"  status    {run.status}"
        + (f" (pid {run.pid} on {run.host})" if run.status == "running" else "")
    )
    print(f"  task      {run.task}, {config.algorithm}, critic {config.critic}")
    print(
        f"  progress  {run.episodes_done}/{run.episodes} episodes, {run.experiments} experiment(s)"
    )
    print(f"  created   {_local(run.created_at)}   ended {_local(run.ended_at)}")
    if run.error:
        print("  error     " + run.error.replace("\n", "\n            "))
    print("  curriculum")
    for k, st in enumerate(config.build_curriculum().stages):
        states = [n for n, m in zip(spec.observation_names, st.state_mask, strict=True) if m]
        actions = [n for n, m in zip(spec.action_names, st.action_mask, strict=True) if m]
        opened = f"{', '.join(states)} | {', '.join(actions)}"
        print(f"    stage {k} from episode {st.start_episode}: {opened}")
    defaults = ExperimentConfig().model_dump()
    changed = {
        k: v
        for k, v in config.model_dump().items()
        if k not in ("curriculum", "name", "task") and v != defaults[k]
    }
    print(
        "  settings  " + (", ".join(f"{k}={v}" for k, v in changed.items()) or "Table 4 defaults")
    )
    if evals:
        print(
            "  evaluations after episode (0-based, as in tags and exports): mean over "
            "experiments ± std over every experiment and start"
        )
        for e in evals:
            print(f"    episode {e.episode:>5}  stage {e.stage}  {e.mean:9.2f} ± {e.std:.2f}")
    if checkpoints:
        print("  checkpoints (weights after the episode; a resume starts at the next one)")
        for c in checkpoints:
            size = f"{c.size / 1e6:.1f} MB"
            print(f"    {c.tag:<16} episode {c.episode:>5}  stage {c.stage}  {size}")
    return EXIT_OK


def _local(t: float | None) -> str:
    return "—" if t is None else time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t))


# -- the parser ---------------------------------------------------------------------------


def _add_presets(sub: Any) -> None:
    p = sub.add_parser("presets", help="list the thesis's experiments as presets")
    p.add_argument("name", nargs="?", help="print this preset's config as TOML")
    p.add_argument("--json", action="store_true", help="print JSON to stdout")
    p.set_defaults(func=cmd_presets)


def _add_train(sub: Any) -> None:
    p = sub.add_parser(
        "train",
        help="train a preset or a TOML config into the data folder",
        description="Train a preset or a TOML config file (fields of ExperimentConfig). "
        "Ctrl-C stops after the current episode; the run is resumable. "
        "Checkpoints are written every episode (latest), at every evaluation and at the end "
        "of every stage. " + REPLAY_NOTE,
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--preset", metavar="NAME", help="a preset (`flexrl presets` lists them)")
    what.add_argument("--config", metavar="FILE", help="a TOML file of ExperimentConfig fields")
    p.add_argument("--experiments", type=int, metavar="E", help="experiments (seeds) batched")
    p.add_argument("--episodes", type=int, metavar="N", help="training episodes")
    p.add_argument("--episode-steps", type=int, metavar="T", help="control steps per episode")
    p.add_argument("--seed", type=int, help="seed of experiment 0 (experiment e: seed + e)")
    p.add_argument("--device", help="auto, cpu or cuda")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="any config field; VALUE is a TOML/JSON literal (repeatable), e.g. "
        "--set critic=multi_column --set actor_lr=1e-3",
    )
    p.add_argument("--name", help="label of the run (default: the preset's name)")
    p.add_argument("--json", action="store_true", help="print one final JSON line to stdout")
    p.add_argument(
        "--dry-run", action="store_true", help="print the validated config as TOML and exit"
    )
    _add_keep_resume(p)
    add_data_option(p)
    p.set_defaults(func=cmd_train)


def _add_runs(sub: Any) -> None:
    p = sub.add_parser("runs", help="list runs (marks dead 'running' runs interrupted)")
    p.add_argument("--status", choices=RUN_STATUSES, help="only runs with this status")
    p.add_argument("--json", action="store_true", help="print JSON to stdout")
    add_data_option(p)
    p.set_defaults(func=cmd_runs)


def _add_show(sub: Any) -> None:
    p = sub.add_parser("show", help="one run: status, curriculum, evaluations, checkpoints")
    p.add_argument("run", help="run id (or a unique prefix)")
    p.add_argument("--json", action="store_true", help="print JSON to stdout")
    p.add_argument("--toml", action="store_true", help="print the run's config as TOML")
    add_data_option(p)
    p.set_defaults(func=cmd_show)


def _add_resume(sub: Any) -> None:
    p = sub.add_parser(
        "resume",
        help="continue an interrupted or cancelled run from its latest checkpoint",
        description="Continue an interrupted, cancelled (or queued) run from its newest "
        "checkpoint that verifies. " + REPLAY_NOTE,
    )
    p.add_argument("run", help="run id (or a unique prefix)")
    p.add_argument("--device", help="train on another device (auto, cpu, cuda)")
    p.add_argument("--json", action="store_true", help="print one final JSON line to stdout")
    _add_keep_resume(p)
    add_data_option(p)
    p.set_defaults(func=cmd_resume)


def _add_keep_resume(p: Any) -> None:
    p.add_argument(
        "--keep-resume",
        type=_positive_int,
        default=1,
        metavar="K",
        help="resume points kept (with their replay memory): the latest (default 1) and "
        "K-1 older ones as resume-<episode>",
    )


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


COMMANDS: list[Callable[[Any], None]] = [
    *(add_tasks, _add_presets, _add_train, _add_runs, _add_show, _add_resume, add_export),
    add_policy_commands,  # flexrl_core/policies.py: import, export-policy
    *(add_studies, add_study, add_report),  # flexrl_core/studies/commands.py
    *(add_search, add_searches),  # flexrl_core/search/commands.py
]
"""The library's own commands: each adds its subparser, whose ``func(args)`` returns the
exit code."""

COMMAND_GROUP = "flexrl.commands"
"""Entry-point group of commands registered from outside the library: the web dashboard
registers ``serve`` there (``pyproject.toml``), so ``flexrl_core`` never imports ``app``.
An entry point names an ``add(subparsers)`` function like those in :data:`COMMANDS`; its
command's ``func(args)`` gets ``args.data_dir``, the resolved data folder."""


def _registered_commands() -> list[Callable[[Any], None]]:
    from importlib.metadata import entry_points

    adds = []
    for ep in entry_points(group=COMMAND_GROUP):
        try:
            adds.append(ep.load())
        except ImportError as exc:  # e.g. the web extra's packages are missing
            print(f"flexrl: command {ep.name!r} unavailable: {exc}", file=sys.stderr)
    return adds


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flexrl",
        description="Flexible curriculum learning for deep RL (flexible DDPG, Dorscheidt "
        "2018). Runs live in a data folder: an SQLite database plus checkpoints.",
        epilog="exit codes: 0 ok, 1 run failed/diverged or command failed, 2 invalid config "
        "or usage, 130 stopped by Ctrl-C (resumable)",
    )
    parser.add_argument(
        "--data", metavar="DIR", help="data folder (default: $FLEXRL_DATA, else ./flexrl-data)"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in [*COMMANDS, *_registered_commands()]:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.data_dir = Path(args.data) if args.data else default_data_dir()
    args.data = args.data_dir
    try:
        code: int = args.func(args)
        return code
    except UsageError as exc:
        print(f"flexrl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except StoreError as exc:
        print(f"flexrl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("flexrl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `flexrl export RUN | head`
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
