"""``FlexViewer``: the viser server, what it shows, and the programmatic API.

The pieces it puts together, one job each:

- ``choices``: what the viewer is handed (run and checkpoint lists, an agent loader, a
  rollout function) and the records it shows;
- ``mailbox``: the one worker thread and its "latest value wins" mailbox: GUI callbacks
  only post, the worker owns the MjData, every torch evaluation and every scene update;
- ``clock``: the playback clock;
- ``gui``: the control panel's layout;
- ``scene``: the replayed MuJoCo scene with ghosts, and the surface plots;
- ``surfaces``: the Surface panel (sliders, choices, the surfaces drawn);
- ``readout``: the step readout, the status and the surface info as text.

Agents come from the shared agent cache (``flexrl_app.agents``); rollouts are kept here,
the newest few, since a compare view replays two checkpoints from one start.
"""

from __future__ import annotations

import contextlib
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from flexrl_app.agents import AgentCache
from flexrl_app.settings import DEFAULT_HOST
from flexrl_app.settings import DEFAULT_VIEWER_PORT as DEFAULT_PORT
from flexrl_app.viewer.choices import (
    CheckpointChoice,
    ListCheckpoints,
    ListRuns,
    LoadAgent,
    Replay,
    RolloutFn,
    RunChoice,
    store_sources,
)
from flexrl_app.viewer.clock import SPEEDS, PlaybackClock
from flexrl_app.viewer.gui import NONE, build_gui, set_play_button
from flexrl_app.viewer.mailbox import Worker
from flexrl_app.viewer.readout import error_markdown, readout_html, status_markdown
from flexrl_app.viewer.scene import GHOST_EVERY, ReplayScene, camera_for, display_xml
from flexrl_app.viewer.surfaces import CRITIC_CHOSEN, CRITIC_POLICY, SurfacePanel
from flexrl_core.agents.agent import Agent
from flexrl_core.evaluation import Rollout
from flexrl_core.inspection import Surface, rollout_for
from flexrl_core.tasks.base import TaskSpec

ROLLOUTS_KEPT = 6  # a compare view needs two; agents are the injected cache's


