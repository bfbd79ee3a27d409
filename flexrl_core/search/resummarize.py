"""Committed search summaries brought to today's statistics without their run stores.

A search's summary (``runner.summarize_search``) carries its held-out study's summary,
which alone holds verdicts, with the ``stats_version`` that made it. When a rule changes
(``studies.stats.STATS_VERSION``)::

    python -m flexrl_core.search.resummarize docs/beyond/search-reacher.json

re-judges the held-out study from its own per-seed curves (``runner.resummarize_search``)
and rewrites FILE.json, and FILE.md and FILE.html where they exist beside it (a FILE.md
with words added by hand is kept: ``runner.rewrite_search``). A summary
whose held-out study holds no per-seed curves is named, with exit status 1, and left
untouched. The study summaries' counterpart is ``flexrl_core.studies.resummarize``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from flexrl_core.search.runner import rewrite_search
from flexrl_core.studies.analysis import NotRegenerableError


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m flexrl_core.search.resummarize",
        description="rewrite search summaries (and their .md/.html) by today's statistics",
    )
    p.add_argument("summaries", nargs="+", type=Path, metavar="FILE.json")
    args = p.parse_args(argv)
    failed = 0
    for path in args.summaries:
        try:
            written = rewrite_search(path)
        except NotRegenerableError as exc:
            print(f"{path}: not rewritten: {exc}", file=sys.stderr)
            failed += 1
            continue
        print(f"{path}: rewritten ({', '.join(map(str, written))})")
        md = path.with_suffix(".md")
        if md.exists() and md not in written:
            print(f"{md}: kept: it holds words added by hand; redraw it by hand", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
