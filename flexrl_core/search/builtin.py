"""The built-in curriculum searches: the TOML files in ``builtin_files/`` (issue 22's two, whose
committed reports are ``docs/beyond/search-*``; ``docs/beyond/search-*.toml`` link here),
installed with the package so that ``flexrl search NAME`` and the dashboard's search form
(issue 41 §6) find them from a wheel too."""

from __future__ import annotations

from importlib import resources
from typing import Any

from flexrl_core.search.spec import Search, SearchError, load_search, search_from_dict


def _folder() -> Any:
    return resources.files("flexrl_core.search").joinpath("builtin_files")


def builtin_searches() -> list[str]:
    """The built-in searches' names (their files' stems), sorted."""
    return sorted(
        f.name.removesuffix(".toml") for f in _folder().iterdir() if f.name.endswith(".toml")
    )


def builtin_search_text(name: str) -> str:
    """A built-in search's TOML text; ``SearchError`` naming the built-ins otherwise."""
    if name not in builtin_searches():
        raise SearchError(
            f"no built-in search {name!r}; the built-in ones: {', '.join(builtin_searches())}"
        )
    text: str = _folder().joinpath(f"{name}.toml").read_text()
    return text


def builtin_catalog() -> list[dict[str, Any]]:
    """Each built-in search's name, title and the scales it defines (for the search form)."""
    import tomllib

    out = []
    for name in builtin_searches():
        search = search_from_dict(tomllib.loads(builtin_search_text(name)), name)
        scales = [*sorted(search.scales), "thesis"]  # "thesis": the presets' own sizes
        out.append({"name": name, "title": search.title, "scales": scales})
    return out


def load_search_or_builtin(given: str) -> Search:
    """``flexrl search``'s argument: a search file, else a built-in search's name."""
    import tomllib
    from pathlib import Path

    if Path(given).exists() or given not in builtin_searches():
        return load_search(given)
    return search_from_dict(tomllib.loads(builtin_search_text(given)), given)


__all__ = [
    "builtin_catalog",
    "builtin_search_text",
    "builtin_searches",
    "load_search_or_builtin",
]
