"""Contact sheets: a grid of shaded scene renders (matplotlib, headless), to look at what the policy trains on."""

from __future__ import annotations

import math
import os

import numpy as np

from .scene import Scene


def _decimate(vertices: np.ndarray, faces: np.ndarray, albedo: np.ndarray, max_faces: int):
    """Vertex-clustering decimation for the preview only (dense scans): snap vertices to a grid, drop collapsed
    triangles. Coarsens the grid until at most ``max_faces`` remain."""
    ext = float(np.ptp(vertices, axis=0).max()) or 1.0
    cells = 256
    while len(faces) > max_faces and cells >= 8:
        q = np.round(vertices / (ext / cells)).astype(np.int64)
        _, inv = np.unique(q, axis=0, return_inverse=True)
        inv = inv.ravel()
        f = inv[faces]
        keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        if keep.sum() <= max_faces:
            sums = np.zeros((inv.max() + 1, 3))
            np.add.at(sums, inv, vertices)
            cnt = np.bincount(inv)[:, None]
            return sums / cnt, f[keep], albedo[keep]
        cells //= 2
    return vertices, faces, albedo


def _view_dirs(elev_deg: float, azim_deg: float) -> np.ndarray:
    e, a = np.radians(elev_deg), np.radians(azim_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def draw_scene(ax, vertices, faces, albedo, title: str = "", elev: float = 28.0, azim: float = -58.0,
               max_faces: int = 12000) -> None:
    """Draw one mesh on a 3D axes: back faces culled, grey = albedo x (ambient + Lambert) under a light near the
    viewer."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    v, f, alb = _decimate(np.asarray(vertices, np.float64), np.asarray(faces), np.asarray(albedo), max_faces)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    eye = _view_dirs(elev, azim)
    light = _view_dirs(elev + 25.0, azim + 35.0)
    front = n @ eye > 0
    shade = np.clip(alb[front] * (0.3 + 0.75 * np.clip(n[front] @ light, 0.0, 1.0)), 0.0, 1.0)
    rgb = np.repeat(shade[:, None], 3, 1)
    ax.add_collection3d(Poly3DCollection(tri[front], facecolors=rgb, edgecolors=rgb, linewidths=0.3))
    lo, hi = v.min(0), v.max(0)
    c, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-6)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(lo[2] + (hi[2] - lo[2]) / 2 - r, lo[2] + (hi[2] - lo[2]) / 2 + r)
    ax.set_proj_type("ortho")
    ax.set_box_aspect((1, 1, 1), zoom=1.2)
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)


def contact_sheet(scenes: list[Scene], out: str | os.PathLike, cols: int | None = None, tile: float = 2.6,
                  dpi: int = 110, max_faces: int = 12000, elev: float = 28.0, azim: float = -58.0) -> str:
    """Render ``scenes`` into one PNG grid at ``out`` (one tile per scene, titled with name and triangle count)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if not scenes:
        raise ValueError("contact_sheet: no scenes to render")
    cols = cols or max(1, math.ceil(math.sqrt(len(scenes))))
    rows = math.ceil(len(scenes) / cols)
    fig = plt.figure(figsize=(cols * tile, rows * tile), dpi=dpi)
    for i, s in enumerate(scenes):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        size = "x".join(f"{e:.1f}" for e in np.ptp(s.vertices, axis=0))
        draw_scene(ax, s.vertices, s.faces, s.face_albedo, f"{s.name}\n{s.num_triangles} tris, {size} m",
                   elev=elev, azim=azim, max_faces=max_faces)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1 - 0.12 / rows, wspace=0.02, hspace=0.12)
    out = os.fspath(out)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, facecolor="white")
    plt.close(fig)
    return out
