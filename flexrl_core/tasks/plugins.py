"""A user's own tasks (issue 38 §2): a Python package registers them through an entry point
in the group ``flexrl.tasks``; after ``pip install`` of that package, ``flexrl tasks``, the
dashboard and every config find them by name.

An entry point names either a module, whose import registers its tasks (``@register``, as
every built-in task does), or a function called with no arguments that registers them::

    [project.entry-points."flexrl.tasks"]
    point2d = "flexrl_example_task"          # a module: importing it registers

A plugin that fails to import is reported by its name and error (:func:`failures`, shown by
``flexrl tasks`` and logged), and the others still load: one broken package does not take
the built-in tasks, or anyone else's, with it. ``examples/flexrl-example-task`` is a worked
example, with an MJCF of its own.
"""

from __future__ import annotations

import logging
from importlib.metadata import entry_points
from typing import NamedTuple

GROUP = "flexrl.tasks"

log = logging.getLogger(__name__)


class PluginFailure(NamedTuple):
    name: str  # the entry point's name
    value: str  # what it points at ("package.module" or "package.module:function")
    error: str  # "ModuleNotFoundError: No module named ..."

    def __str__(self) -> str:
        return f"task plugin {self.name!r} ({self.value}) failed to load: {self.error}"


_FAILURES: list[PluginFailure] = []
_LOADED = False


def load_plugins() -> list[PluginFailure]:
    """Load every ``flexrl.tasks`` entry point once; returns the failures."""
    global _LOADED
    if _LOADED:
        return list(_FAILURES)
    _LOADED = True
    for ep in entry_points(group=GROUP):
        try:
            obj = ep.load()
            if callable(obj) and not isinstance(obj, type):
                obj()  # a register() function; a module registered on import
        except Exception as exc:
            failure = PluginFailure(ep.name, ep.value, f"{type(exc).__name__}: {exc}")
            _FAILURES.append(failure)
            log.warning("%s", failure)
    return list(_FAILURES)


def failures() -> list[PluginFailure]:
    """The plugins that failed to load (after :func:`load_plugins`)."""
    return list(_FAILURES)
