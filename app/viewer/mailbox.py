"""The viewer's one worker and its mailbox: "latest value wins" (DESIGN "Pitfalls").

viser runs GUI callbacks in a 32-thread pool and sliders fire about 20 times a second.
Callbacks only *post* a request; one worker thread owns the MjData, every torch
evaluation and every scene update, and runs the newest request of each kind: a pending
request is replaced (its future cancelled), never queued behind. Between requests the
worker ticks the playback clock. No viser here.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any


class LatestWins:
    """Pending requests by kind; posting a kind replaces (cancels) its pending request."""

    ORDER = ("load", "extend", "playback", "ghosts", "surface", "frame")
    """The order one batch runs in: a load before what follows it."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._pending: dict[str, tuple[Callable[[], Any], Future]] = {}
        self.closed = False

    def post(self, kind: str, fn: Callable[[], Any]) -> Future:
        future: Future = Future()
        with self._cv:
            if self.closed:
                future.set_exception(RuntimeError("the viewer is closed"))
                return future
            old = self._pending.pop(kind, None)
            self._pending[kind] = (fn, future)
            self._cv.notify()
        if old is not None:
            old[1].cancel()  # superseded before it ran
        return future

    def take(self, timeout: float | None) -> list[tuple[Callable[[], Any], Future]]:
        with self._cv:
            if not self._pending and not self.closed:
                self._cv.wait(timeout)
            rank = {k: i for i, k in enumerate(self.ORDER)}
            kinds = sorted(self._pending, key=lambda k: rank.get(k, len(rank)))
            return [self._pending.pop(k) for k in kinds]

    def close(self) -> None:
        with self._cv:
            self.closed = True
            pending, self._pending = list(self._pending.values()), {}
            self._cv.notify_all()
        for _, future in pending:
            future.cancel()


class Worker:
    """The thread that runs what is posted, newest of each kind, and ticks in between.

    ``interval()`` says how long to wait for mail before the next ``tick()`` (``None``:
    only mail wakes it, e.g. while playback is paused); ``on_error`` reports a failure in
    the GUI (a waiting caller gets the exception from its future too)."""

    def __init__(
        self,
        tick: Callable[[], None],
        interval: Callable[[], float | None],
        on_error: Callable[[BaseException], None],
    ) -> None:
        self._tick, self._interval, self._on_error = tick, interval, on_error
        self.mail = LatestWins()
        self._thread = threading.Thread(target=self._run, name="flexrl-viewer", daemon=True)
        self._thread.start()

    def post(self, kind: str, fn: Callable[[], Any]) -> Future:
        return self.mail.post(kind, fn)

    def call(self, kind: str, fn: Callable[[], Any], timeout: float) -> Any:
        """Post and wait for the result (the programmatic API and the tests)."""
        return self.mail.post(kind, fn).result(timeout)

    def close(self, timeout: float = 10.0) -> None:
        self.mail.close()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=timeout)

    def _run(self) -> None:
        while True:
            jobs = self.mail.take(self._interval())
            if self.mail.closed and not jobs:
                return
            for fn, future in jobs:
                if not future.set_running_or_notify_cancel():
                    continue
                try:
                    future.set_result(fn())
                except BaseException as exc:  # reported in the GUI and to a waiting caller
                    future.set_exception(exc)
                    self._on_error(exc)
            try:
                self._tick()
            except Exception as exc:  # never let playback kill the worker
                self._on_error(exc)
