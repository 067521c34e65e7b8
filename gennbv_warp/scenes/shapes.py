"""Procedural non-house objects for the cross-domain split ``shapes-test``: stacked boxes, domed drums, arches,
stepped towers and bridges. Like houses, each is a set of closed, outward-facing convex bodies (interpenetrating,
no union), fitted into the same 15 x 15 x 8 m box."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from .fitting import DEFAULT_FIT, fit_transform
from .parts import Assembly, Part, assemble, hull, prism

SHAPES = ("stacked", "domed", "arch", "stepped", "bridge")


@dataclass
class Shape:
    """A generated, fitted object: mesh, per-face albedo [F], its parts, kind and fitting scale."""

    mesh: trimesh.Trimesh
    albedo: np.ndarray
    assembly: Assembly
    kind: str
    seed: int
    scale: float

    def buried(self, points: np.ndarray, face_index: np.ndarray) -> np.ndarray:
        return self.assembly.buried(points, face_index)

    def as_meta(self) -> dict:
        return {"generator": "shape", "seed": self.seed, "kind": self.kind}


def _circle(cx, cy, r, n, phase=0.0) -> np.ndarray:
    a = phase + 2 * np.pi * np.arange(n) / n
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])


def _rot_box(cx, cy, wx, wy, z0, z1, yaw, albedo, top=None) -> Part:
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[-wx, -wy], [wx, -wy], [wx, wy], [-wx, wy]]) / 2 @ np.array([[c, s], [-s, c]]) + (cx, cy)
    return prism(corners, [z0, z1], albedo, albedo if top is None else top, albedo, "block")


def _banded(cx, cy, r, z0, z1, n, albedos, rng, phase=0.0) -> Part:
    """n-gon prism with horizontal bands of alternating albedo."""
    nb = int(rng.integers(1, 5))
    z = np.linspace(z0, z1, nb + 1)
    cell = np.array([albedos[k % len(albedos)] for k in range(nb)], np.float32)[None, :].repeat(n, 0)
    return prism(_circle(cx, cy, r, n, phase), z, cell, albedos[0], albedos[0], "drum")


def _cap(cx, cy, r, z0, h, n_az, albedo, kind="dome") -> Part:
    """Dome (half ellipsoid) or cone over a circle of radius r at height z0."""
    pts = [np.column_stack([_circle(cx, cy, r, n_az), np.full(n_az, z0)])]
    if kind == "dome":
        for e in np.linspace(0, np.pi / 2, 7)[1:-1]:
            pts.append(np.column_stack([_circle(cx, cy, r * np.cos(e), n_az, e), np.full(n_az, z0 + h * np.sin(e))]))
    pts.append([[cx, cy, z0 + h]])
    return hull(np.vstack(pts), "cap", side=albedo, up=albedo)


def _voussoirs(cx, zs, r, thick, y0, y1, k, albedo, axis_y=False) -> list[Part]:
    """A semicircular arch in the x-z plane (centre cx, springing height zs), as k slightly overlapping blocks."""
    parts = []
    eps = 0.02
    for i in range(k):
        a0, a1 = np.pi * i / k - eps, np.pi * (i + 1) / k + eps
        ring2 = [(cx + rr * np.cos(a), zs + rr * np.sin(a)) for rr in (r, r + thick) for a in (a0, a1)]
        pts = np.array([[x, y, z] for x, z in ring2 for y in (y0, y1)])
        if axis_y:
            pts = pts[:, [1, 0, 2]]
        parts.append(hull(pts, "arch", side=albedo, up=albedo, down=albedo))
    return parts


def _draw(kind: str, rng: np.random.Generator) -> list[Part]:
    u = rng.uniform

    def grey() -> float:
        return float(u(0.25, 0.9))

    parts: list[Part] = []
    if kind == "stacked":
        z, cx, cy, wx, wy = 0.0, 0.0, 0.0, u(6, 12), u(6, 12)
        for _ in range(int(rng.integers(3, 7))):
            h = u(1.0, 3.0)
            parts.append(_rot_box(cx, cy, wx, wy, z, z + h, u(0, np.pi), grey(), grey()))
            z += h - 0.1
            cx, cy = cx + u(-0.25, 0.25) * wx, cy + u(-0.25, 0.25) * wy
            wx, wy = wx * u(0.55, 0.95), wy * u(0.55, 0.95)
    elif kind == "domed":
        r, h = u(3.0, 6.0), u(2.0, 5.0)
        n = int(rng.choice([16, 20, 24]))
        parts.append(_banded(0, 0, r, 0, h, n, [grey(), grey()], rng))
        parts.append(_cap(0, 0, r + u(0.0, 0.4), h - 0.05, r * u(0.5, 1.1), 2 * n, grey()))
        for k in range(int(rng.integers(0, 5))):  # satellite towers
            a = 2 * np.pi * k / 4 + u(-0.3, 0.3)
            rr, hh = u(0.6, 1.4), u(1.5, h + 2)
            x, y = (r + rr * 0.5) * np.cos(a), (r + rr * 0.5) * np.sin(a)
            parts.append(_banded(x, y, rr, 0, hh, 12, [grey(), grey()], rng))
            cap = "cone" if rng.random() < 0.5 else "dome"
            parts.append(_cap(x, y, rr + 0.15, hh - 0.05, u(0.8, 2.0), 12, grey(), cap))
    elif kind == "arch":
        span, thick, depth = u(4, 10), u(0.6, 1.2), u(1.0, 3.0)
        zs = u(2.0, 5.0)
        pw = u(0.8, 2.0)
        r = span / 2
        alb = grey()
        for sgn in (-1, 1):
            x_in = sgn * (r - 0.1)
            x_out = sgn * (r + thick + pw)
            parts.append(_rot_box((x_in + x_out) / 2, 0, abs(x_out - x_in), depth + 0.4, 0, zs + 0.05, 0, alb))
        parts += _voussoirs(0.0, zs, r, thick, -depth / 2, depth / 2, int(rng.integers(7, 14)), grey())
        if rng.random() < 0.6:  # attic block on top
            parts.append(_rot_box(0, 0, span + 2 * (thick + pw), depth + 0.4, zs + r + thick - 0.3,
                                  zs + r + thick + u(0.6, 1.6), 0, grey()))
    elif kind == "stepped":
        n = int(rng.choice([4, 6, 8, 12]))
        r, z = u(4.0, 7.0), 0.0
        for _ in range(int(rng.integers(3, 7))):
            h = u(1.2, 3.0)
            parts.append(_banded(0, 0, r, z, z + h, n, [grey(), grey()], rng, phase=np.pi / n))
            z += h - 0.05
            r *= u(0.6, 0.85)
        parts.append(_cap(0, 0, r * 1.2, z, u(1.5, 5.0), n, grey(), "cone"))
    else:  # bridge
        length, width, zd = u(12, 18), u(3, 5), u(3.0, 6.0)
        k = int(rng.integers(2, 5))
        xs = np.linspace(-length / 2 + 1, length / 2 - 1, k)
        alb = grey()
        parts.append(_rot_box(0, 0, length, width, zd, zd + 0.6, 0, grey(), grey()))
        pw = u(0.8, 1.5)
        for x in xs:
            parts.append(_rot_box(x, 0, pw, width * 0.9, 0, zd + 0.05, 0, alb))
        for a, b in zip(xs[:-1], xs[1:]):  # arches between piers, under the deck
            r = (b - a - pw) / 2
            if zd - r > 0.5:
                parts += _voussoirs((a + b) / 2, zd - r - 0.3, r + 0.05, 0.45, -width * 0.42, width * 0.42, 8, alb)
        for y in (-width / 2, width / 2 - 0.12):  # railings
            parts.append(_rot_box(0, y + 0.06, length - 0.2, 0.12, zd + 0.55, zd + 1.6, 0, grey()))
    return parts


def build_shape(seed: int, fit=DEFAULT_FIT) -> Shape:
    """Generate cross-domain object ``seed`` (deterministic), fitted into ``fit`` (metres, or None)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5348415045]))
    kind = SHAPES[int(seed) % len(SHAPES)]  # consecutive seeds cycle through the kinds
    parts = _draw(kind, rng)
    yaw = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    v_all = np.concatenate([p.vertices for p in parts])
    v_all[:, :2] = v_all[:, :2] @ rot.T
    sc, t = fit_transform(v_all, fit)
    out = []
    for p in parts:
        v = p.vertices.copy()
        v[:, :2] = v[:, :2] @ rot.T
        out.append(Part(v * sc + t, p.faces, p.albedo, p.label))
    asm = assemble(out)
    return Shape(asm.mesh, asm.albedo, asm, kind, int(seed), sc)


def make_shape(seed: int, fit=DEFAULT_FIT) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Cross-domain object ``seed`` as (mesh, per-face albedo [F])."""
    s = build_shape(seed, fit)
    return s.mesh, s.albedo
