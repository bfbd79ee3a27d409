"""``flexrl tasks``: the tasks by name, the built-in ones and dm_control's suite
(``dmc/<domain>-<task>``), or one task's named entries."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from flexrl_core.commands import EXIT_OK, UsageError
from flexrl_core.tasks.base import TaskSpec


def cmd_tasks(args: argparse.Namespace) -> int:
    """The tasks by name: the built-in ones, then every family's (``dmc/...``); with a
    name, that task's entries."""
    from flexrl_core.tasks import task_names, task_spec

    if args.name:
        try:
            spec = task_spec(args.name)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if args.json:
            print(json.dumps(task_summary(spec, entries=True)))
            return EXIT_OK
        print(f"{spec.name}: {spec.description}")
        print(f"  {spec.episode_steps} steps of {spec.control_timestep:g} s")
        for kind, names in (("state", spec.observation_names), ("action", spec.action_names)):
            for i, n in enumerate(names):
                unit = spec.units.get(n, "")
                print(f"  {kind} {i:3d}  {n}" + (f"  [{unit}]" if unit else ""))
        return EXIT_OK
    from flexrl_core.tasks.plugins import failures

    for failure in failures():  # a broken plugin is named; the others are listed
        print(f"flexrl tasks: {failure}", file=sys.stderr)
    specs = [task_spec(n) for n in task_names()]
    if args.json:
        print(json.dumps([task_summary(s) for s in specs]))
        return EXIT_OK
    width = max(len(s.name) for s in specs)
    for s in specs:
        size = f"{s.n_observations} states, {s.n_actions} actions"
        print(f"{s.name:<{width}}  {size:<24}  {s.description}")
    return EXIT_OK


def task_summary(spec: TaskSpec, entries: bool = False) -> dict[str, Any]:
    """What ``--json`` prints of a task: its size and timing, with ``entries`` its names."""
    out: dict[str, Any] = {
        "name": spec.name,
        "description": spec.description,
        "states": spec.n_observations,
        "actions": spec.n_actions,
        "episode_steps": spec.episode_steps,
        "control_timestep": spec.control_timestep,
    }
    if entries:
        out["observation_names"] = list(spec.observation_names)
        out["action_names"] = list(spec.action_names)
        out["units"] = dict(spec.units)
    return out


def add_tasks(sub: Any) -> None:
    p = sub.add_parser(
        "tasks", help="list the tasks: the built-in ones and dm_control's suite (dmc/...)"
    )
    p.add_argument("name", nargs="?", help="print this task's named entries")
    p.add_argument("--json", action="store_true", help="print JSON to stdout")
    p.set_defaults(func=cmd_tasks)
