"""A height-field of an :class:`~flexrl_core.inspection.Surface` in the 3D scene beside
its copy (thesis §9-1, Figs. 5-1, 5-4), coloured by height, with a box, labelled axes,
ticks and a colour bar (:class:`SurfacePlot`).
"""

from __future__ import annotations

import io

import numpy as np
import trimesh
import viser

from flexrl_app.viewer.scene import Target
from flexrl_core.inspection import Surface

# -- surfaces -----------------------------------------------------------------------------
# matplotlib's viridis at 0, 1/4, 1/2, 3/4, 1: dark = low, yellow = high
_VIRIDIS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float
)
_INK = (40, 40, 40)
COLOR_BAR_STEPS = 24


def colormap(u: np.ndarray) -> np.ndarray:
    """Values in [0, 1] -> (…, 3) uint8 viridis colours."""
    u = np.clip(np.nan_to_num(u, nan=0.0), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    i = np.minimum(u.astype(int), len(_VIRIDIS) - 2)
    f = (u - i)[..., None]
    return ((1 - f) * _VIRIDIS[i] + f * _VIRIDIS[i + 1]).round().astype(np.uint8)


def _fmt(v: float) -> str:
    return f"{v:.3g}"


class SurfacePlot:
    """A surface drawn as a coloured height field in a ``size`` x ``size`` x ``size/2``
    box whose corner sits at ``origin``; axes labelled with the entry names and ticked at
    both ends, z in the box's height (``z_range``, or the data's own range), and a colour
    bar beside the box that maps the colours back to z."""

    def __init__(self, server: Target, name: str, origin: np.ndarray, size: float):
        self.server, self.name, self.size = server, name, float(size)
        self.height = self.size / 2
        self.surface: Surface | None = None
        self.z_range: tuple[float, float] = (0.0, 1.0)
        W, H = self.size, self.height
        self.frame = server.scene.add_frame(name, position=tuple(origin), show_axes=False)
        self.mesh: viser.GlbHandle | None = None
        self.grid_lines: viser.LineSegmentsHandle | None = None
        box = np.array(
            [
                [[0, 0, 0], [W, 0, 0]],
                [[0, 0, 0], [0, W, 0]],
                [[0, 0, 0], [0, 0, H]],
                [[W, 0, 0], [W, W, 0]],
                [[0, W, 0], [W, W, 0]],
                [[W, 0, 0], [W, 0, H]],
                [[0, W, 0], [0, W, H]],
            ],
            dtype=np.float32,
        )
        self.axes = server.scene.add_line_segments(
            f"{name}/axes", box, _INK, thickness=2.0, thickness_units="screen"
        )
        # (position, anchor, font scale): axis names, ticks at both ends, a title above
        spots = {
            "x": ((W / 2, -0.06 * W, 0), "top-center", 0.9),
            "y": ((1.04 * W, W / 2, 0), "center-left", 0.9),
            "z": ((0, W, 1.08 * H), "bottom-center", 0.9),
            "title": ((W / 2, -0.2 * W, 0), "top-center", 1.0),  # in front, under x
            "x0": ((0, -0.02 * W, 0), "top-center", 0.8),
            "x1": ((W, -0.02 * W, 0), "top-center", 0.8),
            "y0": ((1.02 * W, 0, 0), "center-left", 0.8),
            "y1": ((1.02 * W, W, 0), "center-left", 0.8),
            "z0": ((-0.02 * W, W, 0), "center-right", 0.8),
            "z1": ((-0.02 * W, W, H), "center-right", 0.8),
        }
        self.labels = {
            key: server.scene.add_label(
                f"{name}/{key}", "", position=pos, anchor=anchor, font_screen_scale=scale
            )
            for key, (pos, anchor, scale) in spots.items()
        }
        self.marker = server.scene.add_icosphere(
            f"{name}/marker", radius=0.025 * W, color=(230, 60, 50), visible=False
        )
        # the colour bar: upright right of the box's back corner, as tall as the box,
        # ticked at its ends and middle (the height field's colours, dark = low)
        bar_x, bar_y = 1.22 * W, 1.08 * W
        u = np.linspace(0.0, 1.0, COLOR_BAR_STEPS + 1)
        seg = np.stack([u[:-1], u[1:]], axis=1) * H  # (N, 2) heights
        bar = np.zeros((COLOR_BAR_STEPS, 2, 3), np.float32)
        bar[..., 0], bar[..., 1], bar[..., 2] = bar_x, bar_y, seg
        mid = colormap((u[:-1] + u[1:]) / 2)  # (N, 3)
        self.color_bar = server.scene.add_line_segments(
            f"{name}/color_bar",
            bar,
            np.repeat(mid[:, None, :], 2, axis=1),
            thickness=14.0,
            thickness_units="screen",
        )
        for key, frac in (("c0", 0.0), ("c_mid", 0.5), ("c1", 1.0)):
            self.labels[key] = server.scene.add_label(
                f"{name}/{key}",
                "",
                position=(bar_x + 0.06 * W, bar_y, frac * H),
                anchor="center-left",
                font_screen_scale=0.8,
            )

    def vertices(self, surface: Surface, z_range: tuple[float, float]) -> np.ndarray:
        """(ny, nx, 3) positions in the plot's frame."""
        xs, ys = surface.x_values, surface.y_values
        u = (xs - xs[0]) / (xs[-1] - xs[0])
        v = (ys - ys[0]) / (ys[-1] - ys[0])
        zlo, zhi = z_range
        w = (np.clip(surface.z, zlo, zhi) - zlo) / (zhi - zlo)
        U, V = np.meshgrid(u, v)
        return np.stack([U * self.size, V * self.size, w * self.height], axis=-1)

    def draw(
        self, surface: Surface, z_range: tuple[float, float] | None = None, title: str = ""
    ) -> None:
        if z_range is None:
            lo, hi = float(np.nanmin(surface.z)), float(np.nanmax(surface.z))
            if not hi - lo > 1e-9 * max(1.0, abs(hi)):  # flat: centre it
                lo, hi = lo - 0.5, hi + 0.5
            z_range = (lo, hi)
        self.surface, self.z_range = surface, z_range
        verts = self.vertices(surface, z_range)  # (ny, nx, 3)
        ny, nx = verts.shape[:2]
        colors = colormap((verts[..., 2] / self.height).ravel())
        glb = _height_field_glb(verts.reshape(-1, 3), ny, nx, colors)
        lines = _grid_lines(verts, lift=0.002 * self.size)
        with self.server.atomic():
            if self.grid_lines is not None and self.grid_lines.points.shape != lines.shape:
                self.grid_lines.remove()  # another grid size: new segments, new colours
                self.grid_lines = None
            if self.mesh is None:
                self.mesh = self.server.scene.add_glb(f"{self.name}/mesh", glb)
            else:
                self.mesh.glb_data = glb
            if self.grid_lines is None:
                self.grid_lines = self.server.scene.add_line_segments(
                    f"{self.name}/grid",
                    lines,
                    (30, 30, 30),
                    thickness=1.0,
                    thickness_units="screen",
                )
            else:
                self.grid_lines.points = lines
            xs, ys = surface.x_values, surface.y_values
            texts = {
                "x": surface.x_name,
                "y": surface.y_name,
                "z": surface.z_name,
                "title": title,
                "x0": _fmt(xs[0]),
                "x1": _fmt(xs[-1]),
                "y0": _fmt(ys[0]),
                "y1": _fmt(ys[-1]),
                "z0": _fmt(z_range[0]),
                "z1": _fmt(z_range[1]),
                "c0": _fmt(z_range[0]),
                "c_mid": _fmt((z_range[0] + z_range[1]) / 2),
                "c1": _fmt(z_range[1]),
            }
            for key, text in texts.items():
                self.labels[key].text = text

    def mark(self, x: float | None, y: float | None) -> None:
        """Put the marker on the surface at state (x, y), e.g. the replay frame's; hide it
        when there is none or it lies outside the grid."""
        s = self.surface
        if s is None or x is None or y is None:
            self.marker.visible = False
            return
        xs, ys = s.x_values, s.y_values
        if not (xs[0] <= x <= xs[-1] and ys[0] <= y <= ys[-1]):
            self.marker.visible = False
            return
        z = _bilinear(s, x, y)
        zlo, zhi = self.z_range
        u, v = (x - xs[0]) / (xs[-1] - xs[0]), (y - ys[0]) / (ys[-1] - ys[0])
        w = (np.clip(z, zlo, zhi) - zlo) / (zhi - zlo)
        self.marker.position = (u * self.size, v * self.size, w * self.height)
        self.marker.visible = True

    def remove(self) -> None:
        self.frame.remove()  # and every child


def _height_field_glb(vertices: np.ndarray, ny: int, nx: int, colors: np.ndarray) -> bytes:
    """A two-sided triangulated grid with per-vertex colours, as GLB bytes."""
    idx = np.arange(ny * nx).reshape(ny, nx)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    n = len(vertices)
    # the back side on its own vertices, so that each side gets its own normals
    both = np.concatenate([vertices, vertices])
    faces = np.concatenate([faces, faces[:, ::-1] + n])
    rgba = np.concatenate([colors, np.full((len(colors), 1), 255, np.uint8)], axis=1)
    mesh = trimesh.Trimesh(both, faces, vertex_colors=np.concatenate([rgba, rgba]), process=False)
    with io.BytesIO() as buffer:
        mesh.export(buffer, file_type="glb")
        return buffer.getvalue()


def _grid_lines(verts: np.ndarray, lift: float, lines: int = 8) -> np.ndarray:
    """(N, 2, 3) polylines along every few grid rows and columns, just above the surface."""
    ny, nx = verts.shape[:2]
    rows = np.unique(np.linspace(0, ny - 1, lines + 1).round().astype(int))
    cols = np.unique(np.linspace(0, nx - 1, lines + 1).round().astype(int))
    lifted = verts + np.array([0.0, 0.0, lift])
    segs = [np.stack([lifted[j, :-1], lifted[j, 1:]], axis=1) for j in rows]
    segs += [np.stack([lifted[:-1, i], lifted[1:, i]], axis=1) for i in cols]
    return np.concatenate(segs).astype(np.float32)


def _bilinear(s: Surface, x: float, y: float) -> float:
    xs, ys = s.x_values, s.y_values
    i = int(np.clip(np.searchsorted(xs, x) - 1, 0, len(xs) - 2))
    j = int(np.clip(np.searchsorted(ys, y) - 1, 0, len(ys) - 2))
    fx = (x - xs[i]) / (xs[i + 1] - xs[i])
    fy = (y - ys[j]) / (ys[j + 1] - ys[j])
    z = s.z
    return float(
        (1 - fy) * ((1 - fx) * z[j, i] + fx * z[j, i + 1])
        + fy * ((1 - fx) * z[j + 1, i] + fx * z[j + 1, i + 1])
    )


__all__ = ["COLOR_BAR_STEPS", "SurfacePlot", "colormap"]
