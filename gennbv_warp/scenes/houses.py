"""Procedural houses: the built-in, seeded training and test scenes.

A house is a set of closed, outward-facing convex bodies (wing boxes with window-gridded walls, roof solids,
chimneys, dormers, porches on posts, towers with caps, balconies) that may interpenetrate: there is no boolean union,
so the mesh is watertight per body (``mesh.split()`` gives closed bodies of positive volume) and winding-consistent
as a whole. Windows and doors are albedo on wall cells, never extra geometry. Ground truth drops samples buried
inside another body (``House.buried``), so only the visible outer surface counts.

Raw houses have footprints of 6-18 m and heights of 4-14 m (the whole bounding box, overhangs and details included);
``make_house`` then fits them uniformly into the target box (15 x 15 x 8 m by default), centred in x, y, base at z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from .fitting import DEFAULT_FIT, fit_transform
from .parts import Assembly, Part, assemble, box, hull, prism, ring, transform
from .scene import SurfaceColor

FOOTPRINTS = ("rectangle", "L", "T", "U", "courtyard")
ROOFS = ("gable", "hip", "flat", "shed", "pyramid")
DETAILS = ("chimney", "dormer", "porch", "tower", "balcony")
FOOTPRINT_RANGE = (6.0, 18.0)  # metres, x and y extent of the raw house
HEIGHT_RANGE = (4.0, 14.0)  # metres, z extent of the raw house

_ROT90 = np.array([[0.0, -1.0], [1.0, 0.0]])


@dataclass
class Wing:
    """One storeyed box: footprint [x0, x1] x [y0, y1] in the house frame; the ridge runs along x (axis 0) or y (1)."""

    x0: float
    y0: float
    x1: float
    y1: float
    axis: int
    storeys: int
    storey_h: float
    roof: str

    @property
    def length(self) -> float:  # along the ridge (local u)
        return self.x1 - self.x0 if self.axis == 0 else self.y1 - self.y0

    @property
    def depth(self) -> float:  # across the ridge (local v)
        return self.y1 - self.y0 if self.axis == 0 else self.x1 - self.x0

    @property
    def eave(self) -> float:
        return self.storeys * self.storey_h

    def to_house(self, part: Part) -> Part:
        """Move a part from wing-local (u, v, z) coordinates into the house frame."""
        if self.axis == 0:
            return transform(part, np.eye(2), (self.x0, self.y0, 0.0))
        return transform(part, _ROT90, (self.x1, self.y0, 0.0))

    def local_box_to_house(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """House-frame AABB of a wing-local AABB."""
        c = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], np.float64)
        c = c + (self.x0, self.y0) if self.axis == 0 else c @ _ROT90.T + (self.x1, self.y0)
        return np.array([*c.min(0), lo[2]]), np.array([*c.max(0), hi[2]])


@dataclass
class HouseSpec:
    """What a seed produced (for tests, ``info`` and the scene's ``meta``)."""

    seed: int
    footprint: str
    wings: list[Wing]
    details: dict[str, int] = field(default_factory=dict)
    raw_size: tuple[float, float, float] = (0.0, 0.0, 0.0)  # metres, before fitting
    palette: dict[str, float] = field(default_factory=dict)  # albedo of wall (house base), roof, window, door, ...

    @property
    def roofs(self) -> list[str]:
        return [w.roof for w in self.wings]

    def as_meta(self) -> dict:
        return {
            "generator": "house",
            "seed": self.seed,
            "footprint": self.footprint,
            "roofs": self.roofs,
            "storeys": [w.storeys for w in self.wings],
            "eaves_m": [round(w.eave, 3) for w in self.wings],
            "details": dict(self.details),
            "raw_size_m": [round(float(s), 3) for s in self.raw_size],
            "palette": {k: round(float(v), 4) for k, v in self.palette.items()},
        }


@dataclass
class House:
    """A generated house, fitted: the mesh, per-face albedo [F], the parts it is made of and its spec."""

    mesh: trimesh.Trimesh
    albedo: np.ndarray
    assembly: Assembly
    spec: HouseSpec
    scale: float  # fitted = scale * raw + shift
    color: SurfaceColor | None = None  # the faces' RGB (``house_colors``)

    def buried(self, points: np.ndarray, face_index: np.ndarray) -> np.ndarray:
        """[P] bool: samples (on faces ``face_index``) that lie inside another body, hence never visible."""
        return self.assembly.buried(points, face_index)


class _Palette:
    def __init__(self, rng: np.random.Generator):
        self.wall = rng.uniform(0.62, 0.9)
        self.roof = rng.uniform(0.18, 0.45)
        self.window = rng.uniform(0.06, 0.16)
        self.door = rng.uniform(0.32, 0.5)
        self.trim = rng.uniform(0.86, 0.97)
        self.chimney = rng.uniform(0.35, 0.6)
        self.deck = rng.uniform(0.5, 0.65)


@dataclass
class _Style:
    bay: float  # bay width, metres
    win_frac: float  # window width / bay width
    sill: float
    win_h: float
    overhang: float
    drop: float  # roof base below the eave
    pitch: float  # rise / half-span of pitched roofs
    shed_pitch: float


def _wall_layout(length: float, style: _Style) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split one wall side into bays (pier | window | pier). Returns (inner break fractions, column type per segment
    (-1 pier, j window of bay j), bay centres [nb] in metres from the side start)."""
    nb = max(1, int(round(length / style.bay)))
    b = length / nb
    if b < 1.4:
        return np.zeros(0), np.array([-1]), np.array([length / 2])
    pier = b * (1.0 - style.win_frac) / 2
    pos, types = [], []
    for j in range(nb):
        pos += [j * b, j * b + pier, (j + 1) * b - pier]
        types += [-1, j, -1]
    return np.array(pos[1:]) / length, np.array(types), (np.arange(nb) + 0.5) * b


def _levels(storeys: int, h: float, style: _Style, top: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Wall z levels and the (storey, kind) of each interval (kind 0 sill, 1 window, 2 lintel, 3 plain band)."""
    top = storeys * h if top is None else top
    z, rows = [0.0], []
    k = 0
    while z[-1] < top - 1e-9:
        z0 = k * h
        if z0 + style.sill + style.win_h + 0.2 <= top:
            z += [z0 + style.sill, z0 + style.sill + style.win_h, min(z0 + h, top)]
            rows += [(k, 0), (k, 1), (k, 2)]
        else:
            z += [top]
            rows += [(k, 3)]
        k += 1
    return np.array(z), np.array(rows)


def _side_frame(side: int, L: float, D: float):
    """Wing-local (u, v) of a point at distance a along side ``side`` and n outward from it."""
    if side == 0:
        return lambda a, n: (a, -n)
    if side == 1:
        return lambda a, n: (L + n, a)
    if side == 2:
        return lambda a, n: (L - a, D + n)
    return lambda a, n: (-n, D - a)


def _side_box(side: int, L: float, D: float, a0, a1, n0, n1, z0, z1) -> tuple[np.ndarray, np.ndarray]:
    f = _side_frame(side, L, D)
    p = np.array([f(a0, n0), f(a1, n1)])
    return np.array([*p.min(0), z0]), np.array([*p.max(0), z1])


def _roof(kind: str, L: float, D: float, eave: float, style: _Style, pal: _Palette) -> tuple[Part, float, float]:
    """Roof solid over the wing-local footprint [0, L] x [0, D]. Returns (part, top z, rise)."""
    o = style.overhang
    zb = eave - style.drop
    u0, u1, v0, v1 = -o, L + o, -o, D + o
    base = [[u0, v0, zb], [u1, v0, zb], [u1, v1, zb], [u0, v1, zb]]
    half = D / 2 + o
    if kind == "flat":
        of = 0.5 * o
        t = 0.3
        p = box([-of, -of, eave - 0.1], [L + of, D + of, eave + t], pal.trim, "roof", top=pal.roof)
        return p, eave + t, t
    if kind == "shed":
        t = 0.25
        rise = t + style.shed_pitch * (D + 2 * o)
        top = [[u0, v0, zb + t], [u1, v0, zb + t], [u1, v1, zb + rise], [u0, v1, zb + rise]]
        return hull(base + top, "roof", side=pal.wall, up=pal.roof, down=pal.trim), zb + rise, rise
    if kind == "gable":
        rise = style.pitch * half
        ridge = [[u0, D / 2, zb + rise], [u1, D / 2, zb + rise]]
    elif kind == "hip":
        rise = style.pitch * half
        a, b = u0 + half, u1 - half
        ridge = [[a, D / 2, zb + rise], [b, D / 2, zb + rise]] if b - a > 0.3 else [[L / 2, D / 2, zb + rise]]
    else:  # pyramid
        rise = style.pitch * (min(L, D) / 2 + o)
        ridge = [[L / 2, D / 2, zb + rise]]
    return hull(base + ridge, "roof", side=pal.wall, up=pal.roof, down=pal.trim), zb + rise, rise


def _wing_parts(wing: Wing, style: _Style, pal: _Palette, wall: float, doors: list) -> tuple[list[Part], dict]:
    """Walls and roof of one wing (house frame), plus its layout (side bays, roof top) for the details."""
    L, D = wing.length, wing.depth
    z, rows = _levels(wing.storeys, wing.storey_h, style)
    layouts = [_wall_layout(s, style) for s in (L, D, L, D)]
    pts, side_of = ring([[0, 0], [L, 0], [L, D], [0, D]], [lay[0] for lay in layouts])
    col = np.concatenate([lay[1] for lay in layouts])
    cell = np.full((len(pts), len(rows)), wall, np.float32)
    win = (col[:, None] >= 0) & (rows[None, :, 1] == 1)
    cell[win] = pal.window
    for side, bay, storey in doors:  # doors (entrance, balcony doors): sill + window rows of one bay column
        m = (side_of == side) & (col == bay)
        r = (rows[:, 0] == storey) & (rows[:, 1] <= 1)
        cell[np.ix_(m, r)] = pal.door
    walls = prism(pts, z, cell, wall, wall, "wing")
    roof, top, rise = _roof(wing.roof, L, D, wing.eave, style, pal)
    return [wing.to_house(walls), wing.to_house(roof)], {"layouts": layouts, "top": top, "rise": rise}


def _footprint(kind: str, rng: np.random.Generator) -> list[tuple[float, float, float, float]]:
    """Wing rectangles (x0, y0, x1, y1); the first is the main wing along x, its front (y = 0) always free."""
    u = rng.uniform

    def end_offset() -> float:  # side wings never flush with the main wing's end walls (no coplanar faces)
        return u(0.3, 0.8) if rng.random() < 0.4 else -u(0.3, 1.5)

    if kind == "rectangle":
        w = u(7.0, 16.0)
        return [(0.0, 0.0, w, u(6.0, min(w, 11.0)))]
    if kind == "courtyard":
        w, d = u(13.0, 17.0), u(12.0, 16.0)
        ts, tn, te, tw = (u(3.5, 4.5) for _ in range(4))
        ee, ew = (rng.choice([-1, 1]) * u(0.3, 0.6) for _ in range(2))
        ov = u(0.5, 1.2)
        return [
            (0.0, 0.0, w, ts),
            (0.0, d - tn, w, d),
            (w + ee - te, ts - ov, w + ee, d - tn + ov),
            (-ew, ts - ov, -ew + tw, d - tn + ov),
        ]
    w, t = u(12.5, 16.0) if kind == "U" else u(9.0, 16.0), u(5.5, 8.0)
    wings = [(0.0, 0.0, w, t)]
    n_side = {"L": 1, "T": 1, "U": 2}[kind]
    ws_max = {"L": 7.0, "T": min(7.0, 0.6 * w), "U": min(7.0, (w - 5.0) / 2)}[kind]
    for k in range(n_side):
        ws, ls, ov = u(3.5 if kind == "U" else 4.5, ws_max), u(3.0, 8.0), u(0.5, 1.5)
        if kind == "T":
            c = w * u(0.4, 0.6)
            x0, x1 = c - ws / 2, c + ws / 2
        elif k == 0:
            x1 = w + end_offset()
            x0 = x1 - ws
        else:
            x0 = -end_offset()
            x1 = x0 + ws
        wings.append((x0, t - ov, x1, t + ls))
    return wings


def _overlap(lo1, hi1, lo2, hi2, eps: float = 1e-6) -> bool:
    return bool(np.all(lo1[:2] < hi2[:2] - eps) and np.all(lo2[:2] < hi1[:2] - eps))


def _draw_style(rng: np.random.Generator) -> _Style:
    u = rng.uniform
    return _Style(
        bay=u(2.2, 3.4),
        win_frac=u(0.35, 0.55),
        sill=u(0.8, 1.0),
        win_h=u(1.1, 1.45),
        overhang=u(0.2, 0.6),
        drop=0.12,
        pitch=u(0.45, 1.0),
        shed_pitch=u(0.15, 0.35),
    )


def _draw_wings(rng: np.random.Generator, rects, style: _Style) -> list[Wing]:
    """Storeys, storey height and roof of each wing rectangle; heights differ per wing. Caps the window height so
    that a window fits every storey."""
    u = rng.uniform
    main_roof = ROOFS[rng.choice(5, p=[0.3, 0.25, 0.15, 0.15, 0.15])]
    main_storeys = int(rng.choice([1, 2, 3], p=[0.3, 0.45, 0.25]))
    main_storey_h = u(2.8, 3.3)
    style.win_h = min(style.win_h, main_storey_h - 0.35 - style.sill)
    wings = []
    for k, (x0, y0, x1, y1) in enumerate(rects):
        axis = 0 if (x1 - x0) >= (y1 - y0) else 1
        if k == 0:
            storeys, h, roof = main_storeys, main_storey_h, main_roof
        else:  # another storey count, or the same count with another storey height
            if rng.random() < 0.65:
                storeys = int(rng.choice([s for s in (1, 2, 3) if s != main_storeys]))
                h = main_storey_h + u(-0.15, 0.15)
            else:
                storeys = main_storeys
                h = main_storey_h + (u(0.3, 0.5) if main_storey_h < 3.0 else -u(0.3, 0.5))
            roof = main_roof if rng.random() < 0.7 else ROOFS[rng.integers(5)]
        wings.append(Wing(x0, y0, x1, y1, axis, storeys, h, roof))
    style.win_h = min(style.win_h, min(w.storey_h for w in wings) - 0.35 - style.sill)
    return wings


@dataclass
class _TowerSite:
    """Where the tower stands: centre (x, y) at a front corner of the main wing, radius."""

    cx: float
    cy: float
    radius: float


def _place_tower(rng: np.random.Generator, main: Wing, reserved: list) -> _TowerSite | None:
    """Maybe a tower at a front corner of the main wing; reserves its surroundings."""
    if rng.random() >= 0.25:
        return None
    r = rng.uniform(1.2, 2.0)
    cx = 0.0 if rng.random() < 0.5 else main.length
    reserved.append((np.array([cx - r - 0.5, -r - 0.5, 0]), np.array([cx + r + 0.5, r + 0.5, 99])))
    return _TowerSite(cx, 0.0, r)


def _entrance_bay(rng: np.random.Generator, front, tower: _TowerSite | None) -> int:
    """The bay of the main front that gets the entrance door (a middle bay clear of the tower), or -1."""
    centres = front[2]
    clear = [j for j in range(len(centres)) if tower is None or abs(centres[j] - tower.cx) > tower.radius + 1.6]
    return int(rng.choice(clear)) if clear and len(front[1]) > 1 else -1


def _porch(rng: np.random.Generator, door_u: float, door_top: float, main: Wing, pal: _Palette,
           reserved: list) -> list[Part]:
    """A porch in front of the door at ``door_u``: a sloped roof on two posts, maybe a deck; reserves its area."""
    u = rng.uniform
    width = min(u(2.4, 4.0), main.length - 1.0)
    depth = u(1.4, 2.4)
    post = u(0.15, 0.25)
    roof_z = door_top + 0.12  # underside of the porch roof
    thickness, rise = 0.12, u(0.12, 0.35)  # at the front edge; the back edge is ``rise`` higher
    a0, a1 = door_u - width / 2 - 0.1, door_u + width / 2 + 0.1
    front_v, back_v = -depth - 0.15, 0.12
    roof_pts = [[a, v, roof_z] for a in (a0, a1) for v in (front_v, back_v)]
    roof_pts += [[a, front_v, roof_z + thickness] for a in (a0, a1)]
    roof_pts += [[a, back_v, roof_z + thickness + rise] for a in (a0, a1)]
    parts = [hull(roof_pts, "porch", side=pal.trim, up=pal.roof, down=pal.trim)]
    post_base = 0.0
    if rng.random() < 0.6:  # a deck the posts stand on
        deck_h = u(0.15, 0.3)
        parts.append(box([a0 + 0.05, -depth - 0.05, 0.0], [a1 - 0.05, 0.05, deck_h], pal.deck, "porch"))
        post_base = deck_h - 0.05
    for a in (door_u - width / 2, door_u + width / 2 - post):
        parts.append(box([a, -depth, post_base], [a + post, -depth + post, roof_z + 0.03], pal.trim, "porch"))
    reserved.append((np.array([a0 - 0.5, -depth - 0.5, 0]), np.array([a1 + 0.5, 0.5, 99])))
    return parts


@dataclass
class _Balcony:
    """A balcony on side ``side`` of wing ``wing``, in front of bay ``bay`` (centre ``centre`` m along the side) at
    the floor of storey ``storey``."""

    wing: int
    side: int
    bay: int
    centre: float
    width: float
    storey: int
    depth: float


def _balcony_candidates(rng: np.random.Generator, wings: list[Wing], style: _Style) -> list[tuple]:
    """(wing, side, bay, centre, width, storey) of every upper-storey bay on a side no other wing covers."""
    cands = []
    for wi, w in enumerate(wings):
        if w.storeys < 2:
            continue
        L, D = w.length, w.depth
        for side, side_len in enumerate((L, D, L, D)):
            lo, hi = w.local_box_to_house(*_side_box(side, L, D, 0, side_len, 0.05, 2.0, 0, 1))
            if any(_overlap(lo, hi, *o.local_box_to_house([0, 0, 0], [o.length, o.depth, 1]))
                   for oi, o in enumerate(wings) if oi != wi):
                continue
            lay = _wall_layout(side_len, style)
            if len(lay[1]) == 1:
                continue
            for j, c in enumerate(lay[2]):
                width = side_len / len(lay[2]) * style.win_frac + rng.uniform(0.6, 1.2)
                for k in range(1, w.storeys):
                    cands.append((wi, side, j, c, width, k))
    return cands


def _plan_balconies(rng: np.random.Generator, wings: list[Wing], style: _Style, reserved: list) -> list[_Balcony]:
    """Maybe 1-2 balconies on free sides of storeyed wings, clear of the reserved boxes (which they extend)."""
    plan = []
    n_wanted = int(rng.integers(1, 3))
    if rng.random() >= 0.35:
        return plan
    cands = _balcony_candidates(rng, wings, style)
    rng.shuffle(cands)
    for wi, side, j, c, width, k in cands:
        if len(plan) >= n_wanted:
            break
        w = wings[wi]
        depth = rng.uniform(0.9, 1.4)
        floor = k * w.storey_h
        lo, hi = w.local_box_to_house(*_side_box(side, w.length, w.depth, c - width / 2, c + width / 2, -0.1, depth,
                                                 floor - 0.18, floor + 1.0))
        if any(_overlap(lo, hi, rl, rh) for rl, rh in reserved):
            continue
        reserved.append((lo - 0.3, hi + 0.3))
        plan.append(_Balcony(wi, side, j, c, width, k, depth))
    return plan


def _balcony_parts(b: _Balcony, w: Wing, pal: _Palette) -> list[Part]:
    """Slab, front rail and two side rails of one balcony (house frame)."""
    L, D, floor, rail = w.length, w.depth, b.storey * w.storey_h, 0.07
    a0, a1 = b.centre - b.width / 2, b.centre + b.width / 2
    boxes = (
        (a0, a1, -0.1, b.depth, floor - 0.18, floor),  # slab
        (a0, a1, b.depth - rail, b.depth, floor - 0.02, floor + 0.95),  # front rail
        (a0, a0 + rail, -0.05, b.depth - 0.02, floor - 0.02, floor + 0.95),  # side rails
        (a1 - rail, a1, -0.05, b.depth - 0.02, floor - 0.02, floor + 0.95),
    )
    return [w.to_house(box(*_side_box(b.side, L, D, *bx), pal.trim, "balcony")) for bx in boxes]


def _dormers(rng: np.random.Generator, main: Wing, style: _Style, pal: _Palette, rise: float,
             tower: _TowerSite | None) -> list[Part]:
    """Maybe 1-3 dormers (a windowed box and a gable cap each) on the front slope of a pitched main roof."""
    if not (main.roof in ("gable", "hip") and rise > 1.6 and rng.random() < 0.4):
        return []
    u = rng.uniform
    L, D, o = main.length, main.depth, style.overhang
    roof_base = main.eave - style.drop
    half = D / 2 + o  # half-span of the roof
    ua, ub = 0.5, L - 0.5  # the stretch of the ridge direction dormers may use
    if main.roof == "hip":
        ua, ub = -o + half + 0.3, L + o - half - 0.3
    if tower is not None:
        ua, ub = (max(ua, tower.radius + 0.6), ub) if tower.cx == 0.0 else (ua, min(ub, L - tower.radius - 0.6))
    width = u(1.2, 1.8)
    n = int(rng.integers(1, 4))
    while n > 0 and (ub - ua) < n * (width + 0.8):
        n -= 1
    front_v = u(0.3, 0.8)  # the dormer front, behind the eave line
    front_z = roof_base + rise * (front_v + o) / half  # the roof's height there
    height = u(1.0, 1.4)
    cap_rise = 0.5 * width * u(0.6, 1.0)
    if n == 0 or front_z + height + cap_rise >= roof_base + rise - 0.25:
        return []
    back_v = D / 2 - 0.1
    parts = []
    for c in np.linspace(ua + (width + 0.8) / 2, ub - (width + 0.8) / 2, n) if n > 1 else [(ua + ub) / 2]:
        pts, _ = ring([[c - width / 2, front_v], [c + width / 2, front_v], [c + width / 2, back_v],
                       [c - width / 2, back_v]], [np.array([0.2, 0.8]), [], [], []])
        z = [main.eave - 0.2, front_z + 0.15, front_z + height - 0.25, front_z + height]
        cell = np.full((len(pts), 3), pal.wall, np.float32)
        cell[1, 1] = pal.window
        parts.append(prism(pts, z, cell, pal.wall, pal.wall, "dormer"))
        cap_z = front_z + height - 0.05
        cap_base = [[c + s * (width / 2 + 0.12), v, cap_z] for s in (-1, 1) for v in (front_v - 0.15, back_v)]
        parts.append(hull(cap_base + [[c, v, cap_z + cap_rise] for v in (front_v - 0.15, back_v)], "dormer",
                          side=pal.wall, up=pal.roof, down=pal.trim))
    return parts


def _chimneys(rng: np.random.Generator, wings: list[Wing], roof_tops: list[float], pal: _Palette) -> list[Part]:
    """Maybe 1-2 chimneys, each a box from inside a wing up through its roof."""
    parts = []
    if rng.random() >= 0.5:
        return parts
    u = rng.uniform
    for _ in range(1 if rng.random() < 0.8 else 2):
        wi = 0 if rng.random() < 0.7 else int(rng.integers(len(wings)))
        w = wings[wi]
        a = u(0.5, 0.9)
        uc = u(0.2, 0.8) * w.length
        vc = u(0.55, 0.8) * w.depth
        top = roof_tops[wi] + u(0.4, 1.0)
        p = box([uc - a / 2, vc - a / 2, w.eave - 0.3], [uc + a / 2, vc + a / 2, top], pal.chimney, "chimney")
        parts.append(w.to_house(p))
    return parts


def _tower(rng: np.random.Generator, site: _TowerSite, main: Wing, roof_top: float, style: _Style,
           pal: _Palette) -> list[Part]:
    """The tower: polygonal or round walls with windows up past the main roof, a pyramid or cone cap."""
    u = rng.uniform
    cx, cy, r = site.cx, site.cy, site.radius
    n = int(rng.choice([4, 8, 12, 16]))
    phase = np.pi / n
    top = max(roof_top, main.eave) + u(0.5, 2.0)
    cap_h = u(1.5, 3.5)
    ang = phase + 2 * np.pi * np.arange(n) / n
    corners = np.column_stack([cx + r * np.cos(ang), cy + r * np.sin(ang)])
    side_len = 2 * r * np.sin(np.pi / n)
    brk = [np.array([0.3, 0.7]) if side_len >= 0.9 else np.zeros(0) for _ in range(n)]
    pts, side_of = ring(corners, brk)
    seg_in_side = np.concatenate([np.arange(len(b) + 1) for b in brk])
    z, rows = _levels(int(np.ceil(top / main.storey_h)), main.storey_h, style, top=top)
    wall = float(np.clip(pal.wall + rng.uniform(-0.08, 0.08), 0.45, 0.95))
    cell = np.full((len(pts), len(rows)), wall, np.float32)
    win = ((side_of % 2 == 0) & (seg_in_side == 1))[:, None] & (rows[None, :, 1] == 1)
    cell[win] = pal.window
    nc = n if n <= 8 else 2 * n  # round towers get a cone, polygonal ones a pyramid
    ang_c = phase + 2 * np.pi * np.arange(nc) / nc
    rc = r + u(0.2, 0.4)
    base = np.column_stack([cx + rc * np.cos(ang_c), cy + rc * np.sin(ang_c), np.full(nc, top - 0.15)])
    cap = hull(np.vstack([base, [[cx, cy, top + cap_h]]]), "tower_cap", side=pal.roof, up=pal.roof, down=pal.trim)
    return [prism(pts, z, cell, wall, wall, "tower"), cap]


def _draw(rng: np.random.Generator, seed: int) -> tuple[list[Part], HouseSpec]:
    """One attempt at a house in the raw (unfitted) house frame. The order of the draws from ``rng`` is part of
    every seed's house: keep it."""
    pal = _Palette(rng)
    style = _draw_style(rng)
    kind = FOOTPRINTS[rng.choice(5, p=[0.2, 0.25, 0.2, 0.2, 0.15])]
    wings = _draw_wings(rng, _footprint(kind, rng), style)
    main = wings[0]
    details = {d: 0 for d in DETAILS}
    front = _wall_layout(main.length, style)
    reserved: list[tuple[np.ndarray, np.ndarray]] = []  # house-frame boxes details must avoid
    extra: list[Part] = []  # details that go after the wings, dormers, chimneys and tower

    tower = _place_tower(rng, main, reserved)
    door_bay = _entrance_bay(rng, front, tower)
    doors = {0: [(0, door_bay, 0)] if door_bay >= 0 else []}  # per wing: (side, bay, storey) of door cells
    if door_bay >= 0 and rng.random() < 0.45:
        extra += _porch(rng, front[2][door_bay], style.sill + style.win_h, main, pal, reserved)
        details["porch"] = 1
    balconies = _plan_balconies(rng, wings, style, reserved)
    for b in balconies:  # the balcony's window becomes a door
        doors.setdefault(b.wing, []).append((b.side, b.bay, b.storey))
    for b in balconies:
        extra += _balcony_parts(b, wings[b.wing], pal)
    details["balcony"] = len(balconies)

    parts: list[Part] = []
    info = []
    for wi, w in enumerate(wings):
        wall = float(np.clip(pal.wall + rng.normal(0, 0.03), 0.5, 0.95))
        p, inf = _wing_parts(w, style, pal, wall, doors.get(wi, []))
        parts += p
        info.append(inf)
    dormers = _dormers(rng, main, style, pal, info[0]["rise"], tower)
    chimneys = _chimneys(rng, wings, [inf["top"] for inf in info], pal)
    parts += dormers + chimneys
    details["dormer"], details["chimney"] = len(dormers) // 2, len(chimneys)
    if tower is not None:
        parts += _tower(rng, tower, main, info[0]["top"], style, pal)
        details["tower"] = 1
    parts += extra
    spec = HouseSpec(seed=seed, footprint=kind, wings=wings, details=details, palette=dict(vars(pal)))
    return parts, spec


def _symmetry(rng: np.random.Generator, parts: list[Part]) -> list[Part]:
    """Apply one of the 8 symmetries of the square to the whole house (keeps it rectilinear)."""
    k = int(rng.integers(4))
    c, s = np.round(np.cos(k * np.pi / 2)), np.round(np.sin(k * np.pi / 2))
    rot = np.array([[c, -s], [s, c]])
    mirror = bool(rng.random() < 0.5)
    if mirror:
        rot = rot @ np.diag([-1.0, 1.0])
    return [transform(p, rot, (0.0, 0.0, 0.0), mirror=mirror) for p in parts]


def build_house(seed: int, fit=DEFAULT_FIT) -> House:
    """Generate house ``seed`` (deterministic) and fit it into ``fit`` (None: keep the raw size in metres)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x484F555345]))
    for _ in range(100):
        parts, spec = _draw(rng, int(seed))
        v = np.concatenate([p.vertices for p in parts])
        ext = v.max(0) - v.min(0)
        if (
            FOOTPRINT_RANGE[0] <= ext[0] <= FOOTPRINT_RANGE[1]
            and FOOTPRINT_RANGE[0] <= ext[1] <= FOOTPRINT_RANGE[1]
            and HEIGHT_RANGE[0] <= ext[2] <= HEIGHT_RANGE[1]
        ):
            break
    else:  # pragma: no cover - the ranges above are wide enough for the sampler
        raise RuntimeError(f"house {seed}: no attempt fitted the size ranges")
    parts = _symmetry(rng, parts)
    v = np.concatenate([p.vertices for p in parts])
    spec.raw_size = tuple(float(e) for e in (v.max(0) - v.min(0)))
    s, t = fit_transform(v, fit)
    parts = [Part(p.vertices * s + t, p.faces, p.albedo, p.label) for p in parts]
    asm = assemble(parts)
    return House(asm.mesh, asm.albedo, asm, spec, s, house_colors(seed, asm.albedo, spec.palette))


# Base colours per palette entry; a house draws one of each (its own seeded stream, apart from the geometry's draws,
# so the geometry and the grey albedo do not depend on the colours).
_TINTS = {
    "wall": [(0.93, 0.87, 0.75), (0.80, 0.45, 0.35), (0.86, 0.86, 0.82), (0.75, 0.80, 0.68), (0.95, 0.80, 0.58)],
    "roof": [(0.65, 0.28, 0.20), (0.35, 0.38, 0.42), (0.30, 0.40, 0.30), (0.45, 0.30, 0.25)],
    "window": [(0.35, 0.50, 0.65), (0.30, 0.40, 0.45)],
    "door": [(0.50, 0.30, 0.15), (0.55, 0.15, 0.15), (0.15, 0.35, 0.25), (0.20, 0.25, 0.45)],
    "trim": [(0.97, 0.97, 0.95), (0.90, 0.88, 0.80)],
    "chimney": [(0.70, 0.35, 0.28), (0.55, 0.55, 0.55)],
    "deck": [(0.60, 0.45, 0.30)],
}
_LUMA = np.array([0.2126, 0.7152, 0.0722])


def house_colors(seed: int, albedo: np.ndarray, palette: dict) -> SurfaceColor:
    """Face colours of house ``seed``: each face takes the tint of its palette entry (a face whose albedo is the
    roof, window, door, trim, chimney or deck value; the rest are walls), scaled so that its luminance is the face's
    grey albedo (clipped to [0, 1]). Seeded: the same house always gets the same colours."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x524742]))
    tint = {}
    for name, choices in _TINTS.items():
        base = np.asarray(choices[int(rng.integers(len(choices)))])
        tint[name] = base * (1.0 + rng.uniform(-0.06, 0.06, 3))
    albedo = np.asarray(albedo, np.float32)
    per_face = np.tile(tint["wall"], (len(albedo), 1))
    for name in ("roof", "window", "door", "trim", "chimney", "deck"):
        per_face[albedo == np.float32(palette[name])] = tint[name]
    rgb = albedo[:, None] * per_face / (per_face @ _LUMA)[:, None]
    return SurfaceColor(np.clip(rgb, 0.0, 1.0).astype(np.float32))


def make_house(seed: int, fit=DEFAULT_FIT) -> tuple[trimesh.Trimesh, np.ndarray]:
    """House ``seed`` as (mesh, per-face albedo [F] float32 in [0, 1]), fitted into ``fit`` (metres, or None)."""
    h = build_house(seed, fit)
    return h.mesh, h.albedo
