"""What a browser asks the viewer to show: the dashboard's inspected run and checkpoint.

The dashboard embeds the viewer in an iframe whose URL names the websocket to use
(viser's client reads ``?websocket=`` from its own URL and connects there verbatim), and
that websocket URL carries the selection: ``…/viewer/ws?run=ID&checkpoint=TAG&tab=KEY``. A
new session reads the query of its connection's handshake and loads what it names. The
``tab`` key names the dashboard page the iframe belongs to: when the dashboard's selection
changes, the page asks the viewer (``POST /api/viewer/follow``) to show it in that tab's
running session (``FlexViewer.follow_tab``), so the viewer keeps its compare mode,
playback position, ghosts and camera (issue 21.5) instead of a reloaded iframe losing them.
Plain functions; viser only through the server handed in.
"""

from __future__ import annotations

import re
from typing import Any
from urllib.parse import parse_qs, urlsplit

_RUN = re.compile(r"^[A-Za-z0-9_-]{1,64}$")  # as flexrl_app.deps.RUN_ID_PATTERN
_TAG = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")  # as flexrl_app.deps.TAG_PATTERN
_INT = re.compile(r"^[0-9]{1,6}$")
TAB = re.compile(r"^[A-Za-z0-9_-]{1,64}$")  # the key a dashboard page gives its iframe


def parse_follow(path: str) -> dict[str, Any] | None:
    """``{"run_id", "checkpoint", "compare", "experiment", "seed"}`` from a request path
    such as ``/?run=abc&checkpoint=latest``; ``None`` when it names no run. Malformed
    values raise ``ValueError`` naming the parameter (the session shows it)."""
    query = parse_qs(urlsplit(path).query)

    def one(name: str, pattern: re.Pattern[str]) -> str | None:
        values = query.get(name)
        if not values or values[-1] == "":
            return None
        if not pattern.match(values[-1]):
            raise ValueError(f"viewer URL: {name}={values[-1]!r} is not valid")
        return values[-1]

    run = one("run", _RUN)
    if run is None:
        return None
    experiment, seed = one("experiment", _INT), one("seed", _INT)
    return {
        "run_id": run,
        "checkpoint": one("checkpoint", _TAG),
        "compare": one("compare", _TAG),
        "experiment": int(experiment) if experiment is not None else 0,
        "seed": int(seed) if seed is not None else 0,
    }


def parse_tab(path: str) -> str | None:
    """The dashboard tab key in a request path (``?tab=KEY``), ``None`` when absent or
    malformed (a key is only an address for later follows, never shown)."""
    values = parse_qs(urlsplit(path).query).get("tab")
    return values[-1] if values and TAB.match(values[-1]) else None


def handshake_path(server: Any, client_id: int) -> str | None:
    """The path and query of a connected client's websocket handshake.

    viser keeps no public record of it: this reads the connection viser's websocket
    server holds for the client (``websockets``' ``ServerConnection.request``).
    ``tests/test_viewer_clients.py`` pins it, so a viser upgrade that moves it fails
    there, and the viewer then just does not follow (it never fails to start)."""
    try:
        connection = server._websock_server._live_connections[client_id]
        return str(connection.request.path)
    except (AttributeError, KeyError, TypeError):
        return None


def follow_request(server: Any, client_id: int) -> tuple[dict[str, Any] | str | None, str | None]:
    """What the client's URL asks for (a dict), an error to show (a str), or None; and the
    dashboard tab key it carries, if any."""
    path = handshake_path(server, client_id)
    if path is None:
        return None, None
    try:
        return parse_follow(path), parse_tab(path)
    except ValueError as exc:
        return str(exc), parse_tab(path)
