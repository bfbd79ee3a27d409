"""The Surface panel (thesis §9-1, Figs. 5-1, 5-4): an actor output or the critic's value
over two chosen entries, every other entry on a slider (0 by default, or the replay
frame's state), drawn as a height field next to each replayed copy and redrawn as the
sliders move. Runs on the viewer's worker thread only; the numbers come from
``flexrl_core.inspection``, evaluated on the shared agent cache's agents under their lock."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import viser

from flexrl_app.labels import short_label
from flexrl_app.viewer.choices import Replay
from flexrl_app.viewer.gui import Gui
from flexrl_app.viewer.readout import surface_info_markdown
from flexrl_app.viewer.scene import Target
from flexrl_app.viewer.surface_plot import SurfacePlot
from flexrl_core.inspection import (
    POLICY,
    Surface,
    actor_surface,
    critic_surface,
    entry_range,
    q_bounds,
    rollout_ranges,
)
from flexrl_core.tasks.base import TaskSpec

CRITIC_POLICY = f"Q(s, {POLICY})"
CRITIC_CHOSEN = "Q(s, a), a from sliders"
SLIDER_STEPS = 200
"""About this many steps along an entry's slider (its step is the nearest 1, 2 or 5 x 10^k)."""


def nice_range(lo: float, hi: float, steps: int = SLIDER_STEPS) -> tuple[float, float, float]:
    """(lo, hi, step): ``step`` the 1-2-5 number nearest (hi - lo) / ``steps``, the
    limits rounded outward to it, so that a slider reads "-2.5 … 2.5", not
    "-2.4871530 … 2.4871530" (issue 13.5)."""
    if not hi > lo:
        return float(lo), float(lo) + 1.0, 1.0 / steps
    raw = (hi - lo) / steps
    k = np.floor(np.log10(raw))
    step = float(min((1.0, 2.0, 5.0, 10.0), key=lambda m: abs(m * 10**k - raw)) * 10**k)
    digits = step_digits(step)
    return (
        round(float(np.floor(lo / step + 1e-9) * step), digits),
        round(float(np.ceil(hi / step - 1e-9) * step), digits),
        round(step, digits),
    )


def step_digits(step: float) -> int:
    """Decimals that show a multiple of ``step`` exactly (0.05 -> 2, 2.0 -> 0)."""
    return max(0, int(-np.floor(np.log10(step) + 1e-9)))


def columns_of(spec: TaskSpec, name: str) -> tuple[str, ...]:
    """The observation columns an axis sets: a declared angle sets its cos and sin."""
    return tuple(spec.angles[name]) if name in spec.angles else (name,)