class FlexViewer:
    """A viser server showing replays and surfaces of stored agents (see the package doc).

    Injection (STYLE 9, like mjviser's ``Viewer(step_fn=, render_fn=)``): the viewer is
    handed ``list_runs``, ``list_checkpoints``, ``load_agent`` and a ``rollout`` function;
    it never reaches into training or the store. :meth:`from_store` wires the run store.
    Public methods (``load``, ``set_frame``, ``show_surface``, ...) post the same requests
    as the GUI and wait for them, so tests drive the viewer without a browser."""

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
        on_close: Callable[[], None] | None = None,
    ) -> None:
        self._list_runs, self._list_checkpoints = list_runs, list_checkpoints
        self._load_agent, self._rollout = load_agent, rollout
        self._on_close = on_close
        # viser's own default host is 0.0.0.0: always pass one
        self.server = viser.ViserServer(host=host, port=port, label=label, verbose=verbose)
        self.host = host
        self.port = self.server.get_port()  # viser takes the next free port if it is busy
        self._rollouts: OrderedDict[tuple, Rollout] = OrderedDict()
        self._runs: dict[str, RunChoice] = {}
        self._checkpoints: dict[str, CheckpointChoice] = {}  # label -> choice of the run
        # owned by the worker thread:
        self.replays: list[Replay] = []
        self.primary = 0  # index in ``replays`` of the checkpoint chosen (not compared)
        self.replay_scene: ReplayScene | None = None
        self.last_error: str | None = None
        self._camera_box: np.ndarray | None = None
        self._frame = 0
        self.clock = PlaybackClock()
        self.gui = build_gui(self.server)
        self.panel = SurfacePanel(self.server, self.gui, self._on_entry_slider)
        self._connect_gui()
        self._mail = Worker(self._tick, self.clock.interval, self._report_error)
        self.refresh_runs()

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

        For ``flexrl serve``: start it on the dashboard's host and ``--viewer-port``, and
        report :attr:`url` (the port viser actually bound) for the page to embed."""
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
        self._mail.close()
        self.server.stop()
        if self._on_close is not None:
            self._on_close()

    def __enter__(self) -> FlexViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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
        timeout: float = 60.0,
    ) -> list[Surface]:
        """Draw surfaces (one per shown checkpoint) as the GUI would and return them.

        ``output``: for the actor an action name; for the critic ``None`` / "policy" for
        Q(s, π(s)) or "chosen" for Q(s, a) with every action from ``fixed``. ``fixed``:
        values of other state (and action) entries; entries not given keep their slider."""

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
        runs = list(self._list_runs())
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
    def _recorded(
        self, run_id: str, ck: CheckpointChoice, agent: Agent, e: int, seed: int
    ) -> Rollout:
        key = (run_id, ck.tag, ck.episode, e, seed)
        if key not in self._rollouts:
            self._rollouts[key] = self._rollout(agent, e, seed)
            while len(self._rollouts) > ROLLOUTS_KEPT:
                self._rollouts.popitem(last=False)
        self._rollouts.move_to_end(key)
        return self._rollouts[key]

    def _do_load(
        self, run_id: str, experiment: int, tag: str | None, seed: int, compare: str | None
    ) -> list[Replay]:
        choices = list(self._list_checkpoints(run_id))
        if not choices:
            raise ValueError(f"run {run_id} has no checkpoint yet")
        by_tag = {c.tag: c for c in choices}
        if tag is None:
            primary = max(choices, key=lambda c: c.episode)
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
        replays = []
        for ck in shown:
            loaded = self._load_agent(run_id, ck.tag)
            agent = loaded.agent
            if not 0 <= experiment < agent.E:
                raise ValueError(f"experiment must be in [0, {agent.E}), got {experiment}")
            with loaded.lock:  # the API may evaluate the same cached agent meanwhile
                rollout = self._recorded(run_id, ck, agent, experiment, seed)
            replays.append(Replay(run_id, ck, experiment, seed, loaded, rollout))
        self._show(replays, shown.index(primary))
        self._reflect_load(run_id, experiment, primary, seed, compare)
        return replays

    def _show(self, replays: list[Replay], primary: int) -> None:
        """Replace the scene: models, ghosts, surfaces, GUI ranges, camera."""
        if self.clock.playing:
            self._set_playing(False)
        if self.replay_scene is not None:
            self.replay_scene.remove()
            self.replay_scene = None
        self.panel.remove()
        self.replays, self.primary = replays, primary
        labels = [r.checkpoint.label for r in replays]
        rollouts = [r.rollout for r in replays]
        if all(display_xml(r) is not None for r in rollouts):
            self.replay_scene = ReplayScene(self.server, rollouts, labels)
            origins = [self.replay_scene.surface_origin(k) for k in range(len(replays))]
            size = self.replay_scene.surface_size
            lo, hi = self.replay_scene.bounds()
        else:  # no 3D model and no drawing for this task: surfaces only
            size = 1.0
            origins = [np.array([0.0, 1.3 * k, 0.0]) for k in range(len(replays))]
            lo, hi = np.zeros(3), np.zeros(3)
        self.panel.place(origins, size)
        for o in origins:
            lo = np.minimum(lo, o)
            hi = np.maximum(hi, o + np.array([size, size, size / 2]))
        self._set_camera(lo, hi)
        self.panel.sync_sliders(replays[0].agent.spec, replays)
        frames = self.replay_scene.frames if self.replay_scene else len(rollouts[0].states)
        g = self.gui
        g.timeline.max = max(1, frames - 1)
        self._frame = min(self._frame, frames - 1)
        g.timeline.disabled = False
        g.play.disabled = self.replay_scene is None
        self._apply_ghosts()
        self._show_frame(self._frame)  # draws the surfaces too when they follow the frame
        if g.show_surface.value and not g.follow_frame.value:
            self._draw_surfaces()
        g.status.content = status_markdown(replays, primary, self.replay_scene is not None)

    def _set_camera(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Frame the scene, unless it has the same layout as before (switching checkpoints
        keeps the user's camera)."""
        box = np.concatenate([lo, hi])
        if self._camera_box is not None and np.allclose(box, self._camera_box, atol=1e-6):
            return
        self._camera_box = box
        position, look_at = camera_for(lo, hi)
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at
        for client in self.server.get_clients().values():
            client.camera.position = position
            client.camera.look_at = look_at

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
        if self.replay_scene is not None:
            self.replay_scene.show_ghosts(self.gui.ghosts.value, int(self.gui.ghost_every.value))

    def _spec(self) -> TaskSpec | None:
        return self.replays[0].agent.spec if self.replays else None

    def _frame_values(self) -> dict[str, float]:
        """The primary replay's state (and action) at the current frame, by name."""
        ro = self.replays[self.primary].rollout
        t = min(self._frame, len(ro.states) - 1)
        values = dict(zip(ro.observation_names, map(float, ro.states[t]), strict=True))
        if t < len(ro.actions):
            values.update(zip(ro.action_names, map(float, ro.actions[t]), strict=True))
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
        for handle in (g.kind, g.x_entry, g.y_entry, g.output, g.show_surface, g.grid):
            handle.on_update(user(surface))
        g.follow_frame.on_update(user(surface))
        g.use_frame.on_click(lambda _: self._post("surface", self._use_frame_from_gui))
        g.zero.on_click(lambda _: self._post("surface", self._zero_from_gui))
        self.server.on_client_connect(lambda _: self.refresh_runs())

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
        choices = list(self._list_checkpoints(run.id))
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
