"""Fitting a point set into the scene frame: a uniform scale into a target box, centred in x, y, base at z = 0."""

from __future__ import annotations

import numpy as np
import trimesh

DEFAULT_FIT = (15.0, 15.0, 8.0)  # metres: the target box of every built-in and loaded scene


def fit_transform(vertices: np.ndarray, fit) -> tuple[float, np.ndarray]:
    """Uniform scale s and shift t so that s * v + t fits inside the box ``fit`` (x, y, z extents, metres): the
    largest extent/target ratio decides; x, y centred on the bounding-box centre, base at z = 0."""
    lo, hi = vertices.min(0), vertices.max(0)
    ext = hi - lo
    s = 1.0 if fit is None else float(np.min(np.asarray(fit, np.float64) / np.maximum(ext, 1e-300)))
    t = -s * np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return s, t


def fit_points(vertices: np.ndarray, fit) -> tuple[np.ndarray, float, np.ndarray]:
    """``s * v + t`` of ``fit_transform``, computed as ``s * (v - anchor)`` with ``anchor = -t / s`` (the base centre)
    so that a small mesh far from the origin loses no precision. Returns (fitted [V, 3] float64, s, t)."""
    v = np.asarray(vertices, np.float64)
    s, t = fit_transform(v, fit)
    lo, hi = v.min(0), v.max(0)
    anchor = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return (v - anchor) * s, s, t


def fit_mesh(mesh: trimesh.Trimesh, fit=DEFAULT_FIT) -> tuple[trimesh.Trimesh, float]:
    """Scale ``mesh`` uniformly into the box ``fit`` (x, y, z metres; the largest ratio decides), centre x, y on the
    bounding-box centre, base at z = 0. ``fit=None`` only recentres. Returns (new mesh, scale)."""
    v, s, _ = fit_points(mesh.vertices, fit)
    return trimesh.Trimesh(v, np.asarray(mesh.faces), process=False), s
