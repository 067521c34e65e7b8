"""The outer surface of a mesh read from a file: the part of the ground truth a camera outside can see.

Artists' meshes keep faces that no camera flying around a building can see: the insides of walls, floors under
roofs, rooms without windows. Counting them would cap every coverage ratio well under 100 % (greedy, which reads the
ground truth, ended at 90.6 % FCR on ``zeroad-val`` with them). ``OuterSurface`` is a ``sample_surface`` rejection
that drops the samples from which no direction reaches the open air (``kernels.visibility``): 128 directions over
the sphere, from 1 mm off the face, blocked by the ground plane. Procedural scenes need no such test: their burial
rule already drops what lies inside another body.
"""

from __future__ import annotations

import numpy as np
import trimesh

OUTER_DIRECTIONS = 128
OUTER_OFFSET = 1.0e-3  # metres off the face
OUTER_MARGIN = 0.5  # metres added to the footprint radius for the bounding cylinder
OUTER_TAG = f"outer-v1:{OUTER_DIRECTIONS}:{OUTER_OFFSET}:{OUTER_MARGIN}"


def sphere_directions(count: int) -> np.ndarray:
    """[count, 3] float32 unit directions spread evenly over the sphere (a Fibonacci lattice)."""
    i = np.arange(count, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / count
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1).astype(np.float32)


def direction_stride(count: int) -> int:
    """A step near the golden fraction of ``count`` that is coprime with it."""
    s = max(1, int(round(count * 0.618)))
    while np.gcd(s, count) != 1:
        s += 1
    return s


class OuterSurface:
    """``reject(points [P, 3], face_index [P]) -> [P] bool`` for ``sample_surface``: True where a sample of ``mesh``
    (scene frame, z-up, the ground at its lowest z) reaches outside in none of the directions. The Warp mesh is
    built on the first call, so that the object pickles into a worker process before that; the test runs on the GPU
    where there is one (on one CPU core it takes 2-10 s for a building's samples)."""

    def __init__(self, mesh: trimesh.Trimesh, directions: int = OUTER_DIRECTIONS):
        v = np.asarray(mesh.vertices, np.float64)
        self.vertices = v.astype(np.float32)
        self.faces = np.asarray(mesh.faces, np.int32)
        self.normals = np.asarray(mesh.face_normals, np.float32)
        lo, hi = v.min(0), v.max(0)
        self.centre = 0.5 * (lo[:2] + hi[:2])
        self.radius = float(np.linalg.norm(v[:, :2] - self.centre, axis=1).max()) + OUTER_MARGIN
        self.ground = float(lo[2])
        self.directions = sphere_directions(directions)
        self.tested = self.hidden = 0  # samples tested and found hidden, over all calls
        self._mesh = None

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_mesh"} | {"_mesh": None}

    def reaches_outside(self, points: np.ndarray, face_index: np.ndarray) -> np.ndarray:
        """[P] bool: which of the samples ``points`` (on faces ``face_index``) reach outside."""
        import warp as wp

        from ..cli import quiet_startup
        from ..kernels.visibility import sample_reaches_outside

        quiet_startup()  # in a worker process, Warp is not initialised yet
        dev = "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"
        if self._mesh is None:
            self._mesh = wp.Mesh(wp.array(self.vertices, dtype=wp.vec3, device=dev),
                                 wp.array(self.faces.reshape(-1), dtype=wp.int32, device=dev))
        pts = np.asarray(points, np.float32).reshape(-1, 3)
        out = wp.zeros(len(pts), dtype=wp.int32, device=dev)
        wp.launch(sample_reaches_outside, len(pts), device=dev, inputs=[
            self._mesh.id, wp.array(pts, dtype=wp.vec3, device=dev),
            wp.array(self.normals[np.asarray(face_index)], dtype=wp.vec3, device=dev),
            wp.array(self.directions, dtype=wp.vec3, device=dev), direction_stride(len(self.directions)),
            wp.vec2(*[float(c) for c in self.centre]), self.radius, self.ground, OUTER_OFFSET, out])
        return out.numpy().astype(bool)

    def __call__(self, points: np.ndarray, face_index: np.ndarray) -> np.ndarray:
        hidden = ~self.reaches_outside(points, face_index)
        self.tested += len(hidden)
        self.hidden += int(hidden.sum())
        return hidden

    def report(self) -> dict:
        """For a scene's meta: the share of the (area-weighted) samples found hidden."""
        return {"hidden_surface_share": round(self.hidden / max(self.tested, 1), 4)}


def outer_rejection(mesh: trimesh.Trimesh, outer_surface: bool) -> dict:
    """The ``reject`` and ``reject_tag`` fields of a ``cache.Built`` for a mesh read from a file."""
    return {"reject": OuterSurface(mesh), "reject_tag": OUTER_TAG} if outer_surface else {}
