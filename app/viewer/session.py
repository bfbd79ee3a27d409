"""One viewer session: what one browser (or the shared, scripted view) sees and does.

A :class:`ViewerSession` owns a control panel, a scene, a playback clock and one worker
thread, all on a *target*: a viser ``ClientHandle`` (one browser tab: its GUI and scene
handles are local to that client, so a second tab has its own run, checkpoint and
playback position; viser's per-client ``client.gui`` / ``client.scene`` API) or the
``ViserServer`` itself (the shared view scripts and tests drive, seen by every browser).
GUI callbacks only post to the worker ("latest value wins", ``mailbox``); the public
methods post the same requests and wait, so tests drive a session without a browser.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from flexrl_app.viewer.choices import CheckpointChoice, Replay, RunChoice, Sources
from flexrl_app.viewer.clock import SPEEDS, PlaybackClock
from flexrl_app.viewer.gui import NONE, build_gui, set_play_button
from flexrl_app.viewer.mailbox import Worker
from flexrl_app.viewer.readout import LoadingSign, error_markdown, readout_html, status_markdown
from flexrl_app.viewer.scene import (
    GHOST_EVERY,
    ReplayScene,
    Target,
    aim_camera,
    display_xml,
    surface_row,
)
from flexrl_app.viewer.surfaces import CRITIC_CHOSEN, CRITIC_POLICY, SurfacePanel
from flexrl_core.evaluation import Rollout
from flexrl_core.inspection import Surface
from flexrl_core.tasks.base import TaskSpec


class ViewerSession:
    """The panel, scene and playback of one client (or of the shared view)."""

    def __init__(self, target: Target, sources: Sources) -> None:
        self.target, self.sources = target, sources
        self.client = target if isinstance(target, viser.ClientHandle) else None
        self._runs: dict[str, RunChoice] = {}
        self._checkpoints: dict[str, CheckpointChoice] = {}  # label -> choice of the run
        # owned by the worker thread:
        self.replays: list[Replay] = []
        self.primary = 0  # index in ``replays`` of the checkpoint chosen (not compared)
        self.replay_scene: ReplayScene | None = None
        self.last_error: str | None = None
        self._camera_key: tuple | None = None
        self._frame = 0
        self._asked_frame = 0
        self.loading = LoadingSign(self.client)  # "loading" over the scene while a load runs
        self.clock = PlaybackClock()
        self.gui = build_gui(target)
        self.panel = SurfacePanel(target, self.gui, self._on_entry_slider)
        self._connect_gui()
        self._mail = Worker(self._tick, self.clock.interval, self._report_error)
        self.refresh_runs()

    @property
    def client_id(self) -> int | None:
        return self.client.client_id if self.client is not None else None

    def close(self) -> None:
        self._mail.close()

    # -- what is shown, for tests and callers ---------------------------------------------
    @property
    def frame(self) -> int:
        return self._frame

    @property
    def playing(self) -> bool:
        return self.clock.playing

    @property
    def plots(self) -> list:
        return self.panel.plots

    @property
    def surfaces(self) -> list[Surface]:
        return self.panel.surfaces

    @property
    def difference(self) -> Surface | None:
        """The difference surface drawn last (later − earlier checkpoint), if any."""
        return self.panel.difference

    @property
    def surface_ms(self) -> float | None:
        return self.panel.ms

    # -- public, synchronous: post to the worker and wait ---------------------------------
    def load(
        self,
        run_id: str,
        experiment: int = 0,
        checkpoint: str | None = None,
        seed: int = 0,
        compare: str | None = None,
        timeout: float = 120.0,
    ) -> list[Replay]:
        """Show ``checkpoint`` (a tag; ``None``: the newest) of ``run_id``, and with
        ``compare`` another checkpoint's rollout from the same start beside it."""
        return self._mail.call(
            "load", lambda: self._do_load(run_id, experiment, checkpoint, seed, compare), timeout
        )

    def follow(
        self,
        run_id: str,
        checkpoint: str | None = None,
        compare: str | None = None,
        experiment: int | None = None,
        seed: int | None = None,
        keep: bool = False,
    ) -> None:
        """Show what the dashboard inspects: choose it in the panel, post its load (not
        waited for; errors go to the status). ``keep`` (the selection moved, issue 21.5):
        in place, keeping compare mode (the same compared checkpoint on the same run, else
        the end of stage 0), experiment and seed (``None``: the shown ones on the same run,
        else 0), ghosts, playback and camera (``_show``)."""
        run = next((r for r in self._runs.values() if r.id == run_id), None)
        if run is None:  # launched since this session listed the runs
            self.refresh_runs()
            run = next((r for r in self._runs.values() if r.id == run_id), None)
        if run is None:
            self.gui.status.content = error_markdown(ValueError(f"no run {run_id!r}"))
            return
        g = self.gui
        shown = self._runs.get(g.run.value)
        same_run = shown is not None and shown.id == run_id and bool(self.replays)
        if keep and g.compare.value and compare is None:
            chosen = self._checkpoints.get(g.compare_with.value)
            compare = chosen.tag if same_run and chosen is not None else "stage-0-end"
        e = experiment if experiment is not None else int(g.experiment.value) * same_run
        s = seed if seed is not None else int(g.seed.value) * same_run
        g.run.value = run.label
        self._on_run_chosen()  # the run's checkpoints as they are now
        tags = {c.tag for c in self._checkpoints.values()}
        if compare is not None and compare not in tags:
            compare = None  # e.g. a one-stage run has no end of stage 0
        if keep and checkpoint not in tags:
            checkpoint = None  # the page's list not refreshed yet for the new run: newest
        g.status.content = f"Loading `{run_id}` (the dashboard's selection) …"
        self.loading.show(f"run {run_id}, {checkpoint or 'the newest checkpoint'}")
        self._post("load", lambda: self._do_load(run_id, e, checkpoint, s, compare))

    def set_frame(self, t: int, timeout: float = 30.0) -> int:
        return self._mail.call("frame", lambda: self._show_frame(t), timeout)

    def play(self) -> None:
        self._mail.call("playback", lambda: self._set_playing(True), 10.0)

    def pause(self) -> None:
        self._mail.call("playback", lambda: self._set_playing(False), 10.0)

    def set_speed(self, speed: float) -> None:
        self.clock.set_speed(speed)

    def set_loop(self, loop: bool) -> None:
        self.clock.loop = bool(loop)
        self.gui.loop.value = self.clock.loop

    def set_ghosts(self, visible: bool, every: int = GHOST_EVERY, timeout: float = 60.0) -> None:
        def run() -> None:
            self.gui.ghosts.value = visible
            self.gui.ghost_every.value = int(every)
            self._apply_ghosts()

        self._mail.call("ghosts", run, timeout)

    def show_surface(
        self,
        kind: str = "actor",
        x: str | None = None,
        y: str | None = None,
        output: str | None = None,
        fixed: dict[str, float] | None = None,
        grid: int | None = None,
        difference: bool | None = None,
        timeout: float = 60.0,
    ) -> list[Surface]:
        """Draw surfaces (one per shown checkpoint) as the GUI would and return them.

        ``output``: for the actor an action name; for the critic ``None`` / "policy" for
        Q(s, π(s)) or "chosen" for Q(s, a) with every action from ``fixed``. ``fixed``:
        values of other state (and action) entries; entries not given keep their slider.
        ``difference``: with two checkpoints shown, also draw later − earlier (its surface
        is then :attr:`difference`)."""

        def run() -> list[Surface]:
            g, spec = self.gui, self._spec()
            if kind not in g.kind.options:
                raise ValueError(f"kind {kind!r}: choose one of {g.kind.options}")
            if spec is None:
                raise RuntimeError("load a run first")
            g.show_surface.value = True
            g.kind.value = kind
            self.panel.sync_options(spec)
            for handle, name, what in ((g.x_entry, x, "x"), (g.y_entry, y, "y")):
                if name is not None and name not in handle.options:
                    raise ValueError(f"{what} {name!r}: choose one of {handle.options}")
            if x is not None:
                g.x_entry.value = x
            if y is not None:
                g.y_entry.value = y
            self.panel.sync_options(spec)  # a y equal to the new x moves on
            if output is not None:
                out = {"policy": CRITIC_POLICY, "chosen": CRITIC_CHOSEN}.get(output, output)
                if out not in g.output.options:
                    raise ValueError(f"output {output!r}: choose one of {g.output.options}")
                g.output.value = out
            if grid is not None:
                g.grid.value = int(grid)
            if difference is not None:
                g.difference.value = bool(difference)
            for name in fixed or {}:
                if name not in g.entry_sliders:
                    raise ValueError(f"fixed: {name!r} is not an entry of the shown task")
            self.panel.set_sliders(fixed or {})  # sliders hold the values: clipped to range
            self.panel.sync_sliders(spec)
            return self._draw_surfaces()

        return self._mail.call("surface", run, timeout)

    def use_frame_state(self, timeout: float = 60.0) -> list[Surface]:
        """Set every slider to the current frame's state (and action), redraw."""

        def run() -> list[Surface]:
            self.panel.set_sliders(self._frame_values())
            return self._draw_surfaces()

        return self._mail.call("surface", run, timeout)

    def refresh_runs(self) -> list[RunChoice]:
        """Re-read the run list into the Run dropdown."""
        runs = list(self.sources.list_runs())
        g = self.gui
        shown = self._runs.get(g.run.value)  # keep the chosen run chosen (its label may
        self._runs = {r.label: r for r in runs}  # change with its status)
        g.run.options = [r.label for r in runs] or [NONE]
        again = next((r for r in runs if shown is not None and r.id == shown.id), None)
        if again is not None:
            g.run.value = again.label
        self._on_run_chosen()
        return runs

    # -- the worker -----------------------------------------------------------------------
    def _post(self, kind: str, fn: Callable[[], Any]) -> None:
        self._mail.post(kind, fn)

    def _report_error(self, exc: BaseException) -> None:
        self.loading.clear()
        self.last_error = f"{type(exc).__name__}: {exc}"
        with contextlib.suppress(Exception):  # the server may be stopping
            self.gui.status.content = error_markdown(exc)

    def _tick(self) -> None:
        """Between requests: the next frame while playing (at real time × speed)."""
        if not self.clock.playing or self.replay_scene is None:
            return
        try:
            dt = self.replays[self.primary].rollout.control_timestep
            t = self.clock.advance(self._frame, self.replay_scene.frames, dt)
            if not self.clock.playing:
                set_play_button(self.gui, False)  # stopped at the end (no loop)
            if t is not None:
                self._show_frame(t)
        except Exception:
            self.clock.set_playing(False)
            raise

    def _set_playing(self, playing: bool) -> None:
        if playing and self.replay_scene is None:
            raise RuntimeError("load a run first")
        frames = self.replay_scene.frames if self.replay_scene else 1
        if playing and not self.clock.loop and self._frame >= frames - 1:
            self._show_frame(0)  # play again from the start
        self.clock.set_playing(playing)
        set_play_button(self.gui, playing)

    # -- loading --------------------------------------------------------------------------
    def _do_load(
        self, run_id: str, experiment: int, tag: str | None, seed: int, compare: str | None
    ) -> list[Replay]:
        choices = list(self.sources.list_checkpoints(run_id))
        if not choices:
            raise ValueError(f"run {run_id} has no checkpoint yet")
        by_tag = {c.tag: c for c in choices}
        if tag is None:
            primary = max(choices, key=lambda c: (c.episode, c.tag == "latest"))
        elif tag in by_tag:
            primary = by_tag[tag]
        else:
            raise ValueError(f"run {run_id} has no checkpoint {tag!r}; it has {', '.join(by_tag)}")
        shown = [primary]
        if compare is not None and compare != primary.tag:
            if compare not in by_tag:
                raise ValueError(f"run {run_id} has no checkpoint {compare!r} to compare with")
            shown.append(by_tag[compare])
        shown.sort(key=lambda c: (c.episode, c.tag == "latest"))  # earlier stage in front
        replays, previews = [], []
        for ck in shown:
            loaded = self.sources.load_agent(run_id, ck.tag)
            agent = loaded.agent
            if not 0 <= experiment < agent.E:
                raise ValueError(f"experiment must be in [0, {agent.E}), got {experiment}")
            with loaded.lock:  # the API may evaluate the same cached agent meanwhile
                rollout = self.sources.preview(run_id, ck, agent, experiment, seed)
                if rollout is None:
                    rollout = self.sources.recorded(run_id, ck, agent, experiment, seed)
                else:
                    previews.append(len(replays))
            replays.append(Replay(run_id, ck, experiment, seed, loaded, rollout))
        self._show(replays, shown.index(primary))
        self._reflect_load(run_id, experiment, primary, seed, compare)
        self.loading.clear()  # the new replay is on screen
        if previews:  # the whole episodes, recorded beside the worker, then swapped in
            n = len(replays[previews[0]].rollout.rewards)
            self.gui.status.content += f"\n\n*Recording the episode: {n} steps shown so far.*"
            threading.Thread(
                target=self._record_whole, args=(replays, previews), daemon=True
            ).start()
        return replays

    def _record_whole(self, replays: list[Replay], previews: list[int]) -> None:
        """Beside the worker: the previews' whole rollouts, then swapped in by the worker."""
        try:
            whole = self.sources.record_whole(replays, previews)
        except Exception as exc:
            self._report_error(exc)
            return
        self._post("extend", lambda: self._extend(replays, whole))

    def _extend(self, replays: list[Replay], whole: dict[int, Rollout]) -> None:
        """The whole rollouts in place of the previews (nothing if another load came)."""
        if self.replays is not replays:
            return
        self.replays = [
            r._replace(rollout=whole[k]) if k in whole else r for k, r in enumerate(replays)
        ]
        g = self.gui
        if self.replay_scene is not None:
            self.replay_scene.replace_rollouts([r.rollout for r in self.replays])
            frames = self.replay_scene.frames
        else:
            frames = len(self.replays[0].rollout.states)
        g.timeline.max = max(1, frames - 1)
        self._apply_ghosts()
        if not self.clock.playing and self._asked_frame > self._frame:
            self._show_frame(min(self._asked_frame, frames - 1))
        g.readout.content = readout_html(self.replays, self.primary, self._frame)
        g.status.content = status_markdown(self.replays, self.primary, bool(self.replay_scene))

    def _show(self, replays: list[Replay], primary: int) -> None:
        """Replace the scene: models, ghosts, surfaces, GUI ranges, camera. The frame shown
        stays (clipped to the new rollout), and playback goes on if it was playing."""
        was_playing = self.clock.playing
        if was_playing:
            self._set_playing(False)
        if self.replay_scene is not None:
            self.replay_scene.remove()
            self.replay_scene = None
        self.panel.remove()
        self.replays, self.primary = replays, primary
        labels = [r.checkpoint.label for r in replays]
        rollouts = [r.rollout for r in replays]
        plots = len(replays) + (1 if len(replays) == 2 else 0)  # and their difference
        if all(display_xml(r) is not None for r in rollouts):
            self.replay_scene = ReplayScene(self.target, rollouts, labels)
            origins = [self.replay_scene.surface_origin(k) for k in range(plots)]
            size = self.replay_scene.surface_size
            lo, hi = self.replay_scene.bounds()
        else:  # no 3D model and no drawing for this task: surfaces only
            size = 1.0
            origins = [surface_row((np.zeros(3), np.zeros(3)), size, k) for k in range(plots)]
            lo, hi = origins[0], origins[0]
        self.panel.place(origins, size, len(replays))
        for o in origins:  # the difference plot's place too: ticking it keeps the view
            lo = np.minimum(lo, o)
            hi = np.maximum(hi, o + np.array([size * 1.3, size, size / 2]))
        self._set_camera(lo, hi, (tuple(r.rollout.task for r in replays), replays[0].run_id))
        self.panel.sync_sliders(replays[0].agent.spec, replays)
        frames = self.replay_scene.frames if self.replay_scene else len(rollouts[0].states)
        g = self.gui
        g.timeline.max = max(1, frames - 1)
        self._asked_frame = self._frame  # back to it once a preview's whole episode is in
        self._frame = min(self._frame, frames - 1)
        g.timeline.disabled = False
        g.play.disabled = self.replay_scene is None
        self._apply_ghosts()
        self._show_frame(self._frame)  # draws the surfaces too when they follow the frame
        if g.show_surface.value and not g.follow_frame.value:
            self._draw_surfaces()
        if was_playing and self.replay_scene is not None:
            self._set_playing(True)
        g.status.content = status_markdown(replays, primary, self.replay_scene is not None)

    def _set_camera(self, lo: np.ndarray, hi: np.ndarray, layout: tuple) -> None:
        """Frame the scene, unless it has the same layout as before: the same run and the
        same number of copies of the same tasks (switching checkpoints, or following the
        dashboard to another checkpoint, keeps the user's camera)."""
        if layout == self._camera_key:
            return
        self._camera_key = layout
        aim_camera(self.target, lo, hi)

    # -- frames ---------------------------------------------------------------------------
    def _show_frame(self, t: int) -> int:
        if not self.replays:
            raise RuntimeError("load a run first")
        if self.replay_scene is not None:
            t = self.replay_scene.set_frame(t)
        else:
            t = int(np.clip(t, 0, len(self.replays[0].rollout.states) - 1))
        self._frame = t
        self.gui.timeline.value = t
        self.gui.readout.content = readout_html(self.replays, self.primary, t)
        if self.plots and self.gui.follow_frame.value:
            self.panel.set_sliders(self._frame_values())
            self._draw_surfaces()
        elif self.panel.surfaces:
            self.panel.mark(self._frame_values())
        return t

    def _apply_ghosts(self) -> None:
        g = self.gui
        if self.replay_scene is not None:
            every = int(g.ghost_every.value)
            self.replay_scene.show_ghosts(g.ghosts.value, every)
            g.ghost_note.content = self.replay_scene.ghost_note(every) if g.ghosts.value else ""

    def _spec(self) -> TaskSpec | None:
        return self.replays[0].agent.spec if self.replays else None

    def _frame_values(self) -> dict[str, float]:
        """The primary replay's state (and action) at the current frame, by name."""
        ro = self.replays[self.primary].rollout
        t = min(self._frame, len(ro.states) - 1)
        values = dict(zip(ro.observation_names, map(float, ro.states[t]), strict=True))
        if t < len(ro.actions):
            values.update(zip(ro.action_names, map(float, ro.actions[t]), strict=True))
        for angle, (cos_name, sin_name) in self.replays[self.primary].agent.spec.angles.items():
            values[angle] = math.atan2(values[sin_name], values[cos_name])  # an axis too
        return values

    def _draw_surfaces(self) -> list[Surface]:
        return self.panel.draw(self.replays, self._frame_values() if self.replays else {})

    # -- GUI callbacks: they only post ----------------------------------------------------
    def _connect_gui(self) -> None:
        g = self.gui

        def user(handler: Callable[[], None]) -> Callable[[viser.GuiEvent], None]:
            # Programmatic assignments (client_id None) come from the worker itself.
            def callback(event: viser.GuiEvent) -> None:
                if event.client_id is not None:
                    handler()

            return callback

        def surface() -> None:
            self._post("surface", self._surface_from_gui)

        g.refresh.on_click(lambda _: self.refresh_runs())
        g.run.on_update(user(self._on_run_chosen))
        g.checkpoint.on_update(user(self._on_checkpoint_chosen))
        g.compare.on_update(user(self._on_compare))
        g.load.on_click(lambda _: self._post_load())
        g.timeline.on_update(user(lambda: self._post("frame", self._frame_from_slider)))
        g.play.on_click(
            lambda _: self._post("playback", lambda: self._set_playing(not self.clock.playing))
        )
        g.speed.on_update(lambda _: self.clock.set_speed(SPEEDS[g.speed.value]))
        g.loop.on_update(lambda _: setattr(self.clock, "loop", bool(g.loop.value)))
        for handle in (g.ghosts, g.ghost_every):
            handle.on_update(user(lambda: self._post("ghosts", self._apply_ghosts)))
        for handle in (
            g.kind,
            g.x_entry,
            g.y_entry,
            g.output,
            g.show_surface,
            g.grid,
            g.difference,
        ):
            handle.on_update(user(surface))
        g.follow_frame.on_update(user(surface))
        g.use_frame.on_click(lambda _: self._post("surface", self._use_frame_from_gui))
        g.zero.on_click(lambda _: self._post("surface", self._zero_from_gui))

    def _on_entry_slider(self, event: viser.GuiEvent) -> None:
        if event.client_id is not None:
            self._post("surface", self._surface_from_gui)

    def _frame_from_slider(self) -> int:
        return self._show_frame(int(self.gui.timeline.value))

    def _surface_from_gui(self) -> list[Surface]:
        spec = self._spec()
        if spec is None:
            return []
        self.panel.sync_options(spec)
        self.panel.sync_sliders(spec)
        return self._draw_surfaces()

    def _use_frame_from_gui(self) -> list[Surface]:
        if not self.replays:
            return []
        self.panel.set_sliders(self._frame_values())
        return self._draw_surfaces()

    def _zero_from_gui(self) -> list[Surface]:
        self.panel.zero()
        return self._draw_surfaces() if self.replays else []

    def _on_run_chosen(self) -> None:
        g = self.gui
        run = self._runs.get(g.run.value)
        if run is None:
            g.checkpoint.options = [NONE]
            g.load.disabled = True
            return
        g.experiment.options = [str(e) for e in range(run.experiments)]
        choices = list(self.sources.list_checkpoints(run.id))
        self._checkpoints = {c.label: c for c in choices}
        labels = [c.label for c in choices] or [NONE]
        g.checkpoint.options = labels
        g.checkpoint.value = labels[-1]  # the newest
        g.compare_with.options = labels
        self._on_checkpoint_chosen()
        g.load.disabled = not choices

    def _on_checkpoint_chosen(self) -> None:
        """Compare by default with the end of stage 0, or with the newest checkpoint."""
        g = self.gui
        chosen = self._checkpoints.get(g.checkpoint.value)
        if chosen is None:
            return
        stage0 = [c for c in self._checkpoints.values() if c.tag == "stage-0-end"]
        other = stage0[0] if stage0 and stage0[0].tag != chosen.tag else None
        if other is None:
            others = [c for c in self._checkpoints.values() if c.tag != chosen.tag]
            other = others[-1] if others else None
        if other is not None:
            g.compare_with.value = other.label

    def _on_compare(self) -> None:
        self.gui.compare_with.disabled = not self.gui.compare.value

    def _post_load(self) -> None:
        g = self.gui
        run = self._runs.get(g.run.value)
        chosen = self._checkpoints.get(g.checkpoint.value)
        if run is None or chosen is None:
            g.status.content = "Choose a run with a checkpoint first."
            return
        other = self._checkpoints.get(g.compare_with.value) if g.compare.value else None
        experiment, seed = int(g.experiment.value), int(g.seed.value)
        g.status.content = f"Loading `{run.id}` …"
        self.loading.show(f"run {run.id}, {chosen.label}")
        compare = other.tag if other is not None else None
        self._post("load", lambda: self._do_load(run.id, experiment, chosen.tag, seed, compare))

    def _reflect_load(
        self,
        run_id: str,
        experiment: int,
        primary: CheckpointChoice,
        seed: int,
        compare: str | None,
    ) -> None:
        """Show in the GUI what a programmatic ``load`` loaded."""
        g = self.gui
        run = next((r for r in self._runs.values() if r.id == run_id), None)
        if run is not None and g.run.value != run.label:
            g.run.value = run.label
            self._on_run_chosen()
        if primary.label in g.checkpoint.options:
            g.checkpoint.value = primary.label
        if str(experiment) in g.experiment.options:
            g.experiment.value = str(experiment)
        g.seed.value = seed
        g.compare.value = compare is not None and len(self.replays) > 1
        g.compare_with.disabled = not g.compare.value
        if compare is not None:
            other = next((c for c in self._checkpoints.values() if c.tag == compare), None)
            if other is not None:
                g.compare_with.value = other.label
