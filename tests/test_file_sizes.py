"""No source file of the product over 600 lines (issue 23): a file that long holds two
things, and the next change should split it rather than grow it. Tests and benchmarks are
not held to it (a test file is a list of cases)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LIMIT = 600


def test_no_source_file_is_over_600_lines():
    sources = [
        *ROOT.glob("flexrl_core/**/*.py"),
        *ROOT.glob("app/**/*.py"),
        *ROOT.glob("static/**/*.js"),
    ]
    assert len(sources) > 50  # the globs found the package
    long = {
        str(p.relative_to(ROOT)): n
        for p in sources
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > LIMIT
    }
    assert not long, f"over {LIMIT} lines: {long}"
