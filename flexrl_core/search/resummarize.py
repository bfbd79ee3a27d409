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
from flexrl_core.studies.resummarize import rewrite_each


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m flexrl_core.search.resummarize",
        description="rewrite search summaries (and their .md/.html) by today's statistics",
    )
    p.add_argument("summaries", nargs="+", type=Path, metavar="FILE.json")
    return rewrite_each(p.parse_args(argv).summaries, rewrite_search)


if __name__ == "__main__":
    sys.exit(main())
