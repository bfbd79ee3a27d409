"""What the viewer writes next to the scene: the step readout (reward, its components and
the action, one column per shown checkpoint), the load status and the surface info.
Plain strings from records: no viser, testable without a server."""

from __future__ import annotations

import contextlib
import html
from collections.abc import Sequence
from typing import Any

from flexrl_app.labels import short_label
from flexrl_app.viewer.choices import Replay
from flexrl_core.inspection import Surface


def readout_html(replays: Sequence[Replay], primary: int, t: int) -> str:
    """Step ``t`` of every shown rollout: reward, return so far, components, actions."""
    r0 = replays[primary].rollout
    dt = r0.control_timestep
    head = f"<b>step {t}</b> / {len(r0.rewards)} &nbsp; ({t * dt:.2f} s)"
    cols = "".join(f"<th>{html.escape(short_label(r.checkpoint.label))}</th>" for r in replays)
    rows: list[tuple[str, list[str]]] = [("reward", []), ("return so far", [])]
    rows += [(f"· {c}", []) for c in r0.reward_components]
    rows += [(a, []) for a in r0.action_names]
    for r in replays:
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
    return (
        f'<div style="font-size:0.85em;padding:0 0.5em">{head}'
        f'<table style="width:100%;font-variant-numeric:tabular-nums">'
        f"<tr><th></th>{cols}</tr>{body}</table></div>"
    )


def status_markdown(replays: Sequence[Replay], primary: int, drawn: bool) -> str:
    """What was loaded, with each checkpoint's return over the rollout."""
    lines = []
    for r in replays:
        ret = float(r.rollout.rewards.sum())
        lines.append(
            f"- **{html.escape(r.checkpoint.label)}**: return {ret:.1f} over "
            f"{len(r.rollout.rewards)} steps"
        )
    r0 = replays[primary]
    head = f"Run `{r0.run_id}`, experiment {r0.experiment}, seed {r0.seed}"
    if not drawn:
        head += f" (no 3D drawing for task {r0.rollout.task})"
    return head + "\n\n" + "\n".join(lines)


def error_markdown(exc: BaseException) -> str:
    return f"**Error:** {html.escape(str(exc))}"


def surface_info_markdown(
    surfaces: Sequence[Surface],
    replays: Sequence[Replay],
    z_range: tuple[float, float],
    critic_bounds: tuple[float, float] | None,
    ms: float,
) -> str:
    """The surface's scale, the critic's stable range (thesis §9-1), what is unobserved."""
    lines = [f"z from {z_range[0]:.3g} to {z_range[1]:.3g}"]
    if critic_bounds is not None:
        lo, hi = critic_bounds
        lines.append(f"a stable critic stays in [{lo:.3g}, {hi:.3g}] (r / (1 − γ), §9-1)")
    for s, r in zip(surfaces, replays, strict=True):
        if s.unobserved:
            lines.append(
                f"{short_label(r.checkpoint.label)}: {', '.join(s.unobserved)} not "
                f"observed in stage {s.stage} (flat)"
            )
    lines.append(f"redrawn in {ms:.0f} ms")
    return "  \n".join(html.escape(x) for x in lines)


class LoadingSign:
    """A notification with a spinner over one browser's scene while a load runs (issue
    41 §2: the old replay stayed on screen with nothing to say a new one was coming); the
    shared view (``client`` None) has no one browser to show it in. ``shown`` counts them."""

    def __init__(self, client: Any) -> None:
        self.client, self.handle, self.shown = client, None, 0

    def show(self, what: str) -> None:
        if self.client is None:
            return
        self.clear()
        with contextlib.suppress(Exception):  # the browser may have gone
            self.handle = self.client.add_notification(
                "Loading the replay", what, loading=True, with_close_button=False
            )
            self.shown += 1

    def clear(self) -> None:
        handle, self.handle = self.handle, None
        if handle is not None:
            with contextlib.suppress(Exception):
                handle.remove()
