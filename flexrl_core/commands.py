"""What every ``flexrl`` command shares, whoever registers it (the CLI itself, the studies
layer, the web side's ``serve``): the exit codes, the ``--data`` option and the tables."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
"""0 done; 1 a run failed or diverged, or the command could not be done; 2 an invalid
config or command line; 130 stopped by Ctrl-C (resumable)."""


class UsageError(Exception):
    """Invalid command line or config: exit code 2, no traceback (``flexrl_core.cli.main``)."""


def add_data_option(parser: argparse.ArgumentParser) -> None:
    """``--data DIR`` on a subcommand (also accepted before it, on ``flexrl`` itself); the
    CLI resolves it into ``args.data_dir``."""
    parser.add_argument(
        "--data",
        metavar="DIR",
        default=argparse.SUPPRESS,
        help="data folder (default: $FLEXRL_DATA, else ./flexrl-data)",
    )


def print_table(header: tuple[str, ...], rows: Sequence[tuple[str, ...]]) -> None:
    """Columns padded to their widest cell, two spaces apart (``flexrl runs``' table)."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)] if rows else []
    for line in (header, *rows):
        print("  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())
