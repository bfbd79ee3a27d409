"""Curriculum search (issue 22): find the stage schedule that learns fastest on Ray Tune
(ASHA, a budget in experiment-steps), then prove it on held-out seeds against normal and
flexible DDPG with the study engine. ``flexrl search FILE.toml``; see ``spec.py``.

The names below load on first use (PEP 562), so that the CLI, which imports
``search.commands`` for its parser, does not pay for the runner and its report."""

from __future__ import annotations

from importlib import import_module
from typing import Any

_WHERE = {
    "Search": "spec",
    "SearchError": "spec",
    "load_search": "spec",
    "search_from_dict": "spec",
    "SearchOutcome": "runner",
    "SearchRunner": "runner",
    "run_search": "runner",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'flexrl_core.search' has no attribute {name!r}")
    return getattr(import_module(f"flexrl_core.search.{_WHERE[name]}"), name)
