"""``/viewer``: the 3D viewer (viser) through the dashboard's own address and token.

viser serves its page and its websocket on a port of its own, with no login, so it stays
bound to loopback; a browser elsewhere (``flexrl serve --host 0.0.0.0``) reaches it here
instead (issue 13.5b): one address and one token for the dashboard and the viewer.

- ``GET /viewer/…``: viser's page (one self-contained HTML file) and anything else it
  serves, fetched from the loopback viewer by path alone (no query, so no token).
- ``WS /viewer/ws``: the websocket, relayed message by message both ways, with viser's
  version subprotocol passed through. The query (minus the token) goes on to viser, where
  ``flexrl_app.viewer.follow`` reads the run and checkpoint the dashboard asks for.

The token, on a non-loopback bind: ``?token=`` (the iframe's URL carries it, as the live
stream's does), or the cookie the first authorised page load sets (path ``/viewer``,
HttpOnly, SameSite=Strict) for what that page fetches after, or ``Authorization: Bearer``.
No viser here: only HTTP and websockets to the viewer's port.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
from typing import Any
from urllib.parse import urlencode

import httpx
from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.websockets import WebSocketDisconnect, WebSocketState
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from flexrl_app.deps import token_refused

COOKIE = "flexrl_viewer_token"
PREFIX = "/viewer"
log = logging.getLogger("flexrl.viewer_proxy")

router = APIRouter(prefix=PREFIX, include_in_schema=False)


def _given_token(headers: Any, query: Any, cookies: Any) -> str:
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return str(auth[7:].strip())
    return str(query.get("token") or cookies.get(COOKIE) or "")


def _authorised(expected: str | None, given: str) -> bool:
    return expected is None or secrets.compare_digest(given.encode(), expected.encode())


def _upstream(viewer: Any) -> tuple[str, int]:
    """The viewer's own address, as this process reaches it (loopback when it listens on
    every interface)."""
    host = viewer.host if viewer.host not in ("0.0.0.0", "::", "") else "127.0.0.1"
    return (f"[{host}]" if ":" in host else host), viewer.port


@router.get("", include_in_schema=False)
def viewer_root(request: Request) -> RedirectResponse:
    query = request.url.query
    return RedirectResponse(f"{PREFIX}/" + (f"?{query}" if query else ""), status_code=307)


@router.get("/{path:path}")
async def viewer_http(path: str, request: Request) -> Response:
    """viser's page and files, from the loopback viewer."""
    settings = request.app.state.settings
    given = _given_token(request.headers, request.query_params, request.cookies)
    if not _authorised(settings.token, given):
        raise token_refused(given)
    viewer = request.app.state.viewer
    if viewer is None:
        raise HTTPException(status_code=404, detail="the 3D viewer is not running")
    host, port = _upstream(viewer)
    # No query: viser serves files by path and ignores it (its page reads ?websocket= in
    # the browser), and the one the iframe sends holds the token twice, once inside the
    # websocket URL, where dropping ``token`` missed it (issue 21.6: httpx logged it).
    url = f"http://{host}:{port}/{path}"
    try:
        async with httpx.AsyncClient(timeout=30) as client:
            upstream = await client.get(url)
    except httpx.TransportError as exc:
        detail = f"the 3D viewer did not answer: {exc}"
        raise HTTPException(status_code=502, detail=detail) from None
    response = Response(
        content=upstream.content,
        status_code=upstream.status_code,
        media_type=upstream.headers.get("content-type"),
    )
    if settings.token is not None and request.query_params.get("token"):
        response.set_cookie(
            COOKIE, settings.token, path=PREFIX, httponly=True, samesite="strict"
        )  # what the page fetches next carries no query
    return response


@router.websocket("/ws")
async def viewer_ws(websocket: WebSocket) -> None:
    """Relay one browser's viser websocket to the loopback viewer, both ways."""
    settings = websocket.app.state.settings
    given = _given_token(websocket.headers, websocket.query_params, websocket.cookies)
    viewer = websocket.app.state.viewer
    if not _authorised(settings.token, given):
        await websocket.close(code=1008, reason="this server needs its access token")
        return
    if viewer is None:
        await websocket.close(code=1011, reason="the 3D viewer is not running")
        return
    host, port = _upstream(viewer)
    query = [(k, v) for k, v in websocket.query_params.multi_items() if k != "token"]
    url = f"ws://{host}:{port}/" + (f"?{urlencode(query)}" if query else "")
    protocols = list(websocket.scope.get("subprotocols") or [])
    try:
        upstream = await connect(
            url,
            subprotocols=protocols or None,  # type: ignore[arg-type]
            max_size=None,  # scenes and meshes come in large messages
            compression=None,
            open_timeout=10,
        )
    except (OSError, TimeoutError, ConnectionClosed) as exc:
        await websocket.close(code=1011, reason=f"the 3D viewer did not answer: {exc}"[:120])
        return
    await websocket.accept(subprotocol=upstream.subprotocol)

    async def to_viewer() -> None:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))

    async def to_browser() -> None:
        async for data in upstream:
            if isinstance(data, bytes):
                await websocket.send_bytes(data)
            else:
                await websocket.send_text(data)

    tasks = [asyncio.create_task(to_viewer()), asyncio.create_task(to_browser())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in tasks:
            if task.done() and not task.cancelled() and task.exception() is not None:
                exc = task.exception()
                if not isinstance(exc, ConnectionClosed | WebSocketDisconnect | RuntimeError):
                    log.warning("viewer relay stopped: %r", exc)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        if websocket.client_state == WebSocketState.CONNECTED:  # not gone already
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await websocket.close()
