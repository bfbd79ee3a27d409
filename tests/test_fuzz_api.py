"""Property-based fuzzing of the live API against its own OpenAPI schema (schemathesis,
every check, stateful phase following the schema's links): a real `flexrl serve` on
loopback, a bounded number of cases, zero failures expected. The live stream is left out
(an endless response); schemathesis.toml says which state-dependent 422s are expected."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_schemathesis_finds_no_failure_in_the_whole_api(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    server = subprocess.Popen(
        [BIN / "flexrl", "serve", "--data", tmp_path / "data", "--port", "0", "--no-viewer",
         "--memory-budget", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = server.stdout.readline()
            if m := re.search(r"dashboard at (http://\S+?)/?$", line.strip()):
                url = m.group(1)
        assert url, "the server did not announce its address"
        fuzz = subprocess.run(
            [BIN / "schemathesis", "run", f"{url}/openapi.json", "--checks", "all",
             "--max-examples", "25", "--exclude-path-regex", "stream", "--seed", "7",
             "--workers", "1", "--request-timeout", "30"],
            cwd=ROOT, capture_output=True, text=True, timeout=480, env=env,
        )  # fmt: skip
        out = fuzz.stdout + fuzz.stderr
        summary = re.search(r"(\d+) generated, (\d+) passed", out)
        failures = out.find("FAILURES")  # the failing cases, before the long summary
        assert fuzz.returncode == 0 and summary, (
            out[failures:][:6000] if failures >= 0 else out[-6000:]
        )
        generated, passed = map(int, summary.groups())
        assert generated == passed > 500, out[-3000:]
    finally:
        server.terminate()
        server.wait(timeout=60)
