"""The playback clock: real-time replay at 0.25×-4×, frames in between skipped. Pure (no
viser, no scene): the worker asks it which frame to show next."""

from __future__ import annotations

import time

SPEEDS = {"0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "4×": 4.0}
FPS = 30  # redraw rate while playing; frames in between are skipped, so speed stays real


class PlaybackClock:
    def __init__(self) -> None:
        self.playing = False
        self.speed = 1.0
        self.loop = True
        self._accum = 0.0
        self._last_tick = time.perf_counter()

    def set_speed(self, speed: float) -> None:
        if not 0.25 <= speed <= 4.0:
            raise ValueError(f"speed must be in [0.25, 4], got {speed}")
        self.speed = float(speed)

    def set_playing(self, playing: bool, now: float | None = None) -> None:
        self.playing = playing
        self._accum = 0.0
        self._last_tick = time.perf_counter() if now is None else now

    def interval(self) -> float | None:
        """How long the worker may wait for mail before the next tick."""
        return 1.0 / FPS if self.playing else None

    def advance(self, frame: int, frames: int, dt: float, now: float | None = None) -> int | None:
        """The frame to show after the time passed since the last tick (``dt``: seconds per
        frame), or ``None`` when not a whole frame has passed. At the end it wraps with
        ``loop``, else it stops on the last frame and pauses."""
        now = time.perf_counter() if now is None else now
        self._accum += (now - self._last_tick) * self.speed
        self._last_tick = now
        steps = int(self._accum / dt)
        if steps <= 0:
            return None
        self._accum -= steps * dt
        t = frame + steps
        if t >= frames:
            if self.loop:
                t %= frames
            else:
                t = frames - 1
                self.set_playing(False)
        return t
