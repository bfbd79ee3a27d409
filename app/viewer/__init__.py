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

Every browser has its own session (run, checkpoint, playback, camera: viser's per-client
handles), and one that names a run in its URL (the dashboard's iframe) is shown it.

Modules, one job each: ``core`` (:class:`FlexViewer`: the server and its sessions),
``session`` (:class:`ViewerSession`: one browser's view and the programmatic API),
``choices`` (what it is handed), ``follow`` (what a browser's URL asks for), ``mailbox``
(a session's worker, "latest value wins"), ``clock`` (playback), ``gui`` (the panel's
layout), ``surfaces`` (the Surface panel), ``readout`` (text beside the scene), ``scene``
(MuJoCo replay, ghosts and surface plots on viser). Importing this package imports
viser: the API's routes never do.
"""

from __future__ import annotations

from flexrl_app.labels import checkpoint_label
from flexrl_app.viewer.choices import CheckpointChoice, Replay, RunChoice
from flexrl_app.viewer.clock import SPEEDS
from flexrl_app.viewer.core import DEFAULT_HOST, DEFAULT_PORT, FlexViewer
from flexrl_app.viewer.session import ViewerSession
from flexrl_app.viewer.surfaces import CRITIC_CHOSEN, CRITIC_POLICY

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
    "ViewerSession",
    "checkpoint_label",
]
