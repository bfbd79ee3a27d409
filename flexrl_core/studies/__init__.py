"""Studies: the thesis's experiments as grids of variants x seeds, with confidence
intervals, verdicts on the thesis's claims and a self-contained report.

The names below load on first use (PEP 562): the CLI builds its parser from
``studies.commands``, and ``flexrl --help`` should not pay for the runner, the statistics
and scipy."""

from __future__ import annotations

from importlib import import_module
from typing import Any

_WHERE = {
    "builtin_studies": "builtin",
    "builtin_study": "builtin",
    "StudyOutcome": "runner",
    "StudyRunner": "runner",
    "run_study": "runner",
    **{
        name: "spec"
        for name in (
            "Claim",
            "Scale",
            "Study",
            "StudyError",
            "Sweep",
            "Variant",
            "expand",
            "load_study",
            "study_from_dict",
        )
    },
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'flexrl_core.studies' has no attribute {name!r}")
    return getattr(import_module(f"flexrl_core.studies.{_WHERE[name]}"), name)
