"""What a process pays before it does anything: the server's and the CLI's imports.

Not a timing test: it asserts which heavy modules a fresh interpreter has imported once the
dashboard's app (everything ``flexrl serve`` imports) and the CLI are loaded. ``scipy.stats``
costs about 1.5 s of CPU to import (it parses its docstrings) and only the studies' intervals
use it; every server start, CLI call, study worker and Ray trial paid it before."""

from __future__ import annotations

import subprocess
import sys


def test_the_server_and_the_cli_start_without_importing_scipy_stats():
    probe = (
        "import sys, flexrl_app.main, flexrl_core.cli, flexrl_core.studies.analysis; "
        "print(sorted(m for m in sys.modules if m.startswith('scipy.stats')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout
    # and the statistics still work once asked for
    from flexrl_core.studies import stats

    point, low, high = stats.mean_ci([1.0, 2.0, 3.0, 4.0])
    assert low < point == 2.5 < high
