"""A rollout's snapshots as one image strip (thesis Figs. 9-17: "snapshots taken every 10
timesteps, starting from the first timestep").

How: MuJoCo's own offscreen renderer (``mujoco.Renderer``) on the recorded ``qpos`` of
each snapshot frame, with ``mj_forward`` — the same model and poses the 3D viewer
replays, so the strip is the physics' picture, not a re-drawing. It needs an OpenGL
backend: ``$MUJOCO_GL``'s, else EGL (Mesa renders it on the CPU here, ~0.1-0.3 s a
frame on this shared 2-core machine, without shadows and reflections), else OSMesa. Without one,
:class:`FilmstripUnavailableError` says so and the page shows that message instead.

The PNG is written with the standard library (zlib), so no imaging package is needed.
No web framework here.
"""

from __future__ import annotations

import struct
import threading
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexrl_core.evaluation import Rollout
from flexrl_core.tasks import task_spec

EVERY = 10  # thesis Figs. 9-17
MAX_FRAMES = 30
"""Snapshots per row at most; more are thinned evenly (a 1000-step rollout every 10
steps would be 100 frames, 20 000 pixels wide and ~20 s to render on a CPU)."""
_LOCK = threading.Lock()  # one GL context at a time: EGL contexts are per thread


class FilmstripUnavailableError(RuntimeError):
    """No model to render, or no OpenGL backend for MuJoCo's offscreen renderer."""


@dataclass
class Filmstrip:
    png: bytes
    steps: list[int]  # the step shown in each column, left to right (one row per rollout)
    width: int  # of one frame, in pixels
    height: int


def snapshot_steps(frames: int, every: int = EVERY, max_frames: int = MAX_FRAMES) -> list[int]:
    """Every ``every``-th frame from the first, thinned evenly to ``max_frames``."""
    steps = np.arange(0, frames, max(1, int(every)))
    if len(steps) > max_frames:
        steps = steps[np.linspace(0, len(steps) - 1, max_frames).round().astype(int)]
    return [int(s) for s in steps]


def _display_xml(rollout: Rollout) -> str:
    xml = rollout.model_xml
    if xml is None:
        try:
            xml = task_spec(rollout.task).drawing_xml
        except ValueError:
            xml = None
    if xml is None:
        raise FilmstripUnavailableError(f"task {rollout.task} has no MuJoCo model or drawing")
    return xml


def render_filmstrip(
    rollouts: Sequence[Rollout], every: int = EVERY, width: int | None = None, height: int = 120
) -> Filmstrip:
    """Each rollout's snapshots in a row (the first rollout on top), every rollout on its
    own stage's model and all through one fixed camera that frames every moving body
    over every rollout, so that the rows compare frame by frame. ``width``: of a frame,
    by default as wide as the scene needs (``height`` to 3 x ``height``)."""
    import mujoco

    if not rollouts:
        raise ValueError("no rollout to render")
    models = [mujoco.MjModel.from_xml_string(_display_xml(r)) for r in rollouts]
    steps = snapshot_steps(max(len(r.qpos) for r in rollouts), every)
    camera, aspect = _camera(models, rollouts)
    width = width if width is not None else round(height * aspect / 2) * 2
    for model in models:
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    rows = []
    with _LOCK:
        context = _gl_context(width, height)
        try:
            context.make_current()
            for model, r in zip(models, rollouts, strict=True):
                rows.append(_render_row(model, r, steps, camera, width, height))
        finally:
            context.free()
    gap = np.full((height, 2, 3), 255, np.uint8)  # a white line between frames ...
    lines = [
        np.concatenate([x for image in row for x in (image, gap)][:-1], axis=1) for row in rows
    ]
    sep = np.full((4, lines[0].shape[1], 3), 255, np.uint8)  # ... and between rows
    strip = np.concatenate([x for line in lines for x in (line, sep)][:-1], axis=0)
    return Filmstrip(png_bytes(strip), steps, width, height)


