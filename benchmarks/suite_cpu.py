"""Where the test suite's CPU goes: every process it starts, by kind.

The suite is CPU-bound on two cores (its wall time is about its CPU time over two), and
most of that CPU is spent outside the pytest workers, where ``--durations`` does not see it:
Chromium drawing pages and software WebGL, the ``flexrl serve`` servers the browser tests
start, ``flexrl`` CLI subprocesses, spawned study workers, Ray, schemathesis. This runs a
command (by default the suite as ``make test`` runs it) and reads every process's CPU time
from ``/proc`` twice a second, keeping for each process its last reading, summed by kind.

What it counts: processes at this script's nice or lower (a study niced beside it is left
out, as it should be; so run this one un-niced), not this script's own; for a process that
was already running at the start, only what it spent after. What it misses: the last half
second of a process that ends between two readings (short-lived processes are undercounted a
little). Linux only.
Writes ``docs/benchmarks/suite_cpu.json`` (``--out``), with the CPU named; compare runs only
on one machine, and mind that this machine's speed varies by ±15 % from run to run.

    .venv/bin/python benchmarks/suite_cpu.py [--out FILE] [-- COMMAND ...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from flexrl_core.resources import cpu_flags, cpu_model

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "benchmarks" / "suite_cpu.json"
SUITE = [
    sys.executable, "-m", "pytest", "-n", "3", "--dist", "loadfile", "--no-loadscope-reorder",
    "-q", "-p", "no:cacheprovider",
]  # fmt: skip
TICK = os.sysconf("SC_CLK_TCK")
KINDS = (  # the first whose words all occur in the command line
    ("chromium", ("chrom",)),
    ("playwright driver", ("playwright",)),
    ("flexrl serve", ("flexrl", "serve")),
    ("study worker (spawned)", ("multiprocessing", "spawn")),
    ("ray", ("ray",)),
    ("schemathesis", ("schemathesis",)),
    ("flexrl CLI", ("flexrl",)),
    ("pytest worker", ("execnet",)),
    ("pytest worker", ("import sys;exec(eval(",)),
    ("pytest", ("pytest",)),
)


def kind(cmdline: str) -> str:
    for name, words in KINDS:
        if all(w in cmdline for w in words):
            return name
    return "other"


def read(pid: str) -> tuple[float, int, float, str] | None:
    """(CPU seconds, nice, start time in ticks since boot, command line), or None if gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None
    cmd = raw.replace(b"\0", b" ").decode(errors="replace")
    fields = stat[stat.rindex(")") + 2 :].split()  # after the command name, which may hold spaces
    utime, stime, nice, start = int(fields[11]), int(fields[12]), int(fields[16]), int(fields[19])
    return (utime + stime) / TICK, nice, start, cmd


def sample(command: list[str], every: float = 0.5) -> dict[str, object]:
    me, own_nice = str(os.getpid()), os.nice(0)
    baseline: dict[tuple[str, float], float] = {}  # a process already running: its CPU then
    last: dict[tuple[str, float], tuple[float, str]] = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        if (r := read(pid)) is not None:
            baseline[(pid, r[2])] = r[0]
    t0 = time.monotonic()
    proc = subprocess.Popen(command, cwd=ROOT)
    while True:
        for pid in filter(str.isdigit, os.listdir("/proc")):
            r = read(pid)
            if r is None or pid == me or r[1] > own_nice or not r[3]:  # niced, or a kernel thread
                continue
            key = (pid, r[2])
            last[key] = (r[0] - baseline.get(key, 0.0), kind(r[3]))
        if proc.poll() is not None:
            break
        time.sleep(every)
    wall = time.monotonic() - t0
    by_kind: dict[str, float] = {}
    processes: Counter[str] = Counter()
    for cpu, k in last.values():
        if cpu > 0:
            by_kind[k] = by_kind.get(k, 0.0) + cpu
            processes[k] += 1
    total = sum(by_kind.values())
    return {
        "command": command,
        "returncode": proc.returncode,
        "wall_s": round(wall, 1),
        "cpu_s": round(total, 1),
        "cores_busy": round(total / wall, 2),
        "by_kind": {
            k: {"cpu_s": round(v, 1), "share": round(v / total, 3), "processes": processes[k]}
            for k, v in sorted(by_kind.items(), key=lambda kv: -kv[1])
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("command", nargs="*", help="the command to measure (default: the suite)")
    args = ap.parse_args()
    result = {
        "cpu": cpu_model(),
        "cpu_flags": sorted(cpu_flags()),
        "cores": os.cpu_count(),
        "measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        **sample(args.command or SUITE),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
