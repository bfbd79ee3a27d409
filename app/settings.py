"""Settings of one dashboard server, decided once at start (``flexrl serve`` flags).

Frozen: routes read them, nothing changes them while the server runs (STYLE: no hidden
global state). The one security rule lives here: bound to a loopback address the API is
open to local clients only; bound to anything else every API call needs a token.
"""

from __future__ import annotations

import ipaddress
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
DEFAULT_VIEWER_PORT = 8080
TOKEN_ENV = "FLEXRL_TOKEN"
_HERE = Path(__file__).resolve().parent
STATIC_DIR = _HERE / "static" if (_HERE / "static").is_dir() else _HERE.parent / "static"
"""The page: ``flexrl_app/static`` installed from a wheel, ``static/`` in a checkout."""
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1", "[::1]")
"""Host headers a loopback-bound server accepts: a page on another site that resolves its
own name to 127.0.0.1 (DNS rebinding) is refused, so it cannot start or delete runs."""


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the server reachable from this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


@dataclass(frozen=True)
class Settings:
    data_dir: Path
    """The run store's folder (shared with the CLI: a run it trains shows here too)."""
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    viewer_port: int | None = DEFAULT_VIEWER_PORT
    """Port of the viser 3D viewer; ``None`` runs no viewer (``/api/viewer`` says null)."""
    viewer_host: str = DEFAULT_HOST
    """The viewer has no authentication of its own, so it stays on loopback unless asked."""
    max_jobs: int = 1
    """Training jobs at once; more are queued. One on CPU: two jobs on two cores halve
    each other's speed and starve the API."""
    memory_budget: int | None = None
    """Bytes the server's training jobs may use together (``flexrl_core.resources``
    estimates each run); ``None``: half the memory available at start."""
    torch_threads: int = 1
    """torch intra-op threads of the server process and its jobs (measured here: two
    OpenMP threads per process on two cores made contended training 30x slower)."""
    ray: str | None = None
    """A Ray cluster's address (``flexrl serve --ray``): the studies and searches this
    server starts train their variants and trials there, as ``flexrl study --ray`` does;
    ``None``: studies in this machine's worker processes, searches on a local Ray."""
    token: str | None = None
    """When set, every ``/api`` call must carry it (``Authorization: Bearer``, or
    ``?token=`` where a browser cannot set headers: EventSource, the first page load)."""
    trusted_hosts: tuple[str, ...] | None = LOOPBACK_NAMES
    """Host headers accepted; ``None`` accepts any (the token protects a public bind)."""
    static_dir: Path = STATIC_DIR
    stream_poll_s: float = 0.25
    """How often a live stream looks for new events in the store."""
    shutdown_timeout_s: float = 60.0
    """How long shutdown waits for jobs to reach an episode boundary."""

    @property
    def auth_required(self) -> bool:
        return self.token is not None

    def dashboard_url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::", "") else self.host
        if ":" in host:
            host = f"[{host}]"
        url = f"http://{host}:{self.port}/"
        return url + (f"?token={self.token}" if self.token else "")


def make_settings(
    data_dir: str | Path,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    viewer_port: int | None = DEFAULT_VIEWER_PORT,
    viewer_host: str = DEFAULT_HOST,
    max_jobs: int | None = None,
    torch_threads: int = 1,
    token: str | None = None,
    memory_budget: int | None = None,
    ray: str | None = None,
) -> Settings:
    """Settings with the security rule applied: a non-loopback bind takes ``token``, else
    ``$FLEXRL_TOKEN``, else a fresh random token (printed at start); a loopback bind needs
    none unless one is given."""
    if max_jobs is None:
        import torch  # only here: `flexrl serve --help` stays fast

        max_jobs = 2 if torch.cuda.is_available() else 1
    if max_jobs < 1:
        raise ValueError(f"max_jobs must be >= 1, got {max_jobs}")
    loopback = is_loopback(host)
    if token is None and not loopback:
        token = os.environ.get(TOKEN_ENV) or secrets.token_urlsafe(24)
    return Settings(
        data_dir=Path(data_dir),
        host=host,
        port=port,
        viewer_port=viewer_port,
        viewer_host=viewer_host,
        max_jobs=max_jobs,
        torch_threads=torch_threads,
        memory_budget=memory_budget,
        ray=ray,
        token=token or None,
        trusted_hosts=LOOPBACK_NAMES if loopback else None,
    )
