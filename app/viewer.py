"""The 3D viewer: replays of stored policies stage by stage, and actor/critic surfaces.

A viser server on its own port beside the dashboard. Choose a run, an experiment, a
checkpoint ("end of stage 0", "end of stage 1", "latest", ...) and a start seed; the
rollout of that policy plays in a MuJoCo scene (timeline, play/pause, 0.25×-4× speed,
loop), replayed exactly from the recorded ``qpos`` with ``mj_forward``. Beside it:

- *Compare*: a second checkpoint (by default the end of stage 0) from the same start state
  in the same scene, a row behind — the thesis's stage-by-stage policy visualisations
  (Figs. 9-17, 5-5, 6-2, 6-3, 7-2, 7-3) side by side.
- *Snapshots*: semi-transparent ghosts of the model every 10 steps along the rollout (the
  thesis's "snapshots taken every 10 timesteps").
- The step's reward, its components and the action next to the timeline.
- *Surfaces* (thesis §9-1, Figs. 5-1, 5-4): an actor output or the critic's value over two
  chosen entries, every other entry on a slider (0 by default, or the replay frame's
  state), drawn as a height field next to each replayed copy and redrawn as sliders move.
  Switching checkpoints redraws it: watch cart 2's policy come to depend (or not) on
  cart 1's states.

Injection (STYLE 9, like mjviser's ``Viewer(step_fn=, render_fn=)``): the viewer is handed
``list_runs``, ``list_checkpoints``, ``load_agent`` and a ``rollout`` function; it never
reaches into training or the store. :meth:`FlexViewer.from_store` wires the run store.

Threads (DESIGN "Pitfalls"): viser runs GUI callbacks in a 32-thread pool and sliders fire
about 20 times a second. Callbacks only *post* a request; one worker thread owns the MjData,
every torch evaluation and every scene update, and runs the newest request of each kind
("latest value wins": a pending request is replaced, never queued behind). Public methods
(``load``, ``set_frame``, ``show_surface``, ...) post the same requests and wait for them,
so tests drive the viewer without a browser.
"""

from __future__ import annotations

import contextlib
import html
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import viser

from app.viewer_scene import GHOST_EVERY, ReplayScene, SurfacePlot, camera_for, display_xml
from flexrl_core.agents.agent import Agent
from flexrl_core.evaluation import Rollout
from flexrl_core.inspection import (
    POLICY,
    Surface,
    actor_surface,
    critic_surface,
    entry_range,
    q_bounds,
    rollout_for,
)
from flexrl_core.tasks.base import TaskSpec

DEFAULT_HOST = "127.0.0.1"  # viser's own default is 0.0.0.0: always pass a host
DEFAULT_PORT = 8081
SPEEDS = {"0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "4×": 4.0}
FPS = 30  # playback redraw rate; frames in between are skipped, so speed stays real time
CRITIC_POLICY = f"Q(s, {POLICY})"
CRITIC_CHOSEN = "Q(s, a), a from sliders"
_CACHE = 6  # agents and rollouts kept (a compare view needs two of each)
_NONE = "(none)"


# -- what the viewer is given -------------------------------------------------------------
class RunChoice(NamedTuple):
    id: str
    label: str
    experiments: int


class CheckpointChoice(NamedTuple):
    tag: str  # "stage-0-end", "latest", "eval-49", ...
    label: str  # "end of stage 0 (episode 49)"
    stage: int
    episode: int


class Replay(NamedTuple):
    """One loaded checkpoint's rollout, as shown."""

    run_id: str
    checkpoint: CheckpointChoice
    experiment: int
    seed: int
    agent: Agent
    rollout: Rollout


ListRuns = Callable[[], Sequence[RunChoice]]
ListCheckpoints = Callable[[str], Sequence[CheckpointChoice]]
LoadAgent = Callable[[str, str], Agent]
RolloutFn = Callable[[Agent, int, int], Rollout]


def checkpoint_label(tag: str, stage: int, episode: int) -> str:
    """How a checkpoint tag reads in the viewer."""
    if tag.startswith("stage-") and tag.endswith("-end"):
        return f"end of stage {tag[6:-4]} (episode {episode})"
    if tag.startswith("eval-"):
        return f"evaluation at episode {tag[5:]} (stage {stage})"
    if tag == "latest":
        return f"latest (episode {episode}, stage {stage})"
    return f"{tag} (episode {episode})"


def _short(label: str) -> str:
    """'end of stage 0 (episode 49)' -> 'end of stage 0'."""
    return label.split(" (")[0]


# -- latest value wins --------------------------------------------------------------------
class _LatestWins:
    """Pending requests by kind; posting a kind replaces (cancels) its pending request."""

    ORDER = ("load", "playback", "ghosts", "surface", "frame")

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


class _Gui:
    """The viewer's GUI handles, kept for tests and for the worker to read."""

    def __init__(self) -> None:
        self.entry_sliders: dict[str, viser.GuiSliderHandle] = {}
        self.entries_folder: viser.GuiFolderHandle | None = None
        self.entries_spec: str | None = None

    def __getattr__(self, name: str) -> Any:  # clearer than AttributeError on a typo
        raise AttributeError(f"the viewer has no GUI handle {name!r}")


# -- the viewer ---------------------------------------------------------------------------
class FlexViewer:
    """A viser server showing replays and surfaces of stored agents (see module doc)."""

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
        self.server = viser.ViserServer(host=host, port=port, label=label, verbose=verbose)
        self.host = host
        self.port = self.server.get_port()  # viser takes the next free port if it is busy
        self._agents: OrderedDict[tuple, Agent] = OrderedDict()
        self._rollouts: OrderedDict[tuple, Rollout] = OrderedDict()
        self._runs: dict[str, RunChoice] = {}
        self._checkpoints: dict[str, CheckpointChoice] = {}  # label -> choice of the run
        # owned by the worker thread:
        self.replays: list[Replay] = []
        self.primary = 0  # index in ``replays`` of the checkpoint chosen (not compared)
        self.replay_scene: ReplayScene | None = None
        self.plots: list[SurfacePlot] = []
        self.surfaces: list[Surface] = []
        self.surface_ms: float | None = None
        self.last_error: str | None = None
        self._camera_box: np.ndarray | None = None
        self._frame = 0
        self._playing = False
        self._speed = 1.0
        self._loop = True
        self._accum = 0.0
        self._last_tick = time.perf_counter()
        self.gui = _Gui()
        self._build_gui()
        self._mail = _LatestWins()
        self._worker = threading.Thread(target=self._work, name="flexrl-viewer", daemon=True)
        self._worker.start()
        self.refresh_runs()

    @classmethod
    def from_store(
        cls,
        data_dir: str | Path | None,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        **kwargs: Any,
    ) -> FlexViewer:
        """A viewer over the run store in ``data_dir`` (``flexrl_core.store``).

        For ``flexrl serve``: start it on the dashboard's host and ``--viewer-port``, and
        report :attr:`url` (the port viser actually bound) for the page to embed."""
        from flexrl_core.runs import load_agent
        from flexrl_core.store import RunStore

        store = RunStore(data_dir)

        def list_runs() -> list[RunChoice]:
            return [
                RunChoice(r.id, f"{r.id} · {r.name} ({r.task}, {r.status})", r.experiments)
                for r in store.list_runs()
            ]

        def list_checkpoints(run_id: str) -> list[CheckpointChoice]:
            records = sorted(
                store.checkpoints(run_id), key=lambda c: (c.episode, c.tag == "latest", c.tag)
            )
            return [
                CheckpointChoice(
                    c.tag, checkpoint_label(c.tag, c.stage, c.episode), c.stage, c.episode
                )
                for c in records
            ]

        def agent(run_id: str, tag: str) -> Agent:
            # CPU: a 41 x 41 surface is small, and a GPU may be busy training
            return load_agent(store.data_dir, run_id, tag, device="cpu")

        return cls(
            list_runs,
            list_checkpoints,
            agent,
            host=host,
            port=port,
            on_close=store.close,
            **kwargs,
        )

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
        if self._worker.is_alive() and threading.current_thread() is not self._worker:
            self._worker.join(timeout=10)
        self.server.stop()
        if self._on_close is not None:
            self._on_close()

    def __enter__(self) -> FlexViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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
        return self._wait(
            "load", lambda: self._do_load(run_id, experiment, checkpoint, seed, compare), timeout
        )

    def set_frame(self, t: int, timeout: float = 30.0) -> int:
        return self._wait("frame", lambda: self._show_frame(t), timeout)

    @property
    def frame(self) -> int:
        return self._frame

    @property
    def playing(self) -> bool:
        return self._playing

    def play(self) -> None:
        self._wait("playback", lambda: self._set_playing(True), 10.0)

    def pause(self) -> None:
        self._wait("playback", lambda: self._set_playing(False), 10.0)

    def set_speed(self, speed: float) -> None:
        if not 0.25 <= speed <= 4.0:
            raise ValueError(f"speed must be in [0.25, 4], got {speed}")
        self._speed = float(speed)

    def set_loop(self, loop: bool) -> None:
        self._loop = bool(loop)
        self.gui.loop.value = self._loop

    def set_ghosts(self, visible: bool, every: int = GHOST_EVERY, timeout: float = 60.0) -> None:
        def run() -> None:
            self.gui.ghosts.value = visible
            self.gui.ghost_every.value = int(every)
            self._apply_ghosts()

        self._wait("ghosts", run, timeout)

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
            g = self.gui
            if kind not in g.kind.options:
                raise ValueError(f"kind {kind!r}: choose one of {g.kind.options}")
            g.show_surface.value = True
            g.kind.value = kind
            self._sync_surface_options()
            for handle, name, what in ((g.x_entry, x, "x"), (g.y_entry, y, "y")):
                if name is not None and name not in handle.options:
                    raise ValueError(f"{what} {name!r}: choose one of {handle.options}")
            if x is not None:
                g.x_entry.value = x
            if y is not None:
                g.y_entry.value = y
            self._sync_surface_options()  # a y equal to the new x moves on
            if output is not None:
                out = {"policy": CRITIC_POLICY, "chosen": CRITIC_CHOSEN}.get(output, output)
                if out not in g.output.options:
                    raise ValueError(f"output {output!r}: choose one of {g.output.options}")
                g.output.value = out
            if grid is not None:
                g.grid.value = int(grid)
            for name, value in (fixed or {}).items():
                if name not in g.entry_sliders:
                    raise ValueError(f"fixed: {name!r} is not an entry of the shown task")
                slider = g.entry_sliders[name]  # sliders hold the values: clipped to range
                slider.value = float(np.clip(float(value), slider.min, slider.max))
            self._sync_entry_sliders()
            return self._draw_surfaces()

        return self._wait("surface", run, timeout)

    def use_frame_state(self, timeout: float = 60.0) -> list[Surface]:
        """Set every slider to the current frame's state (and action), redraw."""

        def run() -> list[Surface]:
            self._sliders_to_frame()
            return self._draw_surfaces()

        return self._wait("surface", run, timeout)

    def refresh_runs(self) -> list[RunChoice]:
        """Re-read the run list into the Run dropdown."""
        runs = list(self._list_runs())
        g = self.gui
        shown = self._runs.get(g.run.value)  # keep the chosen run chosen (its label may
        self._runs = {r.label: r for r in runs}  # change with its status)
        g.run.options = [r.label for r in runs] or [_NONE]
        again = next((r for r in runs if shown is not None and r.id == shown.id), None)
        if again is not None:
            g.run.value = again.label
        self._on_run_chosen()
        return runs

    # -- the worker -----------------------------------------------------------------------
    def _wait(self, kind: str, fn: Callable[[], Any], timeout: float) -> Any:
        return self._mail.post(kind, fn).result(timeout)

    def _post(self, kind: str, fn: Callable[[], Any]) -> None:
        self._mail.post(kind, fn)

    def _work(self) -> None:
        while True:
            jobs = self._mail.take(1.0 / FPS if self._playing else None)
            if self._mail.closed and not jobs:
                return
            for fn, future in jobs:
                if not future.set_running_or_notify_cancel():
                    continue
                try:
                    future.set_result(fn())
                except BaseException as exc:  # reported in the GUI and to a waiting caller
                    future.set_exception(exc)
                    self._report_error(exc)
            if self._playing and self.replay_scene is not None:
                try:
                    self._advance()
                except Exception as exc:  # never let playback kill the worker
                    self._playing = False
                    self._report_error(exc)

    def _report_error(self, exc: BaseException) -> None:
        self.last_error = f"{type(exc).__name__}: {exc}"
        with contextlib.suppress(Exception):  # the server may be stopping
            self.gui.status.content = f"**Error:** {html.escape(str(exc))}"

    def _advance(self) -> None:
        now = time.perf_counter()
        self._accum += (now - self._last_tick) * self._speed
        self._last_tick = now
        dt = self.replays[self.primary].rollout.control_timestep
        steps = int(self._accum / dt)
        if steps <= 0:
            return
        self._accum -= steps * dt
        frames = self.replay_scene.frames if self.replay_scene else 1
        t = self._frame + steps
        if t >= frames:
            if self._loop:
                t %= frames
            else:
                t = frames - 1
                self._set_playing(False)
        self._show_frame(t)

    def _set_playing(self, playing: bool) -> None:
        if playing and self.replay_scene is None:
            raise RuntimeError("load a run first")
        if playing and not self._loop and self._frame >= self.replay_scene.frames - 1:
            self._show_frame(0)  # play again from the start
        self._playing = playing
        self._accum, self._last_tick = 0.0, time.perf_counter()
        self.gui.play.label = "Pause" if playing else "Play"
        self.gui.play.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    # -- loading --------------------------------------------------------------------------
    def _agent(self, run_id: str, ck: CheckpointChoice) -> Agent:
        key = (run_id, ck.tag, ck.episode)
        if key not in self._agents:
            self._agents[key] = self._load_agent(run_id, ck.tag)
            while len(self._agents) > _CACHE:
                self._agents.popitem(last=False)
        self._agents.move_to_end(key)
        return self._agents[key]

    def _recorded(
        self, run_id: str, ck: CheckpointChoice, agent: Agent, e: int, seed: int
    ) -> Rollout:
        key = (run_id, ck.tag, ck.episode, e, seed)
        if key not in self._rollouts:
            self._rollouts[key] = self._rollout(agent, e, seed)
            while len(self._rollouts) > _CACHE:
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
            agent = self._agent(run_id, ck)
            if not 0 <= experiment < agent.E:
                raise ValueError(f"experiment must be in [0, {agent.E}), got {experiment}")
            rollout = self._recorded(run_id, ck, agent, experiment, seed)
            replays.append(Replay(run_id, ck, experiment, seed, agent, rollout))
        self._show(replays, shown.index(primary))
        self._reflect_load(run_id, experiment, primary, seed, compare)
        return replays

    def _show(self, replays: list[Replay], primary: int) -> None:
        """Replace the scene: models, ghosts, surfaces, GUI ranges, camera."""
        if self._playing:
            self._set_playing(False)
        if self.replay_scene is not None:
            self.replay_scene.remove()
            self.replay_scene = None
        for plot in self.plots:
            plot.remove()
        self.plots, self.surfaces = [], []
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
        self.plots = [
            SurfacePlot(self.server, f"/surfaces/{k}", o, size) for k, o in enumerate(origins)
        ]
        for o in origins:
            lo = np.minimum(lo, o)
            hi = np.maximum(hi, o + np.array([size, size, size / 2]))
        self._set_camera(lo, hi)
        spec = replays[0].agent.spec
        self._sync_entry_sliders(rebuild_for=spec)
        frames = self.replay_scene.frames if self.replay_scene else len(rollouts[0].states)
        g = self.gui
        g.timeline.max = max(1, frames - 1)
        self._frame = min(self._frame, frames - 1)
        g.timeline.disabled = False
        g.play.disabled = self.replay_scene is None
        self._apply_ghosts()
        for plot in self.plots:
            plot.frame.visible = g.show_surface.value
        self._show_frame(self._frame)  # draws the surfaces too when they follow the frame
        if g.show_surface.value and not g.follow_frame.value:
            self._draw_surfaces()
        self._status()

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

    def _status(self) -> None:
        lines = []
        for r in self.replays:
            ret = float(r.rollout.rewards.sum())
            lines.append(
                f"- **{html.escape(r.checkpoint.label)}**: return {ret:.1f} over "
                f"{len(r.rollout.rewards)} steps"
            )
        r0 = self.replays[self.primary]
        head = f"Run `{r0.run_id}`, experiment {r0.experiment}, seed {r0.seed}"
        if self.replay_scene is None:
            head += f" (no 3D drawing for task {r0.rollout.task})"
        self.gui.status.content = head + "\n\n" + "\n".join(lines)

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
        self._readout(t)
        if self.plots and self.gui.follow_frame.value:
            self._sliders_to_frame()
            self._draw_surfaces()
        else:
            self._mark_plots()
        return t

    def _readout(self, t: int) -> None:
        r0 = self.replays[self.primary].rollout
        dt = r0.control_timestep
        head = f"<b>step {t}</b> / {len(r0.rewards)} &nbsp; ({t * dt:.2f} s)"
        cols = "".join(f"<th>{html.escape(_short(r.checkpoint.label))}</th>" for r in self.replays)
        rows: list[tuple[str, list[str]]] = [("reward", []), ("return so far", [])]
        rows += [(f"· {c}", []) for c in r0.reward_components]
        rows += [(a, []) for a in r0.action_names]
        for r in self.replays:
            ro = r.rollout
            if t < len(ro.rewards):
                vals = [f"{ro.rewards[t]:.3f}", f"{ro.rewards[: t + 1].sum():.2f}"]
                vals += [f"{v:.3f}" for v in ro.components[t]]
                vals += [f"{v:+.3f}" for v in ro.actions[t]]
            else:  # the final state has no step after it
                vals = ["—", f"{ro.rewards.sum():.2f}"] + ["—"] * (
                    len(ro.reward_components) + len(ro.action_names)
                )
            for row, v in zip(rows, vals, strict=True):
                row[1].append(v)
        body = "".join(
            f"<tr><td>{html.escape(name)}</td>" + "".join(f"<td>{v}</td>" for v in vals) + "</tr>"
            for name, vals in rows
        )
        self.gui.readout.content = (
            f'<div style="font-size:0.85em;padding:0 0.5em">{head}'
            f'<table style="width:100%;font-variant-numeric:tabular-nums">'
            f"<tr><th></th>{cols}</tr>{body}</table></div>"
        )

    def _apply_ghosts(self) -> None:
        if self.replay_scene is not None:
            self.replay_scene.show_ghosts(self.gui.ghosts.value, int(self.gui.ghost_every.value))

    # -- surfaces -------------------------------------------------------------------------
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

    def _sliders_to_frame(self) -> None:
        for name, value in self._frame_values().items():
            slider = self.gui.entry_sliders.get(name)
            if slider is not None:
                slider.value = float(np.clip(value, slider.min, slider.max))

    def _ranges(self, spec: TaskSpec) -> dict[str, tuple[float, float]]:
        states = np.concatenate([r.rollout.states for r in self.replays])
        return {n: entry_range(spec, n, states) for n in spec.entry_names()}

    def _sync_surface_options(self) -> None:
        """Axis and output choices for the chosen kind and task."""
        spec, g = self._spec(), self.gui
        if spec is None:
            return
        critic = g.kind.value == "critic"
        axes = list(spec.observation_names) + (list(spec.action_names) if critic else [])
        x, y = g.x_entry.value, g.y_entry.value
        g.x_entry.options = axes
        g.y_entry.options = axes
        g.x_entry.value = x if x in axes else axes[0]
        if y not in axes or y == g.x_entry.value:
            g.y_entry.value = next(n for n in axes if n != g.x_entry.value)
        outputs = [CRITIC_POLICY, CRITIC_CHOSEN] if critic else list(spec.action_names)
        out = g.output.value
        g.output.options = outputs
        g.output.value = out if out in outputs else outputs[0]

    def _sync_entry_sliders(self, rebuild_for: TaskSpec | None = None) -> None:
        """One slider per entry (rebuilt when the task changes, ranges from the shown
        rollouts); the axis entries and unused actions are disabled."""
        g = self.gui
        spec = rebuild_for or self._spec()
        if spec is None:
            return
        if rebuild_for is not None:
            ranges = self._ranges(spec)
            if g.entries_spec != spec.name:
                if g.entries_folder is not None:
                    g.entries_folder.remove()
                g.entry_sliders = {}
                with g.surface_folder:
                    g.entries_folder = self.server.gui.add_folder(
                        "Other entries", order=g.entries_order
                    )
                    with g.entries_folder:
                        for name in spec.entry_names():
                            lo, hi = ranges[name]
                            slider = self.server.gui.add_slider(
                                name,
                                min=lo,
                                max=hi,
                                step=(hi - lo) / 200,
                                initial_value=float(np.clip(0.0, lo, hi)),
                            )
                            slider.on_update(self._on_entry_slider)
                            g.entry_sliders[name] = slider
                g.entries_spec = spec.name
            else:
                for name, slider in g.entry_sliders.items():
                    lo, hi = ranges[name]
                    slider.min, slider.max, slider.step = lo, hi, (hi - lo) / 200
                    slider.value = float(np.clip(slider.value, lo, hi))
            self._sync_surface_options()
        axes = {g.x_entry.value, g.y_entry.value}
        chosen = g.kind.value == "critic" and g.output.value == CRITIC_CHOSEN
        for name, slider in g.entry_sliders.items():
            is_action = name in spec.action_names
            slider.disabled = name in axes or (is_action and not chosen)

    def _draw_surfaces(self) -> list[Surface]:
        """Compute the GUI's surface for every shown checkpoint and draw it."""
        g = self.gui
        if not self.replays or not self.plots:
            raise RuntimeError("load a run first")
        if not g.show_surface.value:
            for plot in self.plots:
                plot.frame.visible = False
            return []
        spec = self._spec()
        assert spec is not None
        start = time.perf_counter()
        ranges = self._ranges(spec)
        x, y = g.x_entry.value, g.y_entry.value
        values = {n: float(s.value) for n, s in g.entry_sliders.items()}
        states = {n: values[n] for n in spec.observation_names}
        grid = int(g.grid.value)
        surfaces = []
        for r in self.replays:
            common = dict(grid=grid, x_range=ranges[x], y_range=ranges[y])
            if g.kind.value == "actor":
                s = actor_surface(r.agent, r.experiment, x, y, g.output.value, states, **common)
            else:
                held = None
                if g.output.value == CRITIC_CHOSEN:
                    held = [a for a in spec.action_names if a not in (x, y)]
                acts = {a: values[a] for a in held or ()}
                s = critic_surface(
                    r.agent, r.experiment, x, y, held or None, states, acts or None, **common
                )
            surfaces.append(s)
        if g.kind.value == "actor":
            z_range = ranges[g.output.value]  # the action's bounds: checkpoints compare
        else:  # one scale for every shown checkpoint
            lo = min(float(s.z.min()) for s in surfaces)
            hi = max(float(s.z.max()) for s in surfaces)
            z_range = (lo, hi) if hi - lo > 1e-9 else (lo - 0.5, hi + 0.5)
        for plot, s, r in zip(self.plots, surfaces, self.replays, strict=True):
            title = f"{_short(r.checkpoint.label)} · {s.kind} · experiment {s.experiment}"
            plot.draw(s, z_range, title)
            plot.frame.visible = True
        self.surfaces = surfaces
        self._mark_plots()
        self.surface_ms = (time.perf_counter() - start) * 1e3
        self._surface_info(surfaces, z_range)
        return surfaces

    def _mark_plots(self) -> None:
        if not self.plots or not self.surfaces:
            return
        values = self._frame_values()
        for plot in self.plots:
            s = plot.surface
            if s is None:
                continue
            plot.mark(values.get(s.x_name), values.get(s.y_name))

    def _surface_info(self, surfaces: list[Surface], z_range: tuple[float, float]) -> None:
        lines = [f"z from {z_range[0]:.3g} to {z_range[1]:.3g}"]
        if surfaces[0].kind == "critic":
            lo, hi = q_bounds(self.replays[0].agent)
            lines.append(f"a stable critic stays in [{lo:.3g}, {hi:.3g}] (r / (1 − γ), §9-1)")
        for s, r in zip(surfaces, self.replays, strict=True):
            if s.unobserved:
                lines.append(
                    f"{_short(r.checkpoint.label)}: {', '.join(s.unobserved)} not "
                    f"observed in stage {s.stage} (flat)"
                )
        lines.append(f"redrawn in {self.surface_ms:.0f} ms")
        self.gui.surface_info.content = "  \n".join(html.escape(x) for x in lines)

    # -- GUI ------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui, g = self.server.gui, self.gui
        gui.configure_theme(control_width="large", show_share_button=False)  # offline: no share
        panel = gui.main_panel  # beside the scene, not over it
        panel.dock_right()
        panel.set_width(400)
        with gui.add_folder("Run") as g.run_folder:
            g.run = gui.add_dropdown("Run", options=[_NONE])
            g.refresh = gui.add_button("Refresh runs", icon=viser.Icon.REFRESH)
            g.experiment = gui.add_dropdown("Experiment", options=["0"])
            g.checkpoint = gui.add_dropdown("Checkpoint", options=[_NONE])
            g.seed = gui.add_number("Start seed", initial_value=0, min=0, step=1)
            g.compare = gui.add_checkbox(
                "Compare stages",
                initial_value=False,
                hint="Replay a second checkpoint from the same start state, a row behind",
            )
            g.compare_with = gui.add_dropdown("Compare with", options=[_NONE], disabled=True)
            g.load = gui.add_button("Load", icon=viser.Icon.PLAYER_PLAY, color="green")
            g.status = gui.add_markdown("Choose a run and press **Load**.")
        with gui.add_folder("Playback") as g.playback_folder:
            g.timeline = gui.add_slider(
                "Step", min=0, max=1, step=1, initial_value=0, disabled=True
            )
            g.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            g.speed = gui.add_dropdown("Speed", options=list(SPEEDS), initial_value="1×")
            g.loop = gui.add_checkbox("Loop", initial_value=True)
            g.ghosts = gui.add_checkbox(
                "Snapshots (ghosts)",
                initial_value=False,
                hint="Semi-transparent copies every few steps (thesis Figs. 9-17)",
            )
            g.ghost_every = gui.add_number(
                "Snapshot every", initial_value=GHOST_EVERY, min=1, max=1000, step=1
            )
            g.readout = gui.add_html("")
        with gui.add_folder("Surface") as g.surface_folder:
            g.show_surface = gui.add_checkbox("Show surface", initial_value=True)
            g.kind = gui.add_dropdown("Kind", options=["actor", "critic"])
            g.x_entry = gui.add_dropdown("x entry", options=[_NONE])
            g.y_entry = gui.add_dropdown("y entry", options=[_NONE, " "], initial_value=" ")
            g.output = gui.add_dropdown("Output", options=[_NONE])
            g.grid = gui.add_slider("Grid", min=5, max=101, step=2, initial_value=41)
            g.follow_frame = gui.add_checkbox(
                "Follow replay frame",
                initial_value=False,
                hint="Other entries track the replayed state as it plays",
            )
            g.use_frame = gui.add_button("Use current frame's state")
            g.zero = gui.add_button("Set other entries to 0")
            g.surface_info = gui.add_markdown("")
            g.entries_order = g.surface_info.order + 1.0
        self._connect_gui()

    def _connect_gui(self) -> None:
        g = self.gui

        def user(handler: Callable[[], None]) -> Callable[[viser.GuiEvent], None]:
            # Programmatic assignments (client_id None) come from the worker itself.
            def callback(event: viser.GuiEvent) -> None:
                if event.client_id is not None:
                    handler()

            return callback

        g.refresh.on_click(lambda _: self.refresh_runs())
        g.run.on_update(user(self._on_run_chosen))
        g.checkpoint.on_update(user(self._on_checkpoint_chosen))
        g.compare.on_update(user(self._on_compare))
        g.load.on_click(lambda _: self._post_load())
        g.timeline.on_update(user(lambda: self._post("frame", self._frame_from_slider)))
        g.play.on_click(
            lambda _: self._post("playback", lambda: self._set_playing(not self._playing))
        )
        g.speed.on_update(lambda _: setattr(self, "_speed", SPEEDS[g.speed.value]))
        g.loop.on_update(lambda _: setattr(self, "_loop", bool(g.loop.value)))
        for handle in (g.ghosts, g.ghost_every):
            handle.on_update(user(lambda: self._post("ghosts", self._apply_ghosts)))
        for handle in (g.kind, g.x_entry, g.y_entry, g.output):
            handle.on_update(user(lambda: self._post("surface", self._surface_from_gui)))
        for handle in (g.show_surface, g.grid, g.follow_frame):
            handle.on_update(user(lambda: self._post("surface", self._surface_from_gui)))
        g.use_frame.on_click(lambda _: self._post("surface", self._use_frame_from_gui))
        g.zero.on_click(lambda _: self._post("surface", self._zero_from_gui))
        self.server.on_client_connect(lambda _: self.refresh_runs())

    def _on_entry_slider(self, event: viser.GuiEvent) -> None:
        if event.client_id is not None:
            self._post("surface", self._surface_from_gui)

    def _frame_from_slider(self) -> int:
        return self._show_frame(int(self.gui.timeline.value))

    def _surface_from_gui(self) -> list[Surface]:
        if not self.replays:
            return []
        self._sync_surface_options()
        self._sync_entry_sliders()
        return self._draw_surfaces()

    def _use_frame_from_gui(self) -> list[Surface]:
        if not self.replays:
            return []
        self._sliders_to_frame()
        return self._draw_surfaces()

    def _zero_from_gui(self) -> list[Surface]:
        for slider in self.gui.entry_sliders.values():
            slider.value = float(np.clip(0.0, slider.min, slider.max))
        return self._draw_surfaces() if self.replays else []

    def _on_run_chosen(self) -> None:
        g = self.gui
        run = self._runs.get(g.run.value)
        if run is None:
            g.checkpoint.options = [_NONE]
            g.load.disabled = True
            return
        g.experiment.options = [str(e) for e in range(run.experiments)]
        choices = list(self._list_checkpoints(run.id))
        self._checkpoints = {c.label: c for c in choices}
        labels = [c.label for c in choices] or [_NONE]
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


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m app.viewer --data DIR``: the viewer alone, for a quick look."""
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


if __name__ == "__main__":
    main()


__all__ = [
    "CRITIC_CHOSEN",
    "CRITIC_POLICY",
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "SPEEDS",
    "CheckpointChoice",
    "FlexViewer",
    "Replay",
    "RunChoice",
    "checkpoint_label",
]
