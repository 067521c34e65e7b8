"""Contact sheets: a grid of shaded scene renders (an orthographic z-buffer in numpy, laid out with headless
matplotlib), to look at what the policy trains on."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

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


@dataclass(frozen=True)
class View:
    """An orthographic view: unit vectors ``right``, ``up`` (image axes) and ``eye`` (towards the viewer); pixel
    (row i, col j) of a ``size`` x ``size`` image looks along -eye through ``right * x + up * y`` with
    ``x = centre[0] + (j + 0.5 - size / 2) * pixel`` and ``y = centre[1] - (i + 0.5 - size / 2) * pixel``."""

    right: np.ndarray
    up: np.ndarray
    eye: np.ndarray
    centre: np.ndarray
    pixel: float
    size: int


def fit_view(vertices: np.ndarray, elev: float, azim: float, size: int, margin: float = 0.04) -> View:
    """The view from (elev, azim) degrees (matplotlib's convention) that frames ``vertices`` in ``size`` pixels."""
    eye = _view_dirs(elev, azim)
    right = np.cross(-eye, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-9 else np.array([1.0, 0.0, 0.0])
    up = np.cross(right, -eye)
    xy = vertices @ np.column_stack([right, up])
    lo, hi = xy.min(0), xy.max(0)
    pixel = max(float((hi - lo).max()), 1e-9) * (1 + 2 * margin) / size
    return View(right, up, eye, (lo + hi) / 2, pixel, int(size))


def rasterize(vertices: np.ndarray, faces: np.ndarray, view: View, chunk: int = 1 << 22) -> np.ndarray:
    """[size, size] int64: the nearest face at each pixel centre (-1: background), by a z-buffer (exact
    visibility; a painter's sort of whole faces lets hidden faces, like a wall's top inside its roof, show)."""
    n = view.size
    xy = (vertices @ np.column_stack([view.right, view.up]) - view.centre) / view.pixel + n / 2
    col, row, depth = xy[:, 0], n - xy[:, 1], -(vertices @ view.eye)  # pixel coordinates; depth grows away
    tc, tr, td = col[faces], row[faces], depth[faces]
    c0 = np.clip(np.floor(tc.min(1) - 0.5), 0, n).astype(np.int64)
    c1 = np.clip(np.ceil(tc.max(1) - 0.5) + 1, 0, n).astype(np.int64)
    r0 = np.clip(np.floor(tr.min(1) - 0.5), 0, n).astype(np.int64)
    r1 = np.clip(np.ceil(tr.max(1) - 0.5) + 1, 0, n).astype(np.int64)
    w, h = np.maximum(c1 - c0, 0), np.maximum(r1 - r0, 0)
    zbuf = np.full(n * n, np.inf)
    ids = np.full(n * n, -1, np.int64)
    count = w * h  # candidate pixels of each face
    ends = np.cumsum(count)
    start = 0
    while start < len(faces):  # (face, pixel) candidates in chunks of about ``chunk``
        base = int(ends[start - 1]) if start else 0
        stop = max(int(np.searchsorted(ends, base + chunk)), start + 1)
        fi = np.repeat(np.arange(start, stop), count[start:stop])
        k = np.arange(len(fi)) - np.repeat(ends[start:stop] - count[start:stop] - base, count[start:stop])
        pc, pr = c0[fi] + k % np.maximum(w[fi], 1) + 0.5, r0[fi] + k // np.maximum(w[fi], 1) + 0.5
        (ac, bc, cc), (ar, br, cr) = tc[fi].T, tr[fi].T
        area = (bc - ac) * (cr - ar) - (br - ar) * (cc - ac)
        with np.errstate(divide="ignore", invalid="ignore"):
            l1 = ((pc - ac) * (cr - ar) - (pr - ar) * (cc - ac)) / area
            l2 = ((bc - ac) * (pr - ar) - (br - ar) * (pc - ac)) / area
        l0 = 1 - l1 - l2
        inside = (np.abs(area) > 1e-12) & (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
        z = (l0 * td[fi, 0] + l1 * td[fi, 1] + l2 * td[fi, 2])[inside]
        pix = ((pr[inside] - 0.5) * n + pc[inside] - 0.5).astype(np.int64)
        start = stop
        if not len(pix):
            continue
        order = np.lexsort((z, pix))  # per pixel, nearest first
        first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
        closer = first[z[first] < zbuf[pix[first]]]
        zbuf[pix[closer]] = z[closer]
        ids[pix[closer]] = fi[inside][closer]
    return ids.reshape(n, n)


def render(vertices, faces, albedo, elev: float = 28.0, azim: float = -58.0, size: int = 256,
           max_faces: int = 12000) -> tuple[np.ndarray, np.ndarray, View]:
    """Orthographic, z-buffered render of one mesh: grey = albedo x (ambient + Lambert, two-sided) under a light
    near the viewer. Returns (image [size, size] in [0, 1], white background; face index [size, size], -1 for the
    background, into the faces drawn (decimated above ``max_faces``); the view)."""
    v, f, alb = _decimate(np.asarray(vertices, np.float64), np.asarray(faces), np.asarray(albedo), max_faces)
    view = fit_view(v, elev, azim, size)
    ids = rasterize(v, f, view)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    n *= np.where(n @ view.eye < 0, -1.0, 1.0)[:, None]  # the side facing the viewer (open meshes, scans)
    light = _view_dirs(elev + 25.0, azim + 35.0)
    shade = np.clip(alb * (0.3 + 0.75 * np.clip(n @ light, 0.0, 1.0)), 0.0, 1.0)
    return np.where(ids >= 0, shade[np.maximum(ids, 0)], 1.0), ids, view


def draw_scene(ax, vertices, faces, albedo, title: str = "", elev: float = 28.0, azim: float = -58.0,
               max_faces: int = 12000, size: int = 256, supersample: int = 2) -> None:
    """Draw one mesh on a 2D axes: ``render`` at ``supersample`` x ``size`` pixels, averaged down (antialiasing)."""
    img, _, _ = render(vertices, faces, albedo, elev, azim, size * supersample, max_faces)
    img = img.reshape(size, supersample, size, supersample).mean((1, 3))
    ax.imshow(img, cmap="gray", vmin=0.0, vmax=1.0, interpolation="antialiased")
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)


SHEET_NAME = "scenes.png"  # the file a contact sheet gets inside a folder given as ``out``


def sheet_path(out: str | os.PathLike) -> str:
    """The file ``contact_sheet`` writes for ``out``: an existing folder, or a path ending in a separator, gets
    ``scenes.png`` inside it; a name without a suffix gets ``.png``; any other suffix must be a format matplotlib can
    write. ``ValueError`` naming ``out`` otherwise, or where a file stands in the way of its folder."""
    from ..cli import file_in_the_way, image_path

    text = os.fspath(out)
    path = Path(text)
    if path.is_dir() or text.endswith((os.sep, "/")):
        path = path / SHEET_NAME
    path = Path(image_path(str(path), shown=text))  # .png added to a name without a suffix
    if path.is_dir():
        raise ValueError(f"{text}: {path} is a folder, not a file that a contact sheet can be written to")
    above = file_in_the_way(str(path.parent))  # the nearest of its folders that exists must be one
    if above is not None:
        raise ValueError(f"{text}: {above} is a file, not a folder")
    return os.fspath(path)


def contact_sheet(scenes: list[Scene], out: str | os.PathLike, cols: int | None = None, tile: float = 2.6,
                  dpi: int = 110, max_faces: int = 12000, elev: float = 28.0, azim: float = -58.0) -> str:
    """Render ``scenes`` into one image grid (one tile per scene, titled with name and triangle count) at
    ``sheet_path(out)``, checked before rendering, and return that path."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if not scenes:
        raise ValueError("contact_sheet: no scenes to render")
    if cols is not None and cols < 1:
        raise ValueError(f"contact_sheet: cols={cols}: must be >= 1")
    out = sheet_path(out)
    cols = cols or max(1, math.ceil(math.sqrt(len(scenes))))
    rows = math.ceil(len(scenes) / cols)
    fig = plt.figure(figsize=(cols * tile, rows * tile), dpi=dpi)
    for i, s in enumerate(scenes):
        ax = fig.add_subplot(rows, cols, i + 1)
        size = "x".join(f"{e:.1f}" for e in np.ptp(s.vertices, axis=0))
        draw_scene(ax, s.vertices, s.faces, s.face_albedo, f"{s.name}\n{s.num_triangles} tris, {size} m",
                   elev=elev, azim=azim, max_faces=max_faces, size=int(tile * dpi * 0.88))
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1 - 0.12 / rows, wspace=0.02, hspace=0.12)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, facecolor="white")
    plt.close(fig)
    return out