def _render_row(
    model: Any, rollout: Rollout, steps: Sequence[int], camera: Any, width: int, height: int
) -> list[np.ndarray]:
    import mujoco

    data = mujoco.MjData(model)
    scene = mujoco.MjvScene(model, maxgeom=max(1000, 2 * model.ngeom))
    # no shadows and no floor reflection: each is another pass of the scene, and Mesa
    # draws them on the CPU (issue 41 §2: 30 frames of two rows 3.5 s -> 1.6 s here, the
    # bodies and the floor's grid drawn as before)
    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    option, perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
    mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
    try:
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, mjr)
        rect = mujoco.MjrRect(0, 0, width, height)
        images = []
        for t in steps:
            data.qpos[:] = rollout.qpos[min(t, len(rollout.qpos) - 1)]  # the end stays
            mujoco.mj_forward(model, data)
            mujoco.mjv_updateScene(
                model, data, option, perturb, camera, mujoco.mjtCatBit.mjCAT_ALL, scene
            )
            mujoco.mjr_render(rect, scene, mjr)
            rgb = np.empty((height, width, 3), np.uint8)
            mujoco.mjr_readPixels(rgb, None, rect, mjr)
            images.append(np.flipud(rgb))  # OpenGL's rows run bottom-up
        return images
    finally:
        mjr.free()


def _gl_context(width: int, height: int) -> object:
    """An offscreen OpenGL context for MuJoCo: ``$MUJOCO_GL``'s backend, else EGL, else
    OSMesa (headless). Chosen here rather than through ``mujoco.Renderer``, which fixes
    its backend when ``mujoco`` is first imported, maybe before ``MUJOCO_GL`` was set."""
    import os

    wanted = os.environ.get("MUJOCO_GL", "").lower()
    order = [b for b in (wanted, "egl", "osmesa") if b in ("egl", "osmesa", "glfw")]
    problems = []
    for backend in dict.fromkeys(order):
        try:
            if backend == "egl":
                from mujoco.egl import GLContext
            elif backend == "osmesa":
                from mujoco.osmesa import GLContext  # type: ignore[no-redef]
            else:
                from mujoco.glfw import GLContext  # type: ignore[no-redef]
            return GLContext(width, height)
        except Exception as exc:  # this backend is not there: try the next
            problems.append(f"{backend}: {type(exc).__name__}: {exc}")
    raise FilmstripUnavailableError(
        "MuJoCo's offscreen rendering found no OpenGL backend (" + "; ".join(problems) + ")"
    )


def _camera(models: Sequence[Any], rollouts: Sequence[Rollout]) -> tuple[Any, float]:
    """A free camera in front (−y), slightly above (a flat scene: from above), framing
    every moving body's geoms (centre ± bounding radius) over every rollout, and the
    frame's aspect ratio (width / height) that fits them."""
    import mujoco

    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for m, r in zip(models, rollouts, strict=True):
        d = mujoco.MjData(m)
        moving = np.array([m.body_weldid[m.geom_bodyid[g]] != 0 for g in range(m.ngeom)], bool)
        moving &= m.geom_type != mujoco.mjtGeom.mjGEOM_PLANE
        if not moving.any():
            moving = m.geom_type != mujoco.mjtGeom.mjGEOM_PLANE
        radius = m.geom_rbound[moving][:, None]
        for t in np.unique(np.linspace(0, len(r.qpos) - 1, min(len(r.qpos), 50)).astype(int)):
            d.qpos[:] = r.qpos[t]
            mujoco.mj_kinematics(m, d)
            xpos = d.geom_xpos[moving]
            lo = np.minimum(lo, (xpos - radius).min(axis=0))
            hi = np.maximum(hi, (xpos + radius).max(axis=0))
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = (lo + hi) / 2
    extent = np.maximum(hi - lo, 0.05)
    camera.azimuth = 90.0  # from −y, looking along +y
    if extent[1] > 2 * extent[2]:  # a flat scene (the Reacher, in x-y): from above
        camera.elevation = -70.0
        across, up, depth = extent[0], extent[1], extent[2]
    else:  # an upright one (the cartpoles, the pendulum, in x-z): from the front
        camera.elevation = -8.0
        across, up, depth = extent[0], extent[2], extent[1]
    aspect = float(np.clip(across / up, 1.0, 3.0))  # frames as wide as the scene, to 3:1
    tan = np.tan(np.radians(float(models[0].vis.global_.fovy)) / 2)
    camera.distance = 1.15 * max(up / (2 * tan), across / (2 * tan * aspect)) + depth / 2
    return camera, aspect


def png_bytes(image: np.ndarray) -> bytes:
    """(H, W, 3) uint8 as a PNG (8-bit RGB, no filtering), standard library only."""
    h, w, _ = image.shape
    raw = b"".join(b"\x00" + image[row].tobytes() for row in range(h))

    def chunk(kind: bytes, body: bytes) -> bytes:
        return (
            struct.pack(">I", len(body))
            + kind
            + body
            + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
        )

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )
