"""Procedural structures that do not look like the houses: churches, rotundas, temples, slim towers and chimneys,
gates, compounds of several buildings and low wide halls (the splits ``structures-train/val/test``).

Like houses, a structure is a set of closed, outward-facing convex bodies (interpenetrating, no union), so that the
ground truth can drop the buried pieces. Unlike houses, each seed draws its own fit box and placement:

- the fit box: footprints of 4-16 m per axis and heights of 3-7.5 m, by family (tall-and-thin towers, wide-and-low
  halls and compounds); the structure is drawn in metres to those proportions and scaled uniformly into the box;
- the placement: shifted off-centre by 0.5-3 m in a random direction (base at z = 0), the whole within
  ``PLACEMENT_RADIUS`` of the scene origin (a footprint too large for its shift is drawn smaller). The task turns
  each scene about its origin by a random yaw, so a scene inside that radius keeps ``CLEARANCE`` metres from the
  walls of the 20 x 20 x 10 m pose box for every yaw (and the 7.5 m height cap keeps 2.5 m below its ceiling).

``fit=None`` keeps the raw size in metres, centred; a fit box (x, y, z) caps the drawn box per axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from .houses import DEFAULT_FIT
from .parts import Assembly, Part, assemble, box, hull, prism, transform
from .shapes import _circle, _voussoirs
from .structures_parts import (
    SINK,
    Palette,
    barrel_vault,
    colonnade_ring,
    column,
    dome,
    drum,
    frustum,
    gable,
    pyramid,
    rect,
    storey_bands,
    windowed,
)

FAMILIES = ("church", "rotunda", "temple", "tower", "gate", "compound", "hall")
# Fit box ranges per family, metres: (x, y, z); the long side along x; None: y = x (round plans).
FIT_RANGES = {
    "church": ((10.0, 16.0), (5.0, 10.0), (5.5, 7.5)),
    "rotunda": ((7.0, 15.0), None, (4.5, 7.5)),
    "temple": ((8.0, 16.0), (5.0, 11.0), (3.5, 6.0)),
    "tower": ((4.0, 7.0), (4.0, 7.0), (6.0, 7.5)),
    "gate": ((6.0, 14.0), (4.0, 6.0), (4.0, 7.5)),
    "compound": ((10.0, 16.0), (8.0, 16.0), (3.0, 6.5)),
    "hall": ((11.0, 16.0), (7.0, 14.0), (3.0, 4.5)),
}
FOOTPRINT_RANGE = (4.0, 16.0)  # metres, every drawn fit box's x and y
HEIGHT_RANGE = (3.0, 7.5)  # metres, every drawn fit box's z
SHIFT_RANGE = (0.5, 3.0)  # metres, off-centre distance of the footprint centre
CLEARANCE = 2.5  # metres between a scene and the pose box walls, for every yaw
PLACEMENT_RADIUS = 10.0 - CLEARANCE  # metres: every vertex lies within this horizontal distance of the origin


@dataclass
class Structure:
    """A generated, placed structure: mesh, per-face albedo [F], its parts, and what the seed drew."""

    mesh: trimesh.Trimesh
    albedo: np.ndarray
    assembly: Assembly
    family: str
    seed: int
    scale: float  # placed = scale * raw + shift
    fit_box: tuple[float, float, float]  # metres, the drawn box the structure was fitted into
    shift: tuple[float, float]  # metres, the footprint centre (bounding-box centre in x, y)
    raw_size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    variant: str = ""

    def buried(self, points: np.ndarray, face_index: np.ndarray) -> np.ndarray:
        return self.assembly.buried(points, face_index)

    def as_meta(self) -> dict:
        return {"generator": "structure", "seed": self.seed, "family": self.family, "variant": self.variant,
                "fit_box_m": [round(v, 3) for v in self.fit_box], "shift_m": [round(v, 3) for v in self.shift],
                "raw_size_m": [round(v, 3) for v in self.raw_size]}


# --- families: each draws parts in metres, long axis x, roughly filling the box (fx, fy, h), centred, base z = 0 ---


def _church(rng, fx, fy, h, pal) -> tuple[list[Part], str]:
    u = rng.uniform
    wn = min(fy * u(0.5, 0.65), 9.0)
    eave = h * u(0.38, 0.5)
    t = min(wn * u(0.55, 0.8), 4.5)  # bell tower side
    x0 = -fx / 2
    apse_r = wn / 2 * u(0.6, 0.85) if rng.random() < 0.7 else 0.0
    x1 = fx / 2 - apse_r
    parts = [windowed(rect(x0 + t - 0.3, -wn / 2, x1, wn / 2), 0.0, eave, pal, "nave", bay=u(2.2, 3.0),
                      bands=[(1.2, eave - 0.6)], win_frac=u(0.3, 0.45))]
    rise = min(wn / 2 * u(0.8, 1.2), h * 0.75 - eave)
    parts.append(gable(x0 + t - 0.3, -wn / 2, x1, wn / 2, eave - 0.1, rise, pal, over=0.25))
    if apse_r:
        a = np.linspace(-np.pi / 2, np.pi / 2, 9)
        half = np.column_stack([x1 - 0.2 + apse_r * np.cos(a), apse_r * np.sin(a)])
        parts.append(prism(half, [0.0, eave * 0.85], pal.wall, pal.wall, pal.wall, "apse"))
        parts.append(pyramid(half * [1, 1.08] + [0.05, 0], eave * 0.85 - 0.1, apse_r * 0.7, pal, "apse"))
    variant = "spire"
    if rng.random() < 0.5:  # a transept crossing the nave
        wt = wn * u(0.6, 0.9)
        xc = x1 - wt / 2 - u(0.3, 1.5)
        parts.append(windowed(rect(xc - wt / 2, -fy / 2, xc + wt / 2, fy / 2), 0.0, eave - 0.3, pal, "transept",
                              bay=2.6, bands=[(1.2, eave - 0.9)], win_frac=0.35))
        parts.append(gable(xc - wt / 2, -fy / 2, xc + wt / 2, fy / 2, eave - 0.4, min(wt / 2, rise * 0.9), pal,
                           over=0.2, axis=1))
        variant = "spire+transept"
    ht = h * u(0.6, 0.72)
    ty = 0.0 if rng.random() < 0.7 else (wn / 2 - t / 2 + 0.3) * rng.choice([-1, 1])
    tc = rect(x0, ty - t / 2, x0 + t, ty + t / 2)
    parts.append(windowed(tc, 0.0, ht, pal, "bell_tower", bay=t, bands=[(ht - 1.6, ht - 0.4)], win_frac=0.5,
                          wall=pal.stone))
    if rng.random() < 0.75:  # a spire, else a low pyramid roof over the belfry
        n = int(rng.choice([4, 8]))  # a square spire on the tower's corners, or an octagonal one inside them
        r_spire = t / 2 * (np.sqrt(2.0) if n == 4 else 0.95)
        base = _circle(x0 + t / 2, ty, r_spire, n, np.pi / n)
        parts.append(pyramid(base, ht - 0.1, h - ht + 0.1, pal, "spire"))
    else:
        parts.append(pyramid(rect(x0 - 0.2, ty - t / 2 - 0.2, x0 + t + 0.2, ty + t / 2 + 0.2), ht - 0.1, t * 0.45,
                             pal, "spire"))
        variant = variant.replace("spire", "campanile")
    return parts, variant


def _portico(x_front, w, depth, zc, pal, n_col: int) -> list[Part]:
    """A temple front on the -x face at ``x_front``: columns on steps, an entablature and a pediment (y centred)."""
    parts = [box([x_front - depth, -w / 2, 0.0], [x_front + 0.3, w / 2, 0.35], pal.stone, "portico")]
    r = min(0.35, w / n_col * 0.22)
    for y in np.linspace(-w / 2 + r + 0.15, w / 2 - r - 0.15, n_col):
        parts += column(x_front - depth + r + 0.2, y, r, 0.35 - SINK, zc, pal)
    parts.append(box([x_front - depth, -w / 2, zc - 0.02], [x_front + 0.3, w / 2, zc + 0.5], pal.trim, "portico"))
    pts = [[x, y, zc + 0.48] for x in (x_front - depth - 0.1, x_front + 0.3) for y in (-w / 2 - 0.1, w / 2 + 0.1)]
    pts += [[x, 0.0, zc + 0.48 + w * 0.18] for x in (x_front - depth - 0.1, x_front + 0.3)]
    parts.append(hull(pts, "pediment", side=pal.trim, up=pal.roof, down=pal.trim))
    return parts


def _rotunda(rng, fx, fy, h, pal) -> tuple[list[Part], str]:
    u = rng.uniform
    variant = str(rng.choice(["plain", "peristyle", "portico"]))
    rd = fx / 2 * (u(0.6, 0.75) if variant != "plain" else u(0.85, 1.0))
    n = int(rng.choice([16, 20, 24]))
    hd = h * u(0.35, 0.5)
    dome_h = min(rd * u(0.6, 0.95), h - hd - 0.6)
    parts = [drum(0, 0, fx / 2 * (0.98 if variant == "plain" else 0.9), 0.0, 0.4, 2 * n, pal.stone, "plinth")]
    parts.append(windowed(_circle(0, 0, rd, n, np.pi / n), 0.4 - SINK, hd, pal, "drum", bay=2.0 * np.pi * rd / n,
                          bands=[(hd * 0.45, hd * 0.8)], win_frac=0.4))
    parts.append(drum(0, 0, rd + 0.15, hd - 0.1, hd + 0.25, n, pal.trim, "cornice", np.pi / n))
    parts.append(dome(0, 0, rd, hd + 0.2, dome_h, 2 * n, pal.roof))
    top = hd + 0.2 + dome_h
    if rng.random() < 0.7:  # a lantern on the dome
        rl = rd * u(0.12, 0.2)
        hl = min(h - top + 0.3, rl * 2.0)
        parts.append(drum(0, 0, rl, top - 0.4, top + hl * 0.5, 8, pal.trim, "lantern", np.pi / 8))
        parts.append(dome(0, 0, rl * 1.15, top + hl * 0.5 - 0.05, hl * 0.5, 16, pal.roof, "lantern"))
    if variant == "peristyle":
        rc = rd + (fx / 2 * 0.9 - rd) * 0.6
        k = int(rng.choice([12, 16, 20]))
        zc = hd * u(0.6, 0.85)
        cr = min(0.3, np.pi * rc / k * 0.25)
        for x, y in _circle(0, 0, rc, k):
            parts += column(x, y, cr, 0.4 - SINK, zc, pal, capital=False)
        ring_o, ring_i = _circle(0, 0, rc + cr + 0.15, k), _circle(0, 0, rc - cr - 0.15, k)
        for i in range(k):  # the entablature ring, one block per bay (a ring is not convex)
            j = (i + 1) % k
            pts = [[*p, z] for p in (ring_o[i], ring_o[j], ring_i[i], ring_i[j]) for z in (zc - 0.02, zc + 0.4)]
            parts.append(hull(pts, "entablature", side=pal.trim, up=pal.roof, down=pal.trim))
    elif variant == "portico":
        parts += _portico(-rd + 0.6, min(2 * rd * 0.8, fy * 0.8), fx / 2 - rd + 0.3, hd * 0.8, pal,
                          int(rng.choice([4, 6])))
    return parts, variant


def _temple(rng, fx, fy, h, pal) -> tuple[list[Part], str]:
    u = rng.uniform
    steps = int(rng.integers(2, 4))
    zs, parts = 0.0, []
    for k in range(steps):
        inset = 0.35 * k
        zs_next = zs + u(0.25, 0.4)
        parts.append(box([-fx / 2 + inset, -fy / 2 + inset, max(zs - SINK, 0.0)],
                         [fx / 2 - inset, fy / 2 - inset, zs_next], pal.stone, "podium"))
        zs = zs_next
    inset = 0.35 * steps
    x0, y0, x1, y1 = -fx / 2 + inset + 0.3, -fy / 2 + inset + 0.3, fx / 2 - inset - 0.3, fy / 2 - inset - 0.3
    rise = (y1 - y0) / 2 * u(0.22, 0.32)
    zc = min(h - rise - 0.9 - zs, (y1 - y0) * u(0.55, 0.8)) + zs
    r = min(0.45, (y1 - y0) / 5 * 0.3)
    variant = str(rng.choice(["peripteral", "prostyle"], p=[0.7, 0.3]))
    ny = int(rng.integers(4, 7))
    nx = max(3, int(round((x1 - x0) / ((y1 - y0) / (ny - 1)))) + 1)
    if variant == "peripteral":
        cols = colonnade_ring(x0 + r, y0 + r, x1 - r, y1 - r, nx, ny)
        ix, iy = min(1.6, 0.25 * (x1 - x0)), min(1.4, 0.25 * (y1 - y0))
        cella = rect(x0 + ix, y0 + iy, x1 - ix, y1 - iy)
    else:  # columns only across the front and a deep porch; the cella walls close the rest
        cols = np.array([(x0 + r, y) for y in np.linspace(y0 + r, y1 - r, ny)])
        cella = rect(x0 + (x1 - x0) * u(0.25, 0.35), y0 + 0.1, x1 - 0.1, y1 - 0.1)
    for x, y in cols:
        parts += column(x, y, r, zs - SINK, zc, pal)
    door = [(zs, min(zs + 2.4, zc - 0.3))]
    parts.append(windowed(cella, zs - SINK, zc + 0.02, pal, "cella", bay=(y1 - y0) * 0.6, bands=door, win_frac=0.3,
                          wall=pal.wall))
    parts.append(box([x0 - 0.1, y0 - 0.1, zc], [x1 + 0.1, y1 + 0.1, zc + 0.7], pal.trim, "entablature"))
    parts.append(gable(x0, y0, x1, y1, zc + 0.68, rise, pal, "pediment", over=0.15))
    return parts, variant


def _tower(rng, fx, fy, h, pal) -> tuple[list[Part], str]:
    u = rng.uniform
    variant = str(rng.choice(["campanile", "chimney", "lighthouse", "water_tower"]))
    parts: list[Part] = []
    if variant == "campanile":  # tapering square stages, a belfry and a pyramid cap
        s, z = min(fx, fy) * u(0.7, 0.9), 0.0
        cap = h * u(0.15, 0.25)
        stages = int(rng.integers(2, 4))
        for k in range(stages):
            z1 = (h - cap) * (k + 1) / stages
            band = [(z1 - 1.5, z1 - 0.5)] if k == stages - 1 else [(z + 0.8, z + 1.3)] if k else []
            parts.append(windowed(rect(-s / 2, -s / 2, s / 2, s / 2), max(z - SINK, 0.0), z1, pal, "tower", bay=s,
                                  bands=band, win_frac=0.4 if k < stages - 1 else 0.55, wall=pal.stone))
            parts.append(box([-s / 2 - 0.15, -s / 2 - 0.15, z1 - 0.2], [s / 2 + 0.15, s / 2 + 0.15, z1],
                             pal.trim, "cornice"))
            z, s = z1, s * u(0.8, 0.92)
        parts.append(pyramid(rect(-s / 2 - 0.2, -s / 2 - 0.2, s / 2 + 0.2, s / 2 + 0.2), z - 0.05, cap + 0.05, pal,
                             "spire"))
    elif variant == "chimney":  # a boiler house at the foot of a tall tapering stack
        hb = min(h * u(0.25, 0.4), 3.5)
        parts.append(windowed(rect(-fx / 2, -fy / 2, fx / 2 * u(0.1, 0.5), fy / 2), 0.0, hb, pal, "boiler_house",
                              bay=2.2, bands=storey_bands(0.0, hb, 3.0), win_frac=0.5))
        parts.append(gable(-fx / 2, -fy / 2, fx / 2 * 0.3, fy / 2, hb - 0.1, fy * 0.15, pal, over=0.1, axis=1))
        r0 = min(fx, fy) * u(0.14, 0.2)
        cx = fx / 2 - r0 - 0.1
        parts.append(frustum(cx, 0.0, r0, r0 * u(0.55, 0.75), 0.0, h - 0.4, 16, pal.stone, "stack"))
        parts.append(drum(cx, 0.0, r0 * 0.8, h - 0.55, h, 16, pal.opening, "stack"))
    elif variant == "lighthouse":
        r0 = min(fx, fy) * u(0.22, 0.3)
        hs = h * u(0.7, 0.78)
        parts.append(drum(0, 0, min(fx, fy) / 2, 0.0, 0.5, 16, pal.stone, "base"))
        parts.append(frustum(0, 0, r0, r0 * u(0.6, 0.75), 0.5 - SINK, hs, 16, pal.wall, "shaft"))
        rg = r0 * 0.95
        parts.append(drum(0, 0, rg, hs - 0.05, hs + 0.25, 16, pal.trim, "gallery"))
        rl = r0 * 0.5
        parts.append(windowed(_circle(0, 0, rl, 8, np.pi / 8), hs + 0.2, h * 0.92, pal, "lantern", bay=0.3,
                              bands=[(hs + 0.35, h * 0.9)], win_frac=0.7, wall=pal.trim))
        parts.append(dome(0, 0, rl * 1.2, h * 0.92 - 0.05, h * 0.08 + 0.05, 16, pal.roof, "lantern"))
    else:  # water tower: legs, a tank, a cone roof
        rt = min(fx, fy) / 2 * u(0.75, 0.95)
        zt = h * u(0.5, 0.6)
        ht = (h - zt) * u(0.5, 0.65)
        for x, y in _circle(0, 0, rt * 0.75, 4, np.pi / 4):
            parts.append(box([x - 0.2, y - 0.2, 0.0], [x + 0.2, y + 0.2, zt + SINK], pal.stone, "leg"))
        parts.append(drum(0, 0, rt * 0.2, 0.0, zt + SINK, 8, pal.stone, "riser"))
        parts.append(drum(0, 0, rt, zt, zt + ht, 20, pal.wall, "tank"))
        cone = np.vstack([np.column_stack([_circle(0, 0, rt + 0.15, 20), np.full(20, zt + ht - 0.05)]),
                          [[0, 0, h]]])
        parts.append(hull(cone, "roof", side=pal.roof, up=pal.roof, down=pal.trim))
    return parts, variant


def _gate(rng, fx, fy, h, pal) -> tuple[list[Part], str]:
    u = rng.uniform
    variant = str(rng.choice(["triumphal", "city_gate", "torii"]))
    parts: list[Part] = []
    d = fy * u(0.6, 0.9)
    if variant == "triumphal":  # one large arch, maybe two small ones, an attic on top
        n_open = int(rng.choice([1, 3]))
        span = fx * (u(0.3, 0.4) if n_open == 1 else u(0.25, 0.3))
        small = span * 0.55
        widths = [small, span, small] if n_open == 3 else [span]
        pier = (fx - sum(widths)) / (len(widths) + 1)
        za = h * u(0.68, 0.78)
        x = -fx / 2
        for k, w in enumerate(widths):
            zs = za - 0.6 - w / 2 - (0.0 if w == span else (span - w) * 0.8)
            parts.append(box([x, -d / 2, 0.0], [x + pier + 0.02, d / 2, za], pal.stone, "pier"))
            x += pier
            parts += _voussoirs(x + w / 2, zs, w / 2, 0.5, -d / 2 + 0.1, d / 2 - 0.1, int(rng.integers(7, 12)),
                                pal.trim)
            parts.append(box([x - 0.02, -d / 2, zs + w / 2 + 0.3], [x + w + 0.02, d / 2, za], pal.stone, "spandrel"))
            x += w
        parts.append(box([x - 0.02, -d / 2, 0.0], [fx / 2, d / 2, za], pal.stone, "pier"))
        parts.append(box([-fx / 2 - 0.2, -d / 2 - 0.2, za - 0.05], [fx / 2 + 0.2, d / 2 + 0.2, za + 0.3], pal.trim,
                         "cornice"))
        parts.append(box([-fx / 2 + 0.3, -d / 2 + 0.1, za + 0.25], [fx / 2 - 0.3, d / 2 - 0.1, h], pal.wall, "attic"))
    elif variant == "city_gate":  # two flanking towers, a walled passage with an arch, wall stubs
        t = min(fy, fx * 0.3) * u(0.8, 1.0)
        ht = h * u(0.85, 1.0)
        hw = h * u(0.55, 0.7)
        span = fx - 2 * t - u(1.0, 3.0)
        xt = span / 2 + t / 2
        round_towers = rng.random() < 0.5
        for s in (-1, 1):
            if round_towers:
                parts.append(windowed(_circle(s * xt, 0, t / 2, 12), 0.0, ht, pal, "tower", bay=1.0,
                                      bands=[(ht - 1.8, ht - 1.0)], win_frac=0.3, wall=pal.stone))
            else:
                parts.append(windowed(rect(s * xt - t / 2, -t / 2, s * xt + t / 2, t / 2), 0.0, ht, pal, "tower",
                                      bay=t / 2, bands=[(ht - 1.8, ht - 1.0)], win_frac=0.3, wall=pal.stone))
            for k in range(4):  # battlements
                a = k * np.pi / 2 + np.pi / 4
                bx, by = s * xt + 0.33 * t * np.cos(a), 0.33 * t * np.sin(a)
                parts.append(box([bx - 0.25, by - 0.25, ht - SINK], [bx + 0.25, by + 0.25, ht + 0.5], pal.stone,
                                 "merlon"))
        wall_d = t * 0.7
        zs = hw * u(0.3, 0.45)
        r = min(span / 2 * u(0.5, 0.7), hw - zs - 0.8)
        parts.append(box([-xt, -wall_d / 2, zs + r + 0.4], [xt, wall_d / 2, hw], pal.wall, "gate_wall"))
        for xa, xb in ((-xt, -r - 0.3), (r + 0.3, xt)):  # the wall beside the arch, up to its crown
            parts.append(box([xa, -wall_d / 2, 0.0], [xb, wall_d / 2, zs + r + 0.45], pal.wall, "gate_wall"))
        parts += _voussoirs(0.0, zs, r, 0.5, -wall_d / 2 - 0.05, wall_d / 2 + 0.05, 9, pal.trim)
        for xa, xb in ((-fx / 2, -xt), (xt, fx / 2)):  # wall stubs running off to the sides
            parts.append(box([xa, -0.4, 0.0], [xb, 0.4, hw * 0.6], pal.stone, "wall"))
    else:  # torii: two posts, a tie beam, a top lintel with overhang
        span = fx * u(0.5, 0.62)
        rp = min(0.45, fx * 0.04)
        for s in (-1, 1):
            parts.append(frustum(s * span / 2, 0.0, rp * 1.15, rp, 0.0, h - 0.6, 12, pal.opening, "post"))
            parts.append(drum(s * span / 2, 0.0, rp * 1.5, 0.0, 0.6, 12, pal.stone, "post"))
        zt = h * u(0.68, 0.76)
        parts.append(box([-span / 2 - rp * 2.5, -rp * 0.6, zt], [span / 2 + rp * 2.5, rp * 0.6, zt + 0.4],
                         pal.opening, "beam"))
        lin = [[x, y, z] for x in (-fx / 2, fx / 2) for y in (-rp * 1.4, rp * 1.4) for z in (h - 0.4, h)]
        lin += [[x, y, h - 0.65] for x in (-span / 2 - 0.4, span / 2 + 0.4) for y in (-rp, rp)]
        parts.append(hull(lin, "lintel", side=pal.opening, up=pal.roof, down=pal.opening))
        parts.append(box([-0.35, -rp * 0.5, zt + 0.35], [0.35, rp * 0.5, h - 0.5], pal.trim, "plaque"))
    return parts, variant


def _building(rng, x0, y0, x1, y1, hmax, pal, wall: float) -> list[Part]:
    """One small building of a compound: windowed walls and a gable, hip-like pyramid, shed or flat roof."""
    u = rng.uniform
    storeys = int(rng.integers(1, 3)) if hmax > 5.0 else 1
    eave = min(storeys * u(2.7, 3.1), hmax * 0.7)
    parts = [windowed(rect(x0, y0, x1, y1), 0.0, eave, pal, "building", bay=u(2.0, 3.0),
                      bands=storey_bands(0.0, eave, eave / storeys), win_frac=0.45, wall=wall)]
    roof = rng.choice(["gable", "pyramid", "flat"], p=[0.55, 0.25, 0.2])
    axis = 0 if x1 - x0 >= y1 - y0 else 1
    rise = min(hmax - eave, (min(x1 - x0, y1 - y0) / 2) * u(0.5, 0.9))
    if roof == "gable":
        parts.append(gable(x0, y0, x1, y1, eave - 0.1, rise, pal, over=0.25, axis=axis))
    elif roof == "pyramid":
        parts.append(pyramid(rect(x0 - 0.25, y0 - 0.25, x1 + 0.25, y1 + 0.25), eave - 0.1, rise, pal))
    else:
        parts.append(box([x0 - 0.15, y0 - 0.15, eave - 0.1], [x1 + 0.15, y1 + 0.15, eave + 0.3], pal.trim, "roof",
                         top=pal.roof))
    return parts


def _compound(rng, fx, fy, h, pal) -> tuple[list[Part], str]:
    """Buildings in the cells of a 2 x 2 or 3 x 2 site grid (one a silo or a small tower), maybe a low wall."""
    u = rng.uniform
    nx, ny = (3, 2) if fx > 12.5 and rng.random() < 0.6 else (2, 2)
    walled = rng.random() < 0.5
    m = 0.8 if walled else 0.0
    xs, ys = np.linspace(-fx / 2 + m, fx / 2 - m, nx + 1), np.linspace(-fy / 2 + m, fy / 2 - m, ny + 1)
    cells = [(i, j) for i in range(nx) for j in range(ny)]
    n_build = int(rng.integers(3, len(cells) + 1))
    keep = rng.permutation(len(cells))[:n_build]
    special = int(rng.integers(n_build)) if rng.random() < 0.6 else -1
    parts: list[Part] = []
    for k, c in enumerate(keep):
        i, j = cells[c]
        cx0, cx1, cy0, cy1 = xs[i], xs[i + 1], ys[j], ys[j + 1]
        gap = 0.6
        w, d = (cx1 - cx0 - gap) * u(0.6, 1.0), (cy1 - cy0 - gap) * u(0.6, 1.0)
        ox, oy = cx0 + gap / 2 + u(0, cx1 - cx0 - gap - w), cy0 + gap / 2 + u(0, cy1 - cy0 - gap - d)
        wall = float(np.clip(pal.wall + rng.normal(0, 0.06), 0.45, 0.95))
        if k == special:  # a silo: a drum under a cone
            r = min(w, d) / 2
            hs = h * u(0.75, 0.9)
            parts.append(drum(ox + w / 2, oy + d / 2, r, 0.0, hs, 16, wall, "silo"))
            cone = np.vstack([np.column_stack([_circle(ox + w / 2, oy + d / 2, r + 0.1, 16), np.full(16, hs - 0.05)]),
                              [[ox + w / 2, oy + d / 2, h]]])
            parts.append(hull(cone, "roof", side=pal.roof, up=pal.roof, down=pal.trim))
        else:
            parts += _building(rng, ox, oy, ox + w, oy + d, h * u(0.6, 1.0), pal, wall)
    variant = f"{n_build}_buildings"
    if walled:  # a low enclosure wall of 4 overlapping sides, a gap for the gate in the front
        t, hw = 0.3, u(1.0, 1.6)
        g = u(1.5, 3.0)
        x0, y0, x1, y1 = -fx / 2, -fy / 2, fx / 2, fy / 2
        for lo, hi in (((x0, y1 - t), (x1, y1)), ((x0, y0), (x0 + t, y1)), ((x1 - t, y0), (x1, y1)),
                       ((x0, y0), (-g / 2, y0 + t)), ((g / 2, y0), (x1, y0 + t))):
            parts.append(box([*lo, 0.0], [*hi, hw], pal.stone, "wall"))
        variant += "+wall"
    return parts, variant


def _hall(rng, fx, fy, h, pal) -> tuple[list[Part], str]:
    """A low wide hall: barrel-vaulted, saw-tooth or low-gabled, with loading doors and maybe a lean-to."""
    u = rng.uniform
    variant = str(rng.choice(["vault", "sawtooth", "gable"]))
    lean = rng.random() < 0.5
    wy = fy * (u(0.7, 0.8) if lean else 1.0)
    y0, y1 = -fy / 2, -fy / 2 + wy
    eave = h * u(0.5, 0.65)
    doors = [(0.0, min(eave - 0.4, 3.2))]
    parts = [windowed(rect(-fx / 2, y0, fx / 2, y1), 0.0, eave, pal, "hall", bay=u(3.5, 5.0), bands=doors,
                      win_frac=u(0.45, 0.6))]
    if variant == "vault":
        parts.append(barrel_vault(-fx / 2 - 0.2, y0 - 0.2, fx / 2 + 0.2, y1 + 0.2, eave - 0.1, h - eave + 0.1,
                                  pal.roof))
    elif variant == "sawtooth":  # sheds along x: a glazed vertical face and a roof slope each
        k = int(rng.integers(3, 6))
        xs = np.linspace(-fx / 2, fx / 2, k + 1)
        for a, b in zip(xs[:-1], xs[1:]):
            pts = [[x, y, eave - 0.1] for x in (a - 0.02, b + 0.02) for y in (y0, y1)]
            pts += [[b + 0.02, y, h] for y in (y0, y1)]
            part = hull(pts, "roof", side=pal.wall, up=pal.roof, down=pal.trim)
            tri = part.vertices[part.faces]
            normal_x = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 0]
            part.albedo[normal_x > 1e-9] = pal.opening  # the glazed face looks along +x
            parts.append(part)
    else:
        parts.append(gable(-fx / 2, y0, fx / 2, y1, eave - 0.1, h - eave + 0.1, pal, over=0.3))
    if lean:  # a lean-to along the back wall
        e2 = eave * u(0.55, 0.75)
        parts.append(windowed(rect(-fx / 2 * u(0.5, 0.9), y1 - 0.3, fx / 2 * u(0.3, 0.9), fy / 2), 0.0, e2, pal,
                              "lean_to", bay=2.5, bands=storey_bands(0.0, e2, 3.0), win_frac=0.4))
        x0l, x1l = parts[-1].vertices[:, 0].min(), parts[-1].vertices[:, 0].max()
        xs = (x0l - 0.1, x1l + 0.1)
        pts = [[x, y1 - 0.3, z] for x in xs for z in (e2 - 0.1, e2 + 0.8)] + [[x, fy / 2 + 0.2, e2 - 0.1] for x in xs]
        parts.append(hull(pts, "roof", side=pal.wall, up=pal.roof, down=pal.trim))
        variant += "+lean_to"
    return parts, variant


_DRAW = {"church": _church, "rotunda": _rotunda, "temple": _temple, "tower": _tower, "gate": _gate,
         "compound": _compound, "hall": _hall}


# --- fit box, symmetry, placement --------------------------------------------------------------------------------


def draw_placement(family: str, rng: np.random.Generator, fit=None) -> tuple[tuple[float, float, float], np.ndarray]:
    """The fit box (x, y, z) of one structure, metres, drawn from its family's ranges (``fit`` caps it per axis), and
    the off-centre shift [2] of its footprint centre: ``SHIFT_RANGE`` metres in a random direction. The box's
    footprint is shrunk (keeping its aspect) until box and shift lie within ``PLACEMENT_RADIUS`` of the origin."""
    rx, ry, rz = FIT_RANGES[family]
    fx = rng.uniform(*rx)
    fy = fx if ry is None else min(rng.uniform(*ry), fx)
    box_ = np.array([fx, fy, rng.uniform(*rz)])
    if fit is not None:
        box_ = np.minimum(box_, np.asarray(fit, np.float64))
    dist, angle = rng.uniform(*SHIFT_RANGE), rng.uniform(0, 2 * np.pi)
    half = box_[0] / 2 if ry is None else float(np.hypot(box_[0], box_[1])) / 2  # round plans: the radius
    box_[:2] *= min(1.0, (PLACEMENT_RADIUS - dist) / half)
    return tuple(float(v) for v in box_), dist * np.array([np.cos(angle), np.sin(angle)])


def place(parts: list[Part], fit_box, shift) -> tuple[list[Part], float]:
    """Scale ``parts`` uniformly into ``fit_box`` (and, if needed, further until they lie within
    ``PLACEMENT_RADIUS`` of the origin), base at z = 0, the footprint centre moved to ``shift`` [2]."""
    v = np.concatenate([p.vertices for p in parts])
    lo, hi = v.min(0), v.max(0)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    radius = float(np.max(np.linalg.norm(v[:, :2] - centre[:2], axis=1)))
    s = float(np.min(np.asarray(fit_box) / np.maximum(hi - lo, 1e-12)))
    s = min(s, (PLACEMENT_RADIUS - float(np.linalg.norm(shift))) / radius)
    t = np.array([shift[0], shift[1], 0.0]) - s * centre
    return [Part(p.vertices * s + t, p.faces, p.albedo, p.label) for p in parts], s


def build_structure(seed: int, fit=DEFAULT_FIT) -> Structure:
    """Generate structure ``seed`` (deterministic): family ``FAMILIES[seed % 7]``, its own fit box and placement.
    ``fit=None`` keeps the raw size in metres, centred in x, y."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5354525543]))
    family = FAMILIES[int(seed) % len(FAMILIES)]  # consecutive seeds cycle through the families
    fit_box, shift = draw_placement(family, rng, fit)
    pal = Palette(rng)
    parts, variant = _DRAW[family](rng, *fit_box, pal)
    k = int(rng.integers(4))  # one of the 8 symmetries of the square; the fit box turns with the structure
    c, s = np.round(np.cos(k * np.pi / 2)), np.round(np.sin(k * np.pi / 2))
    rot = np.array([[c, -s], [s, c]])
    mirror = bool(rng.random() < 0.5)
    if mirror:
        rot = rot @ np.diag([-1.0, 1.0])
    parts = [transform(p, rot, (0.0, 0.0, 0.0), mirror=mirror) for p in parts]
    if k % 2:
        fit_box = (fit_box[1], fit_box[0], fit_box[2])
    v = np.concatenate([p.vertices for p in parts])
    raw = tuple(float(e) for e in np.ptp(v, axis=0))
    if fit is None:
        centre = np.array([(v[:, 0].min() + v[:, 0].max()) / 2, (v[:, 1].min() + v[:, 1].max()) / 2, v[:, 2].min()])
        parts = [Part(p.vertices - centre, p.faces, p.albedo, p.label) for p in parts]
        scale, shift = 1.0, np.zeros(2)
    else:
        parts, scale = place(parts, fit_box, shift)
    asm = assemble(parts)
    return Structure(asm.mesh, asm.albedo, asm, family, int(seed), scale, fit_box, (float(shift[0]), float(shift[1])),
                     raw, variant)


def make_structure(seed: int, fit=DEFAULT_FIT) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Structure ``seed`` as (mesh, per-face albedo [F])."""
    s = build_structure(seed, fit)
    return s.mesh, s.albedo