class SurfacePanel:
    """Surfaces of the shown replays, one plot beside each copy."""

    def __init__(
        self, server: Target, gui: Gui, on_slider: Callable[[viser.GuiEvent], None]
    ) -> None:
        self.server, self.gui, self._on_slider = server, gui, on_slider
        self.plots: list[SurfacePlot] = []
        self.surfaces: list[Surface] = []
        self.diff_plot: SurfacePlot | None = None
        self.difference: Surface | None = None  # later minus earlier, when drawn
        self.ms: float | None = None

    # -- plots ----------------------------------------------------------------------------
    def place(self, origins: Sequence[np.ndarray], size: float, replays: int) -> None:
        """New plots at ``origins``, the old ones removed: one per replay, and a last one
        for their difference when there are two replays (thesis §9-1 on what changes at
        a stage switch; issue 13.7)."""
        self.remove()
        self.plots = [
            SurfacePlot(self.server, f"/surfaces/{k}", o, size)
            for k, o in enumerate(origins[:replays])
        ]
        for plot in self.plots:
            plot.frame.visible = self.gui.show_surface.value
        if replays == 2 and len(origins) > 2:
            self.diff_plot = SurfacePlot(self.server, "/surfaces/difference", origins[2], size)
            self.diff_plot.frame.visible = False  # until asked for

    def remove(self) -> None:
        for plot in self.all_plots():
            plot.remove()
        self.plots, self.surfaces = [], []
        self.diff_plot, self.difference = None, None

    def all_plots(self) -> list[SurfacePlot]:
        return self.plots + ([self.diff_plot] if self.diff_plot is not None else [])

    def mark(self, values: Mapping[str, float]) -> None:
        """Mark the replayed frame's (x, y) on every plot."""
        for plot in self.all_plots():
            s = plot.surface
            if s is not None and plot.frame.visible:
                plot.mark(values.get(s.x_name), values.get(s.y_name))

    # -- controls -------------------------------------------------------------------------
    @staticmethod
    def ranges(spec: TaskSpec, replays: Sequence[Replay]) -> dict[str, tuple[float, float]]:
        """Every entry's range from the shown rollouts, as the dashboard's sliders take
        them (``rollout_ranges``: the span visited, padded by 10 %, within the entry's
        bounds, here widened to 0; issue 41 §7: these were at least ±2, ``entry_range``'s
        default),
        rounded outward to the slider's step; actions over their bounds, a declared
        angle over [−π, π] (an axis of its own, setting its cos and sin)."""
        states = np.concatenate([r.rollout.states for r in replays])
        visited = rollout_ranges(spec, states)
        # widened to hold 0, each slider's default (so "the others at 0" stays what a
        # surface shows until a slider moves; the page clips its 0 into the span instead)
        out = {n: nice_range(min(lo, 0.0), max(hi, 0.0))[:2] for n, (lo, hi) in visited.items()}
        out.update({a: (-math.pi, math.pi) for a in spec.angles})
        out.update({a: entry_range(spec, a) for a in spec.action_names})
        return out

    @staticmethod
    def axis_names(spec: TaskSpec, critic: bool) -> list[str]:
        """The entries an axis may take, as on the page: each declared angle just before
        its cos and sin; the actions too for the critic."""
        out: list[str] = []
        for name in spec.observation_names:
            out += [a for a, (c, _) in spec.angles.items() if c == name]
            out.append(name)
        return out + (list(spec.action_names) if critic else [])

    def sync_options(self, spec: TaskSpec) -> None:
        """Axis and output choices for the chosen kind and task. The default axes, as the
        page's: the first declared angle, and the next entry that sets other columns."""
        g = self.gui
        critic = g.kind.value == "critic"
        axes = self.axis_names(spec, critic)
        x, y = g.x_entry.value, g.y_entry.value
        g.x_entry.options = axes
        g.y_entry.options = axes
        g.x_entry.value = x if x in axes else next(iter(spec.angles), axes[0])
        x_columns = set(columns_of(spec, g.x_entry.value))
        if y not in axes or x_columns & set(columns_of(spec, y)):
            g.y_entry.value = next(n for n in axes if not x_columns & set(columns_of(spec, n)))
        outputs = [CRITIC_POLICY, CRITIC_CHOSEN] if critic else list(spec.action_names)
        out = g.output.value
        g.output.options = outputs
        g.output.value = out if out in outputs else outputs[0]

    def sync_sliders(self, spec: TaskSpec, replays: Sequence[Replay] | None = None) -> None:
        """One slider per entry; with ``replays`` the sliders are rebuilt for a new task
        or re-ranged to the shown rollouts. The axis entries and unused actions are off."""
        g = self.gui
        if replays is not None:
            ranges = self.ranges(spec, replays)
            if g.entries_spec != spec.name:
                self._rebuild_sliders(spec, ranges)
            else:
                components = {n for pair in spec.angles.values() for n in pair}
                for name, slider in g.entry_sliders.items():
                    if name in components:
                        continue  # cos and sin: [-1, 1] always (their angle sets them)
                    lo, hi, step = nice_range(*ranges[name])
                    slider.min, slider.max, slider.step = lo, hi, step
                    slider.precision = step_digits(step)
                    slider.value = float(np.clip(slider.value, lo, hi))
            self.sync_options(spec)
        axes = {g.x_entry.value, g.y_entry.value}
        set_by_axes = {c for a in axes for c in columns_of(spec, a)}
        chosen = g.kind.value == "critic" and g.output.value == CRITIC_CHOSEN
        for name, slider in g.entry_sliders.items():
            is_action = name in spec.action_names
            slider.disabled = name in set_by_axes or (is_action and not chosen)
        for angle, handle in g.angle_sliders.items():
            component_on_axis = any(n in axes for n in spec.angles[angle])
            handle.visible = not component_on_axis and angle not in axes
            handle.disabled = angle in axes  # the grid sets its cos and sin
            for n in spec.angles[angle]:  # else its other component's own slider
                g.entry_sliders[n].visible = component_on_axis

    def _rebuild_sliders(self, spec: TaskSpec, ranges: dict[str, tuple[float, float]]) -> None:
        """A slider per entry; a declared angle's cos and sin entries get one angle slider
        in [-π, π] instead (theirs stay, hidden, holding cos θ and sin θ), unless one of
        them is on an axis (``sync_sliders``)."""
        g = self.gui
        if g.entries_folder is not None:
            g.entries_folder.remove()
        g.entry_sliders, g.angle_sliders = {}, {}
        g.angle_pairs = dict(spec.angles)
        components = {n for pair in spec.angles.values() for n in pair}
        with g.surface_folder:
            g.entries_folder = self.server.gui.add_folder("Other entries", order=g.entries_order)
            with g.entries_folder:
                for name in spec.entry_names():
                    angle = spec.angle_of(name)
                    if angle is not None and angle not in g.angle_sliders:
                        cos_name, sin_name = spec.angles[angle]
                        handle = self.server.gui.add_slider(
                            f"{angle} [rad]",
                            min=-3.14,
                            max=3.14,
                            step=0.01,
                            initial_value=0.0,
                            hint=f"sets {cos_name} = cos and {sin_name} = sin of this angle",
                        )
                        handle.on_update(self._angle_callback(angle))
                        g.angle_sliders[angle] = handle
                    lo, hi, step = (
                        (-1.0, 1.0, 0.01) if name in components else (nice_range(*ranges[name]))
                    )
                    initial = 0.0  # every other entry 0 by default, cos and sin too
                    slider = self.server.gui.add_slider(
                        name,
                        min=lo,
                        max=hi,
                        step=step,
                        initial_value=float(np.clip(initial, lo, hi)),
                    )
                    slider.on_update(self._on_slider)
                    g.entry_sliders[name] = slider
        g.entries_spec = spec.name

    def _angle_callback(self, angle: str) -> Callable[[viser.GuiEvent], None]:
        def moved(event: viser.GuiEvent) -> None:
            if event.client_id is None:  # set by the worker (set_sliders): nothing to do
                return
            self._set_angle(angle, float(self.gui.angle_sliders[angle].value))
            self._on_slider(event)

        return moved

    def _set_angle(self, angle: str, theta: float) -> None:
        cos_name, sin_name = self._angles()[angle]
        self.gui.entry_sliders[cos_name].value = math.cos(theta)
        self.gui.entry_sliders[sin_name].value = math.sin(theta)

    def _angles(self) -> dict[str, tuple[str, str]]:
        """Angle -> (cos, sin) entry names of the task the sliders were built for."""
        return self.gui.angle_pairs

    def set_sliders(self, values: Mapping[str, float]) -> None:
        """Sliders to ``values`` (by entry name), clipped to their ranges; an angle's
        slider follows its cos and sin."""
        for name, value in values.items():
            slider = self.gui.entry_sliders.get(name)
            if slider is not None:
                slider.value = float(np.clip(value, slider.min, slider.max))
        for angle, (cos_name, sin_name) in self._angles().items():
            if cos_name in values or sin_name in values:
                c = float(self.gui.entry_sliders[cos_name].value)
                s = float(self.gui.entry_sliders[sin_name].value)
                self.gui.angle_sliders[angle].value = round(math.atan2(s, c), 2)

    def zero(self) -> None:
        self.set_sliders(dict.fromkeys(self.gui.entry_sliders, 0.0))

    # -- surfaces -------------------------------------------------------------------------
    def draw(self, replays: Sequence[Replay], frame_values: Mapping[str, float]) -> list[Surface]:
        """Compute the GUI's surface for every shown checkpoint and draw it."""
        g = self.gui
        if not replays or not self.plots:
            raise RuntimeError("load a run first")
        if not g.show_surface.value:
            for plot in self.all_plots():
                plot.frame.visible = False
            self.difference = None
            return []
        spec = replays[0].agent.spec
        start = time.perf_counter()
        ranges = self.ranges(spec, replays)
        surfaces = [self._compute(r, spec, ranges) for r in replays]
        if g.kind.value == "actor":
            z_range = ranges[g.output.value]  # the action's bounds: checkpoints compare
        else:  # one scale for every shown checkpoint
            lo = min(float(s.z.min()) for s in surfaces)
            hi = max(float(s.z.max()) for s in surfaces)
            z_range = (lo, hi) if hi - lo > 1e-9 else (lo - 0.5, hi + 0.5)
        for plot, s, r in zip(self.plots, surfaces, replays, strict=True):
            title = f"{short_label(r.checkpoint.label)} · {s.kind} · experiment {s.experiment}"
            plot.draw(s, z_range, title)
            plot.frame.visible = True
        self.surfaces = surfaces
        self.difference = self._draw_difference(surfaces, replays)
        self.mark(frame_values)
        self.ms = (time.perf_counter() - start) * 1e3
        bounds = q_bounds(replays[0].agent) if surfaces[0].kind == "critic" else None
        info = surface_info_markdown(surfaces, replays, z_range, bounds, self.ms)
        if self.difference is not None:
            d = self.difference.z
            info += f"  \nΔ from {float(d.min()):.3g} to {float(d.max()):.3g} (later − earlier)"
        g.surface_info.content = info
        return surfaces

    def _draw_difference(
        self, surfaces: Sequence[Surface], replays: Sequence[Replay]
    ) -> Surface | None:
        """The later checkpoint's surface minus the earlier one's (replays are in episode
        order), on the same grid with the same other entries, each checkpoint evaluated
        at its own stage: what the stage switch changed. Its z scale is symmetric about 0
        so that no change sits mid-colour."""
        plot = self.diff_plot
        if plot is None or len(surfaces) != 2 or not self.gui.difference.value:
            if plot is not None:
                plot.frame.visible = False
            return None
        early, late = surfaces
        diff = late._replace(z=late.z - early.z, z_name=f"Δ {late.z_name}", unobserved=())
        span = float(np.abs(diff.z).max())
        span = span if span > 1e-9 else 1.0
        labels = [short_label(r.checkpoint.label) for r in replays]
        plot.draw(diff, (-span, span), f"{labels[1]} − {labels[0]} · {diff.kind}")
        plot.frame.visible = True
        return diff

    def _compute(
        self, r: Replay, spec: TaskSpec, ranges: dict[str, tuple[float, float]]
    ) -> Surface:
        g = self.gui
        x, y = g.x_entry.value, g.y_entry.value
        values = {n: float(s.value) for n, s in g.entry_sliders.items()}
        states = {n: values[n] for n in spec.observation_names}
        common = dict(
            grid=int(g.grid.value), x_range=ranges[x], y_range=ranges[y], views=r.loaded.views
        )
        with r.loaded.lock:  # the API may evaluate the same cached agent meanwhile
            if g.kind.value == "actor":
                return actor_surface(r.agent, r.experiment, x, y, g.output.value, states, **common)
            held = None
            if g.output.value == CRITIC_CHOSEN:
                held = [a for a in spec.action_names if a not in (x, y)]
            acts = {a: values[a] for a in held or ()}
            return critic_surface(
                r.agent, r.experiment, x, y, held or None, states, acts or None, **common
            )
