"""Training progress on a terminal: a rich progress bar, or one line per evaluation where
the stream is not a terminal (logs, CI). Fed with the training loop's events."""

from __future__ import annotations

import math
import sys
import time
from typing import Any, TextIO

from flexrl_core.events import EpisodeEnd, Evaluation, Event, RunEnded, RunStarted, StageSwitch


def fmt_duration(seconds: float | None) -> str:
    """``H:MM:SS``; ``-:--:--`` when unknown (``flexrl train``'s bar, a study's progress)."""
    if seconds is None or not math.isfinite(seconds):
        return "-:--:--"
    s = int(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class ProgressView:
    """Episode, stage, latest evaluation mean ± std and ETA: a rich progress bar on a
    terminal, one line per evaluation otherwise (logs, CI)."""

    def __init__(self, run_id: str, stream: TextIO = sys.stderr) -> None:
        from rich.console import Console

        self.run_id = run_id
        self.console = Console(file=stream, highlight=False, soft_wrap=True)
        self.live = self.console.is_terminal
        self.progress: Any = None
        self.task: Any = None
        self.total = 0
        self.started_at = time.monotonic()
        self.first_episode = 0
        self.done = 0
        self.stage = 0
        self.eval_text = "eval —"

    def on_event(self, event: Event) -> None:
        if isinstance(event, RunStarted):
            self._start(event)
        elif isinstance(event, StageSwitch):
            self.stage = event.stage
            self.say(
                f"stage {event.stage} from episode {event.episode}: replay memory cleared, "
                "warm-up episodes first (thesis §4-2)"
            )
        elif isinstance(event, EpisodeEnd):
            self.done = event.episode + 1
            self.stage = event.stage
            self._update()
        elif isinstance(event, Evaluation):
            mean, std = event.pooled()
            self.eval_text = f"eval {mean:.1f} ± {std:.1f}"
            if not self.live:
                self.say(
                    f"{event.episode + 1}/{self.total} episodes, stage {event.stage}, "
                    f"{self.eval_text} (episode {event.episode + 1}), elapsed "
                    f"{fmt_duration(self._elapsed())}, eta {fmt_duration(self._eta())}"
                )
            self._update()
        elif isinstance(event, RunEnded):
            self.close()

    def _start(self, event: RunStarted) -> None:
        self.total, self.first_episode, self.done = (
            event.episodes,
            event.start_episode,
            event.start_episode,
        )
        self.started_at = time.monotonic()
        where = f" from episode {event.start_episode}" if event.start_episode else ""
        self.say(
            f"run {self.run_id}: {event.experiments} experiment(s), {event.episodes} "
            f"episodes{where}; Ctrl-C stops after the current episode (resumable)"
        )
        if self.live:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.progress = Progress(
                TextColumn("episode"),
                MofNCompleteColumn(),
                BarColumn(),
                TextColumn("stage {task.fields[stage]}"),
                TextColumn("{task.fields[eval]}"),
                TimeElapsedColumn(),
                TextColumn("eta"),
                TimeRemainingColumn(),
                console=self.console,
            )
            self.progress.start()
            self.task = self.progress.add_task(
                "train",
                total=event.episodes,
                completed=event.start_episode,
                stage=0,
                eval=self.eval_text,
            )

    def _update(self) -> None:
        if self.progress is not None:
            self.progress.update(
                self.task, completed=self.done, stage=self.stage, eval=self.eval_text
            )

    def _elapsed(self) -> float:
        return time.monotonic() - self.started_at

    def _eta(self) -> float | None:
        trained = self.done - self.first_episode
        if trained <= 0:
            return None
        return self._elapsed() / trained * (self.total - self.done)

    def say(self, text: str) -> None:
        if self.progress is not None:
            self.progress.console.print(text)
        else:
            self.console.print(text)

    def close(self) -> None:
        if self.progress is not None:
            self.progress.stop()
            self.progress = None
