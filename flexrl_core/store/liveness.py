"""Is the process that claimed a run still alive? (pid + host + boot id + start time)

A run marked ``running`` whose process is gone (``kill -9``, a crash, a reboot) is marked
``interrupted`` by :meth:`RunStore.reap_interrupted`; these functions decide "gone".
"""

from __future__ import annotations

import os
import socket
from pathlib import Path


def current_boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _proc_stat(pid: int) -> tuple[str, str] | None:
    """(state, start time) of ``pid`` from /proc, or None where /proc is unavailable."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return ("gone", "")
    except OSError:
        return None
    fields = raw[raw.rfind(")") + 2 :].split()  # the command name may contain spaces
    return fields[0], fields[19]  # state (field 3), starttime (field 22)


def process_token(pid: int) -> str:
    stat = _proc_stat(pid)
    return stat[1] if stat else ""


def process_alive(
    pid: int | None, host: str | None, boot_id: str | None, start: str | None
) -> bool:
    """Whether the process that claimed a run may still be running it. A run claimed on
    another host cannot be checked and counts as alive."""
    if pid is None:
        return False
    if host and host != socket.gethostname():
        return True
    if boot_id and current_boot_id() and boot_id != current_boot_id():
        return False  # the machine rebooted since
    stat = _proc_stat(pid)
    if stat is not None:
        state, started = stat
        if state in ("gone", "Z", "X"):  # a zombie is dead: killed, not yet reaped
            return False
        return not start or started == start  # a different start time: the pid was reused
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
