"""Building blocks of the procedural structures (``structures.py``): closed convex bodies in metres, z-up.

Every helper returns ``Part``s built from the primitives of ``parts.py`` (prism, box, hull), so that each body is
closed and outward-facing. Stacked bodies overlap a few centimetres (``SINK``) so that the faces where they meet lie
strictly inside one of them and are dropped from the ground truth as buried.
"""

from __future__ import annotations

import numpy as np

from .parts import Part, box, hull, prism, ring
from .shapes import _cap, _circle

SINK = 0.05  # metres a body reaches into the one it stands on


class Palette:
    """Grey albedos of one structure: walls, roofs, trim (columns, cornices), openings (windows, doors, arches)."""

    def __init__(self, rng: np.random.Generator):
        self.wall = float(rng.uniform(0.62, 0.9))
        self.roof = float(rng.uniform(0.18, 0.42))
        self.trim = float(rng.uniform(0.8, 0.97))
        self.opening = float(rng.uniform(0.05, 0.15))
        self.stone = float(rng.uniform(0.45, 0.7))


def rect(x0, y0, x1, y1) -> np.ndarray:
    """The rectangle [x0, x1] x [y0, y1] as 4 counter-clockwise corners."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)


def windowed(corners, z0: float, z1: float, pal: Palette, label: str, bay: float = 2.6, bands=(), win_frac=0.45,
             wall: float | None = None) -> Part:
    """Prism over the convex polygon ``corners`` [n, 2] from z0 to z1 whose sides are split into bays of about
    ``bay`` metres (pier | window | pier); the window cells of each band (za, zb) in ``bands`` get the opening
    albedo (sides shorter than 1.4 m stay plain)."""
    corners = np.asarray(corners, np.float64)
    wall = pal.wall if wall is None else wall
    lengths = np.linalg.norm(np.roll(corners, -1, 0) - corners, axis=1)
    breaks, kinds = [], []
    for length in lengths:
        nb = max(1, int(round(length / bay)))
        b = length / nb
        if b < 1.4 or not bands:
            breaks.append(np.zeros(0))
            kinds.append(np.zeros(1, bool))
            continue
        pier = b * (1.0 - win_frac) / 2
        pos = np.array([(j * b + pier, (j + 1) * b - pier) for j in range(nb)]).ravel()
        inner = np.unique(np.concatenate([pos, np.arange(1, nb) * b]))
        breaks.append(inner / length)
        mid = (np.concatenate([[0.0], inner]) + np.concatenate([inner, [length]])) / 2
        kinds.append(np.abs(mid % b - b / 2) < b / 2 - pier)
    pts, _ = ring(corners, breaks)
    win_col = np.concatenate(kinds)
    z = sorted({z0, z1, *[v for band in bands for v in band if z0 < v < z1]})
    mids = (np.array(z[:-1]) + np.array(z[1:])) / 2
    win_row = np.array([any(za <= m <= zb for za, zb in bands) for m in mids], bool)
    cell = np.where(win_col[:, None] & win_row[None, :], pal.opening, wall).astype(np.float32)
    return prism(pts, z, cell, wall, wall, label)


def storey_bands(z0: float, z1: float, storey: float, sill: float = 0.9, win_h: float = 1.3) -> list:
    """Window bands (za, zb) of the storeys between z0 and z1 that have room for a window."""
    out, z = [], z0
    while z + sill + win_h + 0.25 <= z1:
        out.append((z + sill, z + sill + win_h))
        z += storey
    return out


def gable(x0, y0, x1, y1, zb: float, rise: float, pal: Palette, label: str = "roof", over: float = 0.3,
          axis: int = 0) -> Part:
    """Gable roof solid over [x0, x1] x [y0, y1] (plus ``over`` on every side) from zb, the ridge along ``axis``."""
    x0, y0, x1, y1 = x0 - over, y0 - over, x1 + over, y1 + over
    base = [[x0, y0, zb], [x1, y0, zb], [x1, y1, zb], [x0, y1, zb]]
    if axis == 0:
        ridge = [[x0, (y0 + y1) / 2, zb + rise], [x1, (y0 + y1) / 2, zb + rise]]
    else:
        ridge = [[(x0 + x1) / 2, y0, zb + rise], [(x0 + x1) / 2, y1, zb + rise]]
    return hull(base + ridge, label, side=pal.wall, up=pal.roof, down=pal.trim)


def pyramid(corners, zb: float, apex_h: float, pal: Palette, label: str = "roof", albedo: float | None = None) -> Part:
    """Pyramid (spire, tower roof) over the convex polygon ``corners`` [n, 2] from zb, apex ``apex_h`` above."""
    c = np.asarray(corners, np.float64)
    a = pal.roof if albedo is None else albedo
    pts = np.vstack([np.column_stack([c, np.full(len(c), zb)]), [[*c.mean(0), zb + apex_h]]])
    return hull(pts, label, side=a, up=a, down=pal.trim)


def frustum(cx, cy, r0: float, r1: float, z0: float, z1: float, n: int, albedo: float, label: str,
            phase: float = 0.0) -> Part:
    """Tapering n-gon (chimney stack, lighthouse shaft): radius r0 at z0 to r1 at z1."""
    lo = np.column_stack([_circle(cx, cy, r0, n, phase), np.full(n, z0)])
    hi = np.column_stack([_circle(cx, cy, r1, n, phase), np.full(n, z1)])
    return hull(np.vstack([lo, hi]), label, side=albedo, up=albedo, down=albedo)


def drum(cx, cy, r: float, z0: float, z1: float, n: int, albedo: float, label: str, phase: float = 0.0) -> Part:
    """Vertical n-gon prism (column shaft, rotunda drum, tank)."""
    return prism(_circle(cx, cy, r, n, phase), [z0, z1], albedo, albedo, albedo, label)


def dome(cx, cy, r: float, z0: float, h: float, n: int, albedo: float, label: str = "dome") -> Part:
    """Half-ellipsoid dome of radius r and height h on z0."""
    part = _cap(cx, cy, r, z0, h, n, albedo, "dome")
    return Part(part.vertices, part.faces, part.albedo, label)


def column(x, y, r: float, z0: float, z1: float, pal: Palette, capital: bool = True) -> list[Part]:
    """A column: a 10-gon shaft and, optionally, a square abacus on top (both trim albedo)."""
    parts = [drum(x, y, r, z0, z1, 10, pal.trim, "column")]
    if capital:
        a = 1.35 * r
        parts.append(box([x - a, y - a, z1 - 0.18], [x + a, y + a, z1 + 0.02], pal.trim, "column"))
    return parts


def colonnade_ring(x0, y0, x1, y1, nx: int, ny: int) -> np.ndarray:
    """[C, 2] column positions on the perimeter of [x0, x1] x [y0, y1]: nx per long side, ny per short side (the
    corners shared)."""
    xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
    pts = [(x, y) for x in xs for y in (y0, y1)] + [(x, y) for y in ys[1:-1] for x in (x0, x1)]
    return np.array(pts, np.float64)


def barrel_vault(x0, y0, x1, y1, zb: float, rise: float, albedo: float, label: str = "roof", n: int = 10) -> Part:
    """Barrel vault along x over [x0, x1] x [y0, y1]: a half-ellipse of height ``rise`` extruded, on zb."""
    a = np.linspace(0, np.pi, n + 1)
    yc, half = (y0 + y1) / 2, (y1 - y0) / 2
    arc = np.column_stack([yc + half * np.cos(a), zb + rise * np.sin(a)])
    pts = [[x, y, z] for x in (x0, x1) for y, z in arc]
    return hull(pts, label, side=albedo, up=albedo, down=albedo)
