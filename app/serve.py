"""``flexrl serve``: the web dashboard (FastAPI under uvicorn) with its job manager and
the 3D viewer. ``flexrl_core/cli.py`` registers :func:`add_serve_parser`; this module
imports nothing heavy at import time, so the CLI stays fast and ``flexrl_core`` never
pulls in the web side. ``python -m flexrl_app.serve`` runs the same command alone."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from pathlib import Path
from typing import Any

EPILOG = (
    "Bound to a loopback address (the default) the API is open to this machine only. "
    "Bound to any other address every API call needs a token: $FLEXRL_TOKEN (never "
    "echoed), or a fresh one printed at start (open a printed URL). The 3D viewer has no "
    "login of its own and stays on 127.0.0.1 unless --viewer-host says otherwise; the "
    "dashboard serves it under /viewer on its own address, with its token."
)


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


MAX_GIB = 2.0**20  # a pebibyte: past any machine's memory, and well inside a float


def _gib(text: str) -> int:
    value = float(text)
    if not 0 < value <= MAX_GIB:
        raise argparse.ArgumentTypeError(f"must be > 0 and <= {MAX_GIB:.0f} GiB, got {text}")
    return int(value * 2**30)


def _port(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port in 0..65535, got {value}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    from flexrl_app.settings import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_VIEWER_PORT  # stdlib only
    from flexrl_core.commands import add_data_option  # here: importing flexrl_core loads torch

    p.add_argument("--host", default=DEFAULT_HOST, help=f"address to bind (default {DEFAULT_HOST})")
    p.add_argument("--port", type=_port, default=DEFAULT_PORT, help="dashboard port (default 8000)")
    p.add_argument(
        "--viewer-port",
        type=_port,
        default=DEFAULT_VIEWER_PORT,
        help=f"3D viewer port (default {DEFAULT_VIEWER_PORT}; the next free one if busy)",
    )
    p.add_argument("--viewer-host", default=DEFAULT_HOST, help="3D viewer address")
    p.add_argument("--no-viewer", action="store_true", help="run without the 3D viewer")
    p.add_argument(
        "--max-jobs",
        type=_positive,
        default=None,
        help="training jobs at once, the rest queued (default 1 on CPU, 2 with CUDA)",
    )
    p.add_argument(
        "--memory-budget",
        type=_gib,
        default=None,
        metavar="GIB",
        help="memory the training jobs may use together, in GiB (default: half of what is "
        "available at start); larger runs are refused, others wait in the queue",
    )
    p.add_argument("--torch-threads", type=_positive, default=1, help="torch threads (default 1)")
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="send the studies and searches started from the dashboard to this Ray cluster "
        "(as `flexrl study --ray`; needs `pip install flexrl[ray]`); default: this machine",
    )
    p.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    add_data_option(p)


def add_serve_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``serve`` on the ``flexrl`` command's subparsers."""
    p = subparsers.add_parser(
        "serve",
        help="the web dashboard: launch, watch, compare and inspect runs",
        description="Serve the dashboard and train the runs it launches in background "
        "threads, into the same data folder as `flexrl train`.",
        epilog=EPILOG,
    )
    add_arguments(p)
    p.set_defaults(func=run_serve)
    return p


def _data_dir(args: argparse.Namespace) -> Path:
    if getattr(args, "data_dir", None):  # the CLI resolves it (flexrl_core.cli.COMMAND_GROUP)
        return Path(args.data_dir)
    if getattr(args, "data", None):
        return Path(args.data)
    from flexrl_core.store import default_data_dir

    return default_data_dir()


def run_serve(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C; jobs then stop at an episode boundary, marked interrupted."""
    import uvicorn

    from flexrl_app.main import create_app
    from flexrl_app.settings import make_settings

    # --log-level debug: every logger at DEBUG (the relay's httpx and websockets too)
    level = logging.DEBUG if args.log_level == "debug" else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        settings = make_settings(
            _data_dir(args),
            host=args.host,
            port=args.port,
            viewer_port=None if args.no_viewer else args.viewer_port,
            viewer_host=args.viewer_host,
            max_jobs=args.max_jobs,
            torch_threads=args.torch_threads,
            memory_budget=args.memory_budget,
            ray=args.ray,
        )
    except ValueError as exc:
        print(f"flexrl serve: error: {exc}", file=sys.stderr)
        return 2
    # The port first: a server that cannot listen must not start its lifespan, which takes
    # up the store's queued runs (another server's, on that port) and marks them at exit.
    try:
        sock = listen_socket(settings.host, settings.port)
    except OSError as exc:
        print(
            f"flexrl serve: error: cannot listen on {settings.host}:{settings.port}: "
            f"{exc.strerror or exc} (another server there?); nothing was started",
            file=sys.stderr,
        )
        return 1
    app = create_app(settings)

    class Server(uvicorn.Server):
        async def startup(self, sockets: Any = None) -> None:
            await super().startup(sockets)
            if self.started:
                port = self.servers[0].sockets[0].getsockname()[1] if self.servers else None
                _announce(settings, app, port)

        def handle_exit(self, sig: int, frame: Any) -> None:
            # End live streams now: uvicorn waits for open connections before it runs
            # the lifespan's shutdown, and a stream of a training run would never end.
            closing = getattr(app.state, "closing", None)
            if closing is not None:
                closing.set()
            super().handle_exit(sig, frame)

    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=args.log_level,
        timeout_graceful_shutdown=5,
    )
    # uvicorn re-raises the Ctrl-C it handled once it has shut down (jobs stopped and
    # marked, viewer closed): a normal stop, not an error
    with contextlib.suppress(KeyboardInterrupt):
        Server(config).run(sockets=[sock])
    return 0


def listen_socket(host: str, port: int) -> Any:
    """A socket bound to ``host:port`` for uvicorn to serve on (as uvicorn binds its own);
    ``OSError`` if the address is taken or not this machine's."""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto IPPROTO_TCP, as getaddrinfo gives it: asyncio sets TCP_NODELAY only on sockets
    # that say so, and without it each keep-alive answer waited ~40 ms (Nagle, delayed ACK)
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
        sock.listen(2048)  # bound alone, a second SO_REUSEADDR socket could bind it too
    except OSError:
        sock.close()
        raise
    return sock


WILDCARDS = ("0.0.0.0", "::", "")
"""Binds on every interface: the dashboard is printed at 127.0.0.1 and at each remote name."""


def reachable_hosts() -> list[str]:
    """Names a browser on another machine may use for a server bound to every interface:
    this machine's host name and each non-loopback address of its interfaces (found
    without sending a packet)."""
    import ipaddress
    import socket

    found = [socket.gethostname()]
    with contextlib.suppress(OSError):
        found += [info[4][0] for info in socket.getaddrinfo(found[0], None, socket.AF_INET)]
    found += _interface_addresses()
    hosts: list[str] = []
    for host in found:
        with contextlib.suppress(ValueError):
            if ipaddress.ip_address(host).is_loopback:  # 127.0.1.1: the host name, locally
                continue
        if host and host not in hosts:
            hosts.append(host)
    return hosts


def _interface_addresses() -> list[str]:
    """The IPv4 address of each network interface (Linux; elsewhere none)."""
    import socket
    import struct

    try:
        import fcntl
    except ImportError:  # not on Windows
        return []
    siocgifaddr = 0x8915  # ioctl: an interface's address, in a struct ifreq (bytes 20..24)
    found = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _, name in socket.if_nameindex():
            with contextlib.suppress(OSError):  # an interface without an address
                packed = struct.pack("256s", name.encode()[:15])
                found.append(socket.inet_ntoa(fcntl.ioctl(s.fileno(), siocgifaddr, packed)[20:24]))
    return found


def _announce(settings: Any, app: Any, port: int | None) -> None:
    """Where to open the dashboard: here, and from elsewhere when the bind allows; and the
    token rule. A token from ``$FLEXRL_TOKEN`` is never echoed (its owner has it); a fresh
    one is printed here, the only place it can be learnt."""
    import os
    from dataclasses import replace

    from flexrl_app.settings import TOKEN_ENV

    settings = replace(settings, port=port or settings.port)
    from_env = settings.token is not None and os.environ.get(TOKEN_ENV) == settings.token
    query = f"?token={settings.token}" if settings.token and not from_env else ""
    url = replace(settings, token=None).dashboard_url()  # 127.0.0.1 for a wildcard bind
    if settings.host in WILDCARDS:
        print(f"flexrl dashboard at {url}{query} (this machine)", flush=True)
        for host in reachable_hosts():
            name = f"[{host}]" if ":" in host else host
            print(f"  from elsewhere: http://{name}:{settings.port}/{query}", flush=True)
    else:
        print(f"flexrl dashboard at {url}{query}", flush=True)
    viewer = getattr(app.state, "viewer", None)
    if viewer is not None:
        print(
            f"3D viewer at {viewer.url} (and under /viewer/ on the dashboard's address)", flush=True
        )
    if from_env:
        print(
            f"every API call needs the access token in ${TOKEN_ENV}: open a URL above and "
            "enter it, or add ?token=<it> to the URL once",
            flush=True,
        )
    elif settings.token:
        print(
            "every API call needs the access token (the URLs above carry it; set "
            f"${TOKEN_ENV} to choose your own): {settings.token}",
            flush=True,
        )
    print(
        f"data folder {settings.data_dir.resolve()}; Ctrl-C stops (jobs stay resumable)", flush=True
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="flexrl serve", epilog=EPILOG)
    add_arguments(parser)
    parser.set_defaults(func=run_serve)
    args = parser.parse_args(argv)
    return run_serve(args)


if __name__ == "__main__":
    sys.exit(main())
