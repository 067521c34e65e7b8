"""Safety and cost of a flight path in real metres: clearance of each straight segment from the real-size mesh
(Warp closest-point queries on sampled points), path length and flight time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from gennbv_warp.kernels.clearance import segment_clearance


class RealMesh:
    """The building at its real size (metres, z-up, the file's origin) as a ``wp.Mesh`` on ``device``.

    Warp works in float32, whose spacing is 0.5 m at 5e6 m: the mesh and the query points are taken relative to the
    mesh's bounds centre (``centre``, float64) before they become float32, so a georeferenced mesh far from its
    file's origin keeps centimetres."""

    def __init__(self, vertices_m: np.ndarray, faces: np.ndarray, device: str = "cpu"):
        self.device = device
        self.vertices = np.asarray(vertices_m, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self.centre = (self.vertices.min(0) + self.vertices.max(0)) / 2.0
        self.mesh = wp.Mesh(points=wp.array(self._local(self.vertices), dtype=wp.vec3, device=device),
                            indices=wp.array(self.faces.astype(np.int32).ravel(), dtype=wp.int32, device=device))
        self.max_dist = float(10.0 * np.ptp(self.vertices, axis=0).max() + 1e3)

    def _local(self, points: np.ndarray) -> np.ndarray:
        """[M, 3] float32 points relative to ``centre`` (the frame of ``mesh``)."""
        return (np.asarray(points, np.float64).reshape(-1, 3) - self.centre).astype(np.float32)

    def clearance(self, a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
        """[M] smallest distance (metres) from the mesh of points sampled every ``step`` metres along the segments
        ``a[m] -> b[m]`` ([M, 3] each; a == b gives the point's distance)."""
        a, b = self._local(a), self._local(b)
        if len(a) == 0:
            return np.zeros(0, np.float64)
        out = wp.empty(len(a), dtype=wp.float32, device=self.device)
        wp.launch(segment_clearance, dim=len(a), device=self.device,
                  inputs=[self.mesh.id, wp.array(a, dtype=wp.vec3, device=self.device),
                          wp.array(b, dtype=wp.vec3, device=self.device), float(step), self.max_dist, out])
        return out.numpy().astype(np.float64)


@dataclass
class PathReport:
    """Safety and cost of one flight path (all metres, seconds).

    Attributes:
        waypoints: [K, 3] the path's corners, z-up file frame in metres (launch climb, views, return).
        segment_clearance: [K - 1] smallest sampled distance of each segment from the mesh.
        view_clearance: [V] distance of each view from the mesh.
        step: sample spacing; a segment's true minimum is at most step / 2 below its sampled one.
        length: path length. flight_time: length / speed plus the holds at the views.
    """

    waypoints: np.ndarray
    segment_clearance: np.ndarray
    view_clearance: np.ndarray
    step: float
    length: float
    flight_time: float

    @property
    def min_clearance(self) -> float:
        """The sampled minimum over the path (the true one is at most ``step / 2`` lower)."""
        return float(self.segment_clearance.min()) if len(self.segment_clearance) else float("inf")

    def closest_segment(self) -> int:
        return int(np.argmin(self.segment_clearance))


def path_length(points: np.ndarray) -> float:
    """Length of the polyline through ``points`` [K, 3]."""
    return float(np.linalg.norm(np.diff(np.asarray(points, np.float64), axis=0), axis=1).sum())


def check_path(real: RealMesh, waypoints: np.ndarray, views: np.ndarray, speed: float, hold_s: float,
               step: float) -> PathReport:
    """Clearance, length and flight time of the polyline ``waypoints`` [K, 3] whose views are ``views`` [V, 3]."""
    w = np.asarray(waypoints, np.float64)
    seg = real.clearance(w[:-1], w[1:], step)
    length = path_length(w)
    return PathReport(w, seg, real.clearance(views, views, step), float(step), length,
                      length / float(speed) + hold_s * len(views))
