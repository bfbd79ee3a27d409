"""The viewer's control panel: every GUI handle, built once on a viser server. Only the
layout lives here; what the controls do is wired by ``FlexViewer``
(``flexrl_app.viewer.core``), whose callbacks only post to the worker."""

from __future__ import annotations

from typing import Any

import viser

from flexrl_app.viewer.clock import SPEEDS
from flexrl_app.viewer.scene import GHOST_EVERY, Target

NONE = "(none)"
PANEL_WIDTH = 320  # px; was 400, 42 % of an 960-px iframe (issue 41 §7)


class Gui:
    """The GUI handles, kept for the worker to read and for tests to drive."""

    def __init__(self) -> None:
        self.entry_sliders: dict[str, viser.GuiSliderHandle] = {}
        # one slider per declared angle (TaskSpec.angles), setting its cos and sin entries'
        # (hidden) sliders, as the page's one angle slider does (issue 21.5)
        self.angle_sliders: dict[str, viser.GuiSliderHandle] = {}
        self.angle_pairs: dict[str, tuple[str, str]] = {}  # angle -> (cos, sin) entries
        self.entries_folder: viser.GuiFolderHandle | None = None
        self.entries_spec: str | None = None

    def __getattr__(self, name: str) -> Any:  # clearer than AttributeError on a typo
        raise AttributeError(f"the viewer has no GUI handle {name!r}")


def build_gui(server: Target) -> Gui:
    """The Run, Playback and Surface folders in a panel docked right of the scene."""
    gui, g = server.gui, Gui()
    gui.configure_theme(control_width="medium", show_share_button=False)  # offline: no share
    panel = gui.main_panel  # beside the scene, not over it
    panel.dock_right()
    panel.set_width(PANEL_WIDTH)
    with gui.add_folder("Run") as g.run_folder:
        g.run = gui.add_dropdown("Run", options=[NONE])
        g.refresh = gui.add_button("Refresh runs", icon=viser.Icon.REFRESH)
        g.experiment = gui.add_dropdown("Experiment", options=["0"])
        g.checkpoint = gui.add_dropdown("Checkpoint", options=[NONE])
        g.seed = gui.add_number("Start seed", initial_value=0, min=0, step=1)
        g.compare = gui.add_checkbox(
            "Compare stages",
            initial_value=False,
            hint="Replay a second checkpoint from the same start state, a row behind",
        )
        g.compare_with = gui.add_dropdown("Compare with", options=[NONE], disabled=True)
        g.load = gui.add_button("Load", icon=viser.Icon.PLAYER_PLAY, color="green")
        g.status = gui.add_markdown("Choose a run and press **Load**.")
    with gui.add_folder("Playback") as g.playback_folder:
        g.timeline = gui.add_slider("Step", min=0, max=1, step=1, initial_value=0, disabled=True)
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
        g.ghost_note = gui.add_markdown("")
        g.readout = gui.add_html("")
    with gui.add_folder("Surface") as g.surface_folder:
        g.show_surface = gui.add_checkbox("Show surface", initial_value=True)
        g.kind = gui.add_dropdown("Kind", options=["actor", "critic"])
        g.x_entry = gui.add_dropdown("x entry", options=[NONE])
        g.y_entry = gui.add_dropdown("y entry", options=[NONE, " "], initial_value=" ")
        g.output = gui.add_dropdown("Output", options=[NONE])
        g.grid = gui.add_slider("Grid", min=5, max=101, step=2, initial_value=41)
        g.follow_frame = gui.add_checkbox(
            "Follow replay frame",
            initial_value=False,
            hint="Other entries track the replayed state as it plays",
        )
        g.difference = gui.add_checkbox(
            "Difference",
            initial_value=False,
            hint="With two checkpoints compared: the later one's surface minus the earlier "
            "one's (final − end of stage 0), same grid and entries, drawn beside them",
        )
        g.use_frame = gui.add_button("Use current frame's state")
        g.zero = gui.add_button("Set other entries to 0")
        g.surface_info = gui.add_markdown("")
        g.entries_order = g.surface_info.order + 1.0
    return g


def set_play_button(g: Gui, playing: bool) -> None:
    g.play.label = "Pause" if playing else "Play"
    g.play.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY
