"""What the 3D viewer draws: replayed rollouts (with ghosts) and surfaces, on a viser server.

Nothing here knows about runs, checkpoints or GUI controls; ``FlexViewer`` (``core``)
decides what to show and calls these from its one worker thread.

- :class:`ReplayScene` replays one or more recorded rollouts side by side in one MuJoCo
  scene drawn by mjviser's ``ViserMujocoScene``. One rollout is replayed on its own stage's
  model (the Reacher's stage-0 arm has one link); several are attached into one model with
  ``MjSpec.attach`` (each copy keeps its own stage's model, names prefixed ``c0/``, ``c1/``
  ...) and laid out in rows, so that two checkpoints run from the same start state next to
  each other. A frame sets each copy's recorded ``qpos`` and calls ``mj_forward``.
- Ghosts: the thesis's policy visualisations (Figs. 9-17, "snapshots taken every 10
  timesteps, starting from the first timestep") as semi-transparent copies of every moving
  body, one batched mesh per body, instances coloured from light (early) to dark (late).
- The surfaces drawn beside the copies are :mod:`.surface_plot`'s.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import viser
from mjviser import ViserMujocoScene
from mjviser.conversions import get_body_name, is_fixed_body, merge_geoms

from flexrl_core.evaluation import Rollout
from flexrl_core.tasks import task_spec

GHOST_EVERY = 10  # thesis Figs. 9-17: "snapshots taken every 10 timesteps"
GHOST_OPACITY = 0.3
_GHOST_EARLY = np.array([205, 215, 240])  # RGB of the first snapshot ...
_GHOST_LATE = np.array([35, 60, 170])  # ... and of the last
MAX_GHOSTS = 30
"""Snapshots drawn at most per copy; more are thinned evenly, and the panel says so.
2 x 100 transparent snapshots (two 1000-step rollouts, every 10 steps) froze the page for
~40 s (issue 13.5): every transparent instance is depth-sorted each frame in the browser."""

# Where mjviser puts a scene's nodes (ViserMujocoScene names them from the root); removing
# these roots removes a scene. Checked by tests/test_viewer.py.
_MJVISER_ROOTS = ("/bodies", "/fixed_bodies", "/hull", "/decor")

_QPOS_WIDTH = {
    int(mujoco.mjtJoint.mjJNT_FREE): 7,
    int(mujoco.mjtJoint.mjJNT_BALL): 4,
    int(mujoco.mjtJoint.mjJNT_SLIDE): 1,
    int(mujoco.mjtJoint.mjJNT_HINGE): 1,
}


Target = viser.ViserServer | viser.ClientHandle
"""Where a scene is drawn: the server (every browser) or one client (viser's per-client
``client.scene``: the handles exist for that browser only)."""


def display_xml(rollout: Rollout) -> str | None:
    """The MJCF a rollout replays on: its own stage's model, or the drawing its task's
    spec declares (``TaskSpec.drawing_xml``, e.g. the pendulum's)."""
    if rollout.model_xml:
        return rollout.model_xml
    try:
        return task_spec(rollout.task).drawing_xml
    except ValueError:  # a task this process does not know: nothing to draw
        return None


def remove_mujoco_scene(server: Target) -> None:
    for root in _MJVISER_ROOTS:
        server.scene.remove_by_name(root)


@dataclass
class Copy:
    """One replayed rollout inside the displayed model."""

    label: str
    rollout: Rollout
    qpos_index: np.ndarray  # (nq of its own model,) addresses into the displayed qpos
    body_ids: np.ndarray  # its moving bodies in the displayed model
    offset: np.ndarray  # (3,) where its model's origin sits in the scene
    lo: np.ndarray  # (3,) footprint over the whole rollout, scene coordinates
    hi: np.ndarray  # (3,)

    @property
    def frames(self) -> int:
        return len(self.rollout.qpos)


class ReplayScene:
    """Rollouts replayed side by side in one mjviser scene (rows along +y)."""

    def __init__(
        self,
        server: Target,
        rollouts: Sequence[Rollout],
        labels: Sequence[str],
    ) -> None:
        if not rollouts:
            raise ValueError("nothing to replay")
        xmls = [display_xml(r) for r in rollouts]
        missing = sorted({r.task for r, x in zip(rollouts, xmls, strict=True) if x is None})
        if missing:
            raise ValueError(f"no 3D model or drawing for task(s) {', '.join(missing)}")
        self.server = server
        own_models = [_compile(x) for x in xmls]
        for r, m in zip(rollouts, own_models, strict=True):
            if r.qpos.shape[1] != m.nq:
                raise ValueError(
                    f"{r.task}: rollout qpos has {r.qpos.shape[1]} entries, its model {m.nq}"
                )
        footprints = [_footprint(m, r.qpos) for m, r in zip(own_models, rollouts, strict=True)]
        lo_all = np.min([lo for lo, _ in footprints], axis=0)
        hi_all = np.max([hi for _, hi in footprints], axis=0)
        extent = hi_all - lo_all
        # a surface beside each copy, about half the model's size (fonts are screen-sized)
        self.surface_size = float(np.clip(0.55 * max(extent[0], extent[2]), 0.25, 3.0))
        # rows along +y, the first in front (the surfaces stand in a row of their own)
        depth = max(1.6 * float(extent[1]), 0.9 * self.surface_size)
        offsets = [np.array([0.0, k * depth, 0.0]) for k in range(len(rollouts))]
        if len(rollouts) == 1:
            self.model = own_models[0]  # exactly the recorded model
            index_maps = [np.arange(self.model.nq)]
        else:
            self.model = _attach(xmls, offsets)
            index_maps = [
                _qpos_index(own, self.model, f"c{k}/") for k, own in enumerate(own_models)
            ]
        self.data = mujoco.MjData(self.model)
        self.copies = []
        for k, (r, label) in enumerate(zip(rollouts, labels, strict=True)):
            prefix = f"c{k}/" if len(rollouts) > 1 else ""
            bodies = [
                b
                for b in range(self.model.nbody)
                if get_body_name(self.model, b).startswith(prefix)
                and not is_fixed_body(self.model, b)
            ]
            lo, hi = footprints[k]
            self.copies.append(
                Copy(
                    label=label,
                    rollout=r,
                    qpos_index=index_maps[k],
                    body_ids=np.array(bodies, int),
                    offset=offsets[k],
                    lo=lo + offsets[k],
                    hi=hi + offsets[k],
                )
            )
        remove_mujoco_scene(server)
        self.frame = -1
        # mjviser creates every moving body's mesh at the origin and moves it on the first
        # update: create the meshes and pose them at frame 0 in one atomic message group,
        # so the browser never draws (or culls by) the unposed meshes and the first frame
        # shows the carts, not only the rails (issue 13.5).
        with server.atomic(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # mjviser types it as a server; it uses only what a ClientHandle has too
            # (.scene, .atomic(), .flush()) unless its own GUI is built, which we never do
            self.scene = ViserMujocoScene(server, self.model, num_envs=1)  # type: ignore[arg-type]
            self.scene.camera_tracking_enabled = False  # replay in world coordinates
            self.set_frame(0)
        self.labels = [
            server.scene.add_label(
                f"/replay_labels/{k}",
                c.label,
                position=((c.lo[0] + c.hi[0]) / 2, (c.lo[1] + c.hi[1]) / 2, c.hi[2] + 0.05),
                anchor="bottom-center",
                font_screen_scale=1.1,
            )
            for k, c in enumerate(self.copies)
        ]
        self.ghost_handles: dict[int, viser.BatchedMeshHandle] = {}
        self.ghost_every = GHOST_EVERY

    @property
    def frames(self) -> int:
        return max(c.frames for c in self.copies)

    def surface_origin(self, k: int) -> np.ndarray:
        """Corner of surface k's box: on the ground right of every copy, one column per
        surface (the copies' own, then a difference), all in one row across the middle of
        the copies' rows, so that no surface hides another from the front camera."""
        return surface_row(self.bounds(), self.surface_size, k)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.min([c.lo for c in self.copies], axis=0),
            np.max([c.hi for c in self.copies], axis=0),
        )

    def pose(self, t: int) -> None:
        """Every copy at its frame ``t`` (the last one once its rollout has ended)."""
        for c in self.copies:
            self.data.qpos[c.qpos_index] = c.rollout.qpos[min(t, c.frames - 1)]
        mujoco.mj_forward(self.model, self.data)

    def set_frame(self, t: int) -> int:
        t = int(np.clip(t, 0, self.frames - 1))
        self.pose(t)
        self.scene.update_from_mjdata(self.data)
        self.frame = t
        return t

    def replace_rollouts(self, rollouts: Sequence[Rollout]) -> None:
        """The copies' rollouts replaced by longer recordings of the same episodes (the
        whole episode after its preview): same models, layout and labels; the ghosts are
        rebuilt when next shown."""
        if len(rollouts) != len(self.copies):
            raise ValueError(f"{len(self.copies)} copies, {len(rollouts)} rollouts")
        for c, r in zip(self.copies, rollouts, strict=True):
            if r.qpos.shape[1] != c.rollout.qpos.shape[1]:
                raise ValueError(f"{r.task}: not a recording of the same model")
            c.rollout = r
        self._remove_ghosts()

    # -- ghosts ---------------------------------------------------------------------------
    def show_ghosts(self, visible: bool, every: int = GHOST_EVERY) -> None:
        every = max(1, int(every))
        if visible and (not self.ghost_handles or every != self.ghost_every):
            self._build_ghosts(every)
        for h in self.ghost_handles.values():
            h.visible = visible

    def ghost_frames(self, every: int) -> np.ndarray:
        """The frames snapshotted: every ``every``-th, thinned evenly to :data:`MAX_GHOSTS`."""
        frames = np.arange(0, self.frames, every)
        if len(frames) > MAX_GHOSTS:
            frames = frames[np.linspace(0, len(frames) - 1, MAX_GHOSTS).round().astype(int)]
        return frames

    def ghost_note(self, every: int) -> str:
        """What the snapshots show, and whether they were capped."""
        wanted = len(np.arange(0, self.frames, max(1, int(every))))
        shown = len(self.ghost_frames(max(1, int(every))))
        if shown < wanted:
            return (
                f"{shown} of {wanted} snapshots shown per copy (capped at {MAX_GHOSTS} "
                "to keep the page responsive; raise *Snapshot every* to see them all)"
            )
        return f"{shown} snapshots per copy, every {every} steps"

    def _build_ghosts(self, every: int) -> None:
        self._remove_ghosts()
        self.ghost_every = every
        frames = self.ghost_frames(every)
        xpos = np.empty((len(frames), self.model.nbody, 3))
        xquat = np.empty((len(frames), self.model.nbody, 4))
        data = mujoco.MjData(self.model)
        for i, t in enumerate(frames):
            for c in self.copies:
                data.qpos[c.qpos_index] = c.rollout.qpos[min(t, c.frames - 1)]
            mujoco.mj_kinematics(self.model, data)
            xpos[i], xquat[i] = data.xpos, data.xquat
        w = np.linspace(0.0, 1.0, len(frames))[:, None]
        colors = ((1 - w) * _GHOST_EARLY + w * _GHOST_LATE).astype(np.uint8)  # (K, 3)
        m = self.model
        by_body: dict[int, list[int]] = {}
        for g in range(m.ngeom):
            b = int(m.geom_bodyid[g])
            if is_fixed_body(m, b) or m.geom_rgba[g, 3] == 0 or m.geom_group[g] > 2:
                continue
            by_body.setdefault(b, []).append(g)
        with self.server.atomic():
            for b, geoms in by_body.items():
                mesh = merge_geoms(m, geoms)
                self.ghost_handles[b] = self.server.scene.add_batched_meshes_simple(
                    f"/ghosts/{get_body_name(m, b)}",
                    mesh.vertices,
                    mesh.faces,
                    batched_wxyzs=xquat[:, b].astype(np.float32),
                    batched_positions=xpos[:, b].astype(np.float32),
                    batched_colors=colors,
                    opacity=GHOST_OPACITY,
                    cast_shadow=False,
                    receive_shadow=False,
                    lod="off",
                )

    def _remove_ghosts(self) -> None:
        for h in self.ghost_handles.values():
            h.remove()
        self.ghost_handles = {}

    def remove(self) -> None:
        self._remove_ghosts()
        for label in self.labels:
            label.remove()
        remove_mujoco_scene(self.server)


SURFACE_PITCH = 1.75
"""Surfaces stand this many box sides apart: the box, its colour bar and their labels."""


def surface_row(bounds: tuple[np.ndarray, np.ndarray], size: float, k: int) -> np.ndarray:
    """Corner of the k-th surface box right of the scene box ``bounds`` (lo, hi)."""
    lo, hi = bounds
    x = float(hi[0]) + 0.3 * size + k * SURFACE_PITCH * size
    return np.array([x, float(lo[1] + hi[1]) / 2 - size / 2, 0.0])


def _compile(xml: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(xml)


def _attach(xmls: Sequence[str], offsets: Sequence[np.ndarray]) -> mujoco.MjModel:
    """One model holding every copy, copy k's names prefixed ``c{k}/``, at its offset."""
    parent = mujoco.MjSpec()
    for k, (xml, offset) in enumerate(zip(xmls, offsets, strict=True)):
        child = mujoco.MjSpec.from_string(xml)
        if k == 0:  # take the first copy's options: no attach conflicts to warn about
            parent.option.timestep = child.option.timestep
            parent.option.integrator = child.option.integrator
        else:  # one floor is enough: later copies' planes would draw a second grid
            for geom in list(child.geoms):
                if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
                    child.delete(geom)
        frame = parent.worldbody.add_frame(pos=list(map(float, offset)))
        parent.attach(child, prefix=f"c{k}/", frame=frame)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # same-task copies agree; the display does no physics
        return parent.compile()


def _qpos_index(own: mujoco.MjModel, combined: mujoco.MjModel, prefix: str) -> np.ndarray:
    """For each qpos entry of ``own``, its address in ``combined`` (joints by name)."""
    index = np.empty(own.nq, dtype=int)
    for j in range(own.njnt):
        width = _QPOS_WIDTH[int(own.jnt_type[j])]
        src = int(own.jnt_qposadr[j])
        dst = int(combined.joint(prefix + own.joint(j).name).qposadr[0])
        index[src : src + width] = np.arange(dst, dst + width)
    return index


def _footprint(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box around every visible non-plane geom over the rollout (at most 100 frames)."""
    data = mujoco.MjData(model)
    geoms = [
        g
        for g in range(model.ngeom)
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE and model.geom_rgba[g, 3] > 0
    ]
    if not geoms:
        return np.full(3, -0.5), np.full(3, 0.5)
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T  # (8, 3)
    aabb = model.geom_aabb[geoms]  # (G, 6): centre and half sizes in the geom frame
    corners = aabb[:, None, :3] + signs[None] * aabb[:, None, 3:]  # (G, 8, 3)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for t in np.unique(np.linspace(0, len(qpos) - 1, min(len(qpos), 100)).round().astype(int)):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        rot = data.geom_xmat[geoms].reshape(-1, 3, 3)
        world = data.geom_xpos[geoms][:, None] + np.einsum("gij,gkj->gki", rot, corners)
        lo = np.minimum(lo, world.reshape(-1, 3).min(axis=0))
        hi = np.maximum(hi, world.reshape(-1, 3).max(axis=0))
    return lo, hi


DEFAULT_FOV = float(np.radians(75.0))  # viser's camera (vertical)


def camera_for(
    lo: np.ndarray, hi: np.ndarray, aspect: float = 16 / 9, fov: float = DEFAULT_FOV
) -> tuple[np.ndarray, np.ndarray]:
    """(position, look_at) that frame the box lo..hi from the front (−y), right and above,
    in a canvas of ``aspect`` (width / height) and vertical field of view ``fov`` (rad).

    The control panel is docked beside the canvas, not over it (``gui.build_gui``), so the
    camera looks at the box's centre, from the distance at which the box's bounding
    sphere fits the narrower of the two fields of view (issue 41 §7: the carts sat at the
    left edge when the camera aimed right of the centre, for a panel that once floated
    over the canvas, and ignored a narrow canvas)."""
    center = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.25)
    direction = np.array([0.3, -1.0, 0.9])
    direction /= np.linalg.norm(direction)
    half_v = fov / 2
    half_h = float(np.arctan(np.tan(half_v) * max(aspect, 0.2)))
    # 0.8: seen obliquely, a box fills well under its bounding sphere (1.0 left a wide margin)
    distance = 0.8 * radius / np.sin(min(half_v, half_h))
    return center + direction * distance, center


def canvas_of(camera: viser.CameraHandle) -> tuple[float, float]:
    """(aspect, vertical fov) of a browser's canvas, once it has reported its camera; a
    common 16:9 canvas before that."""
    try:
        aspect, fov = float(camera.aspect), float(camera.fov)
    except (AssertionError, ZeroDivisionError):  # no camera message from the client yet
        return 16 / 9, DEFAULT_FOV
    return aspect, (fov if fov > 0 else DEFAULT_FOV)


def aim_camera(target: Target, lo: np.ndarray, hi: np.ndarray) -> None:
    """Frame the box lo..hi (``camera_for``): a browser's own camera for its canvas, or,
    for the shared view, new browsers' and every connected one's for a common 16:9."""
    if isinstance(target, viser.ClientHandle):  # this browser's camera only
        cameras = [target.camera]
        position, look_at = camera_for(lo, hi, *canvas_of(target.camera))
    else:
        position, look_at = camera_for(lo, hi)
        target.initial_camera.position = position
        target.initial_camera.look_at = look_at
        cameras = [c.camera for c in target.get_clients().values()]
    for camera in cameras:
        camera.position = position
        camera.look_at = look_at


__all__ = [
    "DEFAULT_FOV",
    "GHOST_EVERY",
    "MAX_GHOSTS",
    "Copy",
    "ReplayScene",
    "Target",
    "aim_camera",
    "camera_for",
    "canvas_of",
    "display_xml",
    "remove_mujoco_scene",
]
