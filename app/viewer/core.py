"""``FlexViewer``: the viser server, one session per browser, and the programmatic API.

The pieces it puts together, one job each:

- ``choices``: what the viewer is handed (run and checkpoint lists, an agent loader, a
  rollout function), the records it shows, and the rollouts all sessions share;
- ``session``: one browser's panel, scene, playback and worker (or the shared view);
- ``mailbox``: a session's worker thread and its "latest value wins" mailbox: GUI
  callbacks only post, the worker owns the MjData, every torch evaluation and every
  scene update;
- ``clock``: the playback clock;
- ``gui``: the control panel's layout;
- ``scene``: the replayed MuJoCo scene with ghosts, and the surface plots;
- ``surfaces``: the Surface panel (sliders, choices, the surfaces drawn);
- ``readout``: the step readout, the status and the surface info as text;
- ``follow``: what a browser asked to be shown (the dashboard's run and checkpoint, from
  the query of its websocket URL).

Agents come from the shared agent cache (``flexrl_app.agents``).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from flexrl_app.agents import AgentCache
from flexrl_app.settings import DEFAULT_HOST
from flexrl_app.settings import DEFAULT_VIEWER_PORT as DEFAULT_PORT
from flexrl_app.viewer.choices import (
    PREVIEW_STEPS,
    ListCheckpoints,
    ListRuns,
    LoadAgent,
    RolloutFn,
    Sources,
    store_sources,
)
from flexrl_app.viewer.follow import follow_request
from flexrl_app.viewer.session import ViewerSession
from flexrl_core.inspection import rollout_for

ROLLOUTS_KEPT = 6  # a compare view needs two; agents are the injected cache's
TABS_KEPT = 64  # dashboard pages whose latest selection is remembered (for reconnects)


class FlexViewer:
    """A viser server showing replays and surfaces of stored agents (see the package doc).

    Injection (STYLE 9, like mjviser's ``Viewer(step_fn=, render_fn=)``): the viewer is
    handed ``list_runs``, ``list_checkpoints``, ``load_agent`` and a ``rollout`` function;
    it never reaches into training or the store. :meth:`from_store` wires the run store.

    ``per_client`` (the default, what ``flexrl serve`` runs): every browser that connects
    gets its own :class:`~flexrl_app.viewer.session.ViewerSession` on viser's per-client
    handles (its own run, checkpoint, playback position and camera; issue 13.5), built in
    ``on_client_connect`` and closed on disconnect; a browser that asks for a run in its
    websocket URL (``?run=&checkpoint=``, see ``follow``) is shown it at once. Without
    ``per_client`` there is one :attr:`shared` view every browser sees, for scripts and
    tests that drive it through its public methods."""

    def __init__(
        self,
        list_runs: ListRuns,
        list_checkpoints: ListCheckpoints,
        load_agent: LoadAgent,
        rollout: RolloutFn = rollout_for,
        *,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        label: str = "flexrl viewer",
        verbose: bool = False,
        per_client: bool = True,
        on_close: Callable[[], None] | None = None,
    ) -> None:
        previews = PREVIEW_STEPS if rollout is rollout_for else None  # it takes steps=
        self.sources = Sources(
            list_runs, list_checkpoints, load_agent, rollout, ROLLOUTS_KEPT, previews
        )
        self.per_client = per_client
        self._on_close = on_close
        self._lock = threading.Lock()
        self._sessions: dict[int, ViewerSession] = {}
        self._tabs: dict[str, int] = {}  # dashboard tab key -> its iframe's client id
        self._wanted: OrderedDict[str, dict[str, Any]] = OrderedDict()  # tab -> last follow
        self._shared: ViewerSession | None = None
        # viser's own default host is 0.0.0.0: always pass one
        self.server = viser.ViserServer(host=host, port=port, label=label, verbose=verbose)
        self.host = host
        self.port = self.server.get_port()  # viser takes the next free port if it is busy
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    @classmethod
    def from_store(
        cls,
        data_dir: str | Path | None,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        agents: AgentCache | None = None,
        **kwargs: Any,
    ) -> FlexViewer:
        """A viewer over the run store in ``data_dir`` (``flexrl_core.store``), its agents
        from ``agents`` (the dashboard's cache, shared with the API) or a cache of its own.

        For ``flexrl serve``: start it on loopback and ``--viewer-port``; the dashboard
        proxies it under ``/viewer`` (``flexrl_app.routes.viewer_proxy``)."""
        from flexrl_core.store import RunStore

        store = RunStore(data_dir)
        cache = agents if agents is not None else AgentCache(store)
        list_runs, list_checkpoints = store_sources(store)
        return cls(
            list_runs, list_checkpoints, cache.get, host=host, port=port, on_close=store.close,
            **kwargs,
        )  # fmt: skip

    # -- serving --------------------------------------------------------------------------
    @property
    def url(self) -> str:
        """Where a browser reaches the viewer (the port actually bound)."""
        host = "localhost" if self.host in ("0.0.0.0", "::", "") else self.host
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}"

    def close(self) -> None:
        with self._lock:
            sessions = [*self._sessions.values(), *([self._shared] if self._shared else [])]
            self._sessions, self._shared = {}, None
        for session in sessions:
            session.close()
        self.server.stop()
        if self._on_close is not None:
            self._on_close()

    def __enter__(self) -> FlexViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- sessions -------------------------------------------------------------------------
    @property
    def shared(self) -> ViewerSession:
        """The shared view on the server's own GUI and scene (every browser sees it): for
        scripts and tests, created on first use. A per-client viewer has none."""
        if not self.per_client:
            with self._lock:
                if self._shared is None:
                    self._shared = ViewerSession(self.server, self.sources)
                return self._shared
        raise RuntimeError("a per-client viewer has no shared view: use viewer.sessions")

    @property
    def sessions(self) -> dict[int, ViewerSession]:
        """The connected browsers' sessions by viser client id (per-client viewers)."""
        with self._lock:
            return dict(self._sessions)

    def wait_for_session(self, count: int = 1, timeout: float = 30.0) -> list[ViewerSession]:
        """Wait until ``count`` browsers are connected; their sessions, oldest first."""
        deadline = time.monotonic() + timeout
        while True:
            sessions = [s for _, s in sorted(self.sessions.items())]
            if len(sessions) >= count:
                return sessions
            if time.monotonic() > deadline:
                raise TimeoutError(f"{len(sessions)} of {count} viewer clients connected")
            time.sleep(0.05)

    def follow_tab(
        self,
        tab: str,
        run_id: str,
        checkpoint: str | None = None,
        experiment: int | None = None,
    ) -> bool:
        """Show ``run_id`` at ``checkpoint`` in the session of the dashboard page ``tab``
        (the key in its iframe's websocket URL), in place: its compare mode, playback
        position, ghosts and camera stay (``ViewerSession.follow(keep=True)``). Whether a
        connected session took it; either way it is remembered, and an iframe of that
        page that (re)connects later is shown it instead of its URL's older selection."""
        wanted = {"run_id": run_id, "checkpoint": checkpoint}
        with self._lock:
            self._wanted[tab] = wanted
            self._wanted.move_to_end(tab)
            while len(self._wanted) > TABS_KEPT:
                self._wanted.popitem(last=False)
            session = self._sessions.get(self._tabs.get(tab, -1))
        if session is None:
            return False
        session.follow(run_id, checkpoint, experiment=experiment, keep=True)
        return True

    def tab_session(self, tab: str) -> ViewerSession | None:
        """The connected session of the dashboard page ``tab``, if any."""
        with self._lock:
            return self._sessions.get(self._tabs.get(tab, -1))

    def _on_connect(self, client: viser.ClientHandle) -> None:
        if not self.per_client:
            self.shared.refresh_runs()  # a new tab sees the run list as it is now
            return
        session = ViewerSession(client, self.sources)
        wanted, tab = follow_request(self.server, client.client_id)
        with self._lock:
            # viser runs this and ``_on_disconnect`` side by side in its thread pool: a
            # client that closed while its session was being built is already gone from
            # viser's clients (viser drops it before it calls ``_on_disconnect``, which
            # then found no session to close). Checked under our lock, so a disconnect
            # after the check finds the session registered.
            gone = client.client_id not in self.server.get_clients()
            if not gone:
                self._sessions[client.client_id] = session
                if tab is not None:
                    self._tabs[tab] = client.client_id
                    newer = self._wanted.get(tab)  # followed in place since the URL was made
                    if newer is not None and isinstance(wanted, dict):
                        wanted = {**wanted, **newer}
        if gone:
            session.close()
            return
        if isinstance(wanted, str):
            session.gui.status.content = f"**Error:** {wanted}"
        elif wanted is not None:
            try:
                session.follow(**wanted)
            except Exception as exc:  # viser's pool would only print it: show it
                session._report_error(exc)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self._sessions.pop(client.client_id, None)
            for tab in [t for t, c in self._tabs.items() if c == client.client_id]:
                del self._tabs[tab]
        if session is not None:
            session.close()


def main(argv: list[str] | None = None) -> None:
    """``python -m flexrl_app.viewer --data DIR``: the viewer alone, for a quick look."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--data", default=None, help="data folder (default $FLEXRL_DATA)")
    parser.add_argument("--host", default=DEFAULT_HOST)
    parser.add_argument("--port", type=int, default=DEFAULT_PORT)
    args = parser.parse_args(argv)
    viewer = FlexViewer.from_store(args.data, host=args.host, port=args.port)
    print(f"flexrl viewer at {viewer.url}")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()


__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "FlexViewer"]
