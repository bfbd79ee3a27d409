"""The access token kept out of the logs (issue 21.6).

A browser sends the token where it cannot send a header: in the query of the live stream,
the studies tab and the viewer's iframe (``?token=``), and in the viewer's cookie. uvicorn
logs each request's path with its query (``uvicorn.access``), each websocket's
(``uvicorn.error``) and, at DEBUG, a websocket's handshake headers, ``Cookie`` and
``Authorization`` among them. Nothing else is handed the token: the viewer relay passes
none on to viser (``routes/viewer_proxy.py``), so its httpx and websockets clients and
viser's server never see it. While a server runs, :func:`redacting` filters uvicorn's
loggers, and the relay's and viser's for good measure: each record loses the token, in
every form a URL gives it, and whatever follows ``token=`` or ``Bearer`` (a wrong token is
often a near miss of the right one).
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from http.cookies import SimpleCookie
from urllib.parse import quote, quote_plus

MASK = "***"
LOGGERS = (
    "uvicorn.access",  # each request: its path and query
    "uvicorn.error",  # each websocket's path; at DEBUG its handshake's headers; tracebacks
    "uvicorn.asgi",  # at TRACE (not a flexrl serve level): every ASGI scope, headers and all
    "httpx",  # the viewer relay's client: no token is passed to it
    "websockets.client",  # the relay's websocket to viser: no token is passed to it
    "websockets.server",  # viser's own server: it is passed no token
)
_VALUE = r"(?:[^&;\s\"'%,]|%(?!26|2526)[0-9A-Fa-f]{2})+"  # up to the next & (raw or encoded)
_SHAPES = (
    re.compile(r"(?i)(token(?:=|%3D|%253D)\"?)" + _VALUE),  # ?token=…, the cookie, nested URLs
    re.compile(r"(?i)(bearer(?:[ \t]|%20|\+)+)[^\s\"',]+"),  # Authorization: Bearer …
)


def token_forms(token: str) -> list[str]:
    """The token as a log may hold it: raw, URL-encoded once (a query) or twice (the
    websocket URL inside the viewer page's query), quoted as a cookie or in JSON; longest
    first."""
    cookie: SimpleCookie = SimpleCookie()
    cookie["t"] = token
    once = {token, quote(token, safe=""), quote_plus(token)}
    forms = once | {quote(t, safe="") for t in once} | {quote_plus(t) for t in once}
    forms |= {cookie["t"].coded_value.strip('"'), json.dumps(token)[1:-1]}
    return sorted((f for f in forms if f), key=len, reverse=True)


class TokenFilter(logging.Filter):
    """Takes the token out of each record of the logger it is added to: its message, its
    arguments (kept as they are where they are strings: uvicorn's access formatter reads
    them one by one), its traceback and stack."""

    def __init__(self, token: str) -> None:
        super().__init__()
        self.forms = token_forms(token)

    def redact(self, text: str) -> str:
        for form in self.forms:
            text = text.replace(form, MASK)
        for shape in _SHAPES:
            text = shape.sub(lambda m: m.group(1) + MASK, text)
        return text

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = self.redact(record.msg)
        if isinstance(record.args, Mapping):
            record.args = {k: self._arg(v) for k, v in record.args.items()}
        elif record.args:
            record.args = tuple(self._arg(a) for a in record.args)
        try:
            message = record.getMessage()
        except Exception:  # a malformed call: left for the handler to report, as ever
            return True
        if (clean := self.redact(message)) != message:  # an object whose str() holds it
            record.msg, record.args = clean, ()
        if record.exc_info and not record.exc_text:
            text = logging.Formatter().formatException(record.exc_info)
            if (clean := self.redact(text)) != text:
                record.exc_text = clean  # what every formatter prints in its place
        if record.stack_info:
            record.stack_info = self.redact(record.stack_info)
        return True

    def _arg(self, value: object) -> object:
        return self.redact(value) if isinstance(value, str) else value


@contextmanager
def redacting(token: str | None) -> Iterator[None]:
    """Filter :data:`LOGGERS` for ``token`` while the block runs (a server's lifespan);
    nothing to do without a token."""
    if not token:
        yield
        return
    token_filter = TokenFilter(token)
    loggers = [logging.getLogger(name) for name in LOGGERS]
    for logger in loggers:
        logger.addFilter(token_filter)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(token_filter)
