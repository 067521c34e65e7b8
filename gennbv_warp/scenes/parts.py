"""Closed convex bodies (parts) and their assembly into one mesh, for the procedural generators.

A procedural scene is a set of closed, outward-facing convex bodies that may interpenetrate (no boolean union).
Each part keeps its half-spaces so that ground-truth samples buried inside another part can be dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import trimesh
from scipy.spatial import ConvexHull


@dataclass
class Part:
    """One closed convex body: vertices [V, 3] float64 (metres), faces [F, 3] int64 (outward), albedo [F] float32."""

    vertices: np.ndarray
    faces: np.ndarray
    albedo: np.ndarray
    label: str


def ring(corners: np.ndarray, breaks: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points around a convex polygon ``corners`` [n, 2] (counter-clockwise seen from +z), with side k split at the
    fractions ``breaks[k]`` (sorted, strictly inside (0, 1)).

    Returns (points [M, 2], side index of each segment [M])."""
    corners = np.asarray(corners, np.float64)
    n = len(corners)
    pts, side = [], []
    for k in range(n):
        a, b = corners[k], corners[(k + 1) % n]
        ts = np.concatenate([[0.0], np.asarray(breaks[k] if breaks else [], np.float64)])
        pts.append(a + ts[:, None] * (b - a))
        side.append(np.full(len(ts), k))
    return np.concatenate(pts), np.concatenate(side)


def prism(points: np.ndarray, z_levels, cell_albedo, top_albedo: float, bottom_albedo: float, label: str) -> Part:
    """Vertical prism over the convex ring ``points`` [M, 2] (counter-clockwise) between ``z_levels`` [L] (increasing).

    Wall quad (segment m, level interval l) gets ``cell_albedo[m, l]`` (array [M, L-1] or a scalar); the top and
    bottom caps are fans around the centroid so that wall subdivisions keep the body closed.
    """
    points = np.asarray(points, np.float64)
    z = np.asarray(z_levels, np.float64)
    m, nl = len(points), len(z)
    verts = np.concatenate(
        [
            np.column_stack([np.tile(points, (nl, 1)), np.repeat(z, m)]),
            [[*points.mean(0), z[-1]], [*points.mean(0), z[0]]],
        ]
    )
    top, bot = m * nl, m * nl + 1
    seg = np.arange(m)
    nxt = (seg + 1) % m
    lv = np.arange(nl - 1)
    a = (lv[None, :] * m + seg[:, None]).ravel()  # (m, l) at lower level, segment-major
    b = (lv[None, :] * m + nxt[:, None]).ravel()
    c = b + m
    d = a + m
    walls = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    last = (nl - 1) * m
    caps_top = np.column_stack([np.full(m, top), last + seg, last + nxt])
    caps_bot = np.column_stack([np.full(m, bot), nxt, seg])
    faces = np.concatenate([walls, caps_top, caps_bot]).astype(np.int64)
    cell = np.broadcast_to(np.asarray(cell_albedo, np.float32), (m, nl - 1)).ravel()
    albedo = np.concatenate([cell, cell, np.full(m, top_albedo), np.full(m, bottom_albedo)]).astype(np.float32)
    return Part(verts, faces, albedo, label)


def box(lo, hi, albedo: float, label: str, top: float | None = None) -> Part:
    """Axis-aligned box [lo, hi] (3-vectors), one albedo (``top`` for the upper face if given)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return prism(corners, [lo[2], hi[2]], albedo, albedo if top is None else top, albedo, label)


def hull(points, label: str, side: float, up: float, down: float | None = None) -> Part:
    """Convex hull of ``points`` [P, 3] as a closed body. Albedo by face orientation: ``side`` for vertical faces,
    ``up`` for faces looking upward (roof slopes, caps), ``down`` (default ``side``) for faces looking down."""
    points = np.asarray(points, np.float64)
    h = ConvexHull(points)
    tri = h.simplices.copy()
    v = points[tri]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    flip = np.einsum("ij,ij->i", n, h.equations[:, :3]) < 0
    tri[flip] = tri[flip][:, ::-1]
    used, inv = np.unique(tri, return_inverse=True)
    faces = inv.reshape(-1, 3).astype(np.int64)
    nz = h.equations[:, 2]
    albedo = np.where(nz > 0.05, up, np.where(nz < -0.05, side if down is None else down, side)).astype(np.float32)
    return Part(points[used], faces, albedo, label)


def halfspaces(vertices: np.ndarray) -> np.ndarray:
    """[H, 4] unique planes (unit normal n, offset b) of the convex hull of ``vertices``: inside is n.x + b <= 0."""
    eq = ConvexHull(vertices).equations
    return np.unique(np.round(eq, 9), axis=0)


def transform(part: Part, rot2: np.ndarray, shift, mirror: bool = False) -> Part:
    """Apply x,y -> rot2 @ (x,y) (+ shift [3]); ``mirror`` means rot2 has det -1, so the winding is flipped."""
    v = part.vertices.copy()
    v[:, :2] = v[:, :2] @ np.asarray(rot2, np.float64).T
    v += np.asarray(shift, np.float64)
    faces = part.faces[:, ::-1].copy() if mirror else part.faces
    return Part(v, faces, part.albedo, part.label)


class Burial:
    """Which surface of an assembly lies strictly inside another (convex) part, hence is never visible.

    ``exclude`` [F] marks faces whose three corners are inside one other part (the whole triangle is, by
    convexity); ``__call__(points, face_index)`` tests samples of the other faces against the parts their
    bounding boxes overlap. ``tol`` metres: a point must be that far inside every plane of the part.
    """

    def __init__(self, assembly: "Assembly", tol: float = 1e-5):
        v, f, fo = assembly.mesh.vertices, assembly.mesh.faces, assembly.face_offsets
        k_parts = len(assembly.labels)
        owner = np.repeat(np.arange(k_parts), np.diff(fo))
        pv = [v[np.unique(f[fo[k] : fo[k + 1]])] for k in range(k_parts)]
        lo = np.array([p.min(0) for p in pv])
        hi = np.array([p.max(0) for p in pv])
        tri = v[f]
        flo, fhi = tri.min(1), tri.max(1)
        overlap = np.all((flo[:, None] < hi[None] - tol) & (fhi[:, None] > lo[None] + tol), axis=2)
        overlap[np.arange(len(f)), owner] = False
        self.tol = tol
        self.planes = [halfspaces(p) if overlap[:, k].any() else None for k, p in enumerate(pv)]
        exclude = np.zeros(len(f), bool)
        for k in np.flatnonzero(overlap.any(0)):
            faces_k = np.flatnonzero(overlap[:, k])
            corners = tri[faces_k].reshape(-1, 3)
            inside = self._inside(k, corners).reshape(-1, 3).all(1)
            exclude[faces_k[inside]] = True
        self.exclude = exclude
        self.check = overlap & ~exclude[:, None]  # [F, K]: test samples of face f against part k

    def _inside(self, k: int, points: np.ndarray) -> np.ndarray:
        hs = self.planes[k]
        return np.all(points @ hs[:, :3].T + hs[:, 3] < -self.tol, axis=1)

    def __call__(self, points: np.ndarray, face_index: np.ndarray) -> np.ndarray:
        """[P] bool: samples (on faces ``face_index``) strictly inside another part."""
        buried = self.exclude[face_index].copy()
        chk = self.check[face_index]
        for k in np.flatnonzero(chk.any(0)):
            idx = np.flatnonzero(chk[:, k] & ~buried)
            buried[idx[self._inside(k, points[idx])]] = True
        return buried


@dataclass
class Assembly:
    """Parts concatenated into one mesh (vertices are never merged across parts)."""

    mesh: trimesh.Trimesh
    albedo: np.ndarray  # [F] float32
    face_offsets: np.ndarray  # [K + 1] int64: part k owns faces face_offsets[k]:face_offsets[k+1]
    labels: list[str]

    @cached_property
    def burial(self) -> Burial:
        return Burial(self)

    def buried(self, points: np.ndarray, face_index: np.ndarray) -> np.ndarray:
        """[P] bool: samples (on faces ``face_index``) lying inside another part, hence never visible."""
        return self.burial(points, face_index)

    def part_meshes(self) -> list[trimesh.Trimesh]:
        """Each part as its own mesh (for tests and inspection)."""
        out = []
        for k in range(len(self.labels)):
            f = self.mesh.faces[self.face_offsets[k] : self.face_offsets[k + 1]]
            out.append(trimesh.Trimesh(self.mesh.vertices, f, process=False).copy(include_cache=False))
        for m in out:
            m.remove_unreferenced_vertices()
        return out


def assemble(parts: list[Part]) -> Assembly:
    """Concatenate parts (vertex indices offset per part, nothing merged)."""
    vo = np.cumsum([0] + [len(p.vertices) for p in parts])
    fo = np.cumsum([0] + [len(p.faces) for p in parts])
    verts = np.concatenate([p.vertices for p in parts])
    faces = np.concatenate([p.faces + vo[k] for k, p in enumerate(parts)])
    albedo = np.concatenate([p.albedo for p in parts]).astype(np.float32)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    return Assembly(mesh, albedo, fo.astype(np.int64), [p.label for p in parts])
