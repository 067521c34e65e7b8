"""Frames of a mission: the simulator's world, the scene (box) frame, the mesh file's own frame, local east-north-up
metres and WGS84.

- world -> scene: the env's placement inverted, ``p_scene = Rz(-yaw) (p_world - t) / s`` (the identity in
  evaluation: yaw 0, scale 1, translation 0).
- scene -> file: the loader's fit inverted. The loader turns the file z-up (a y-up file: ``(x, y, z) -> (x, -z, y)``),
  then scales and shifts it into the box: ``p_scene = fit_scale * zup(p_file) + fit_shift``.
- file -> local ENU metres: ``zup(p_file) * meters_per_unit``, then turned about the up axis so that the z-up frame's
  +y axis points at the compass bearing ``heading_deg`` (0: +x east, +y north, +z up).
- ENU -> WGS84: pyproj's topocentric conversion, the ENU origin (the file's origin) at ``--geo_origin``.

A view's ``yaw`` and ``pitch`` in the file frame are those of the z-up file frame (yaw about the up axis,
counter-clockwise from +x seen from above; pitch the elevation, -90 looks straight down), in degrees; ``heading`` is
the compass bearing of the view (clockwise from north), as MAVLink's waypoint yaw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "ft": 0.3048, "in": 0.0254}


def zup_from_file(p: np.ndarray, up: str) -> np.ndarray:
    """[..., 3] file coordinates -> the loader's z-up frame (a y-up file: (x, y, z) -> (x, -z, y))."""
    p = np.asarray(p, np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1) if up == "y" else p.copy()


def file_from_zup(p: np.ndarray, up: str) -> np.ndarray:
    """Inverse of :func:`zup_from_file`."""
    p = np.asarray(p, np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], -1) if up == "y" else p.copy()


@dataclass(frozen=True)
class MeshFrame:
    """How one scene's box frame relates to its mesh file.

    Attributes:
        up: the file's up axis, "y" or "z" (as the loader read it).
        fit_scale: box metres per file unit (``p_scene = fit_scale * zup(p_file) + fit_shift``).
        fit_shift: [3] box metres.
        meters_per_unit: real metres per file unit.
        heading_deg: compass bearing of the z-up file frame's +y axis (0: +y north, +x east).
    """

    up: str
    fit_scale: float
    fit_shift: np.ndarray
    meters_per_unit: float
    heading_deg: float = 0.0

    def scene_to_file(self, p: np.ndarray) -> np.ndarray:
        """[..., 3] scene (box) points -> file units and axes."""
        return file_from_zup((np.asarray(p, np.float64) - self.fit_shift) / self.fit_scale, self.up)

    def file_to_scene(self, p: np.ndarray) -> np.ndarray:
        return self.fit_scale * zup_from_file(p, self.up) + self.fit_shift

    def file_to_metric(self, p: np.ndarray) -> np.ndarray:
        """[..., 3] file points -> the z-up file frame in real metres (the frame of the safety checks)."""
        return zup_from_file(p, self.up) * self.meters_per_unit

    def metric_to_enu(self, z: np.ndarray) -> np.ndarray:
        """[..., 3] z-up metres -> local east, north, up metres (turned by ``heading_deg`` about the up axis)."""
        z = np.asarray(z, np.float64)
        c, s = math.cos(math.radians(self.heading_deg)), math.sin(math.radians(self.heading_deg))
        return np.stack([c * z[..., 0] + s * z[..., 1], -s * z[..., 0] + c * z[..., 1], z[..., 2]], -1)

    def enu_to_metric(self, e: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`metric_to_enu`."""
        e = np.asarray(e, np.float64)
        c, s = math.cos(math.radians(self.heading_deg)), math.sin(math.radians(self.heading_deg))
        return np.stack([c * e[..., 0] - s * e[..., 1], s * e[..., 0] + c * e[..., 1], e[..., 2]], -1)

    def file_to_enu(self, p: np.ndarray) -> np.ndarray:
        """[..., 3] file points -> local east, north, up metres (origin: the file's origin)."""
        return self.metric_to_enu(self.file_to_metric(p))

    def compass_heading(self, yaw_deg: np.ndarray) -> np.ndarray:
        """Compass bearing in [0, 360) (clockwise from north) of a yaw of the z-up file frame, degrees."""
        return np.mod(90.0 - np.asarray(yaw_deg, np.float64) + self.heading_deg, 360.0)

    @property
    def box_per_meter(self) -> float:
        """Box metres per real metre."""
        return self.fit_scale / self.meters_per_unit


def mesh_frame(path: str | Path, scene, up: str = "auto", meters_per_unit: float | None = None,
               heading_deg: float = 0.0):
    """The :class:`MeshFrame` of ``scene`` loaded from ``path``, and the file's mesh in the z-up frame (file units).

    The fit is the loader's own record, ``scene.meta["file_to_scene"]`` (scene = scale * z-up(file) + shift).
    ``meters_per_unit`` None: what the file says (USD), else 1 (glTF is metres)."""
    from gennbv_warp.scenes import read_mesh

    fit = scene.meta["file_to_scene"]
    mesh, _, info = read_mesh(path, fit["up"])
    mpu = float(info["meters_per_unit"] if meters_per_unit is None else meters_per_unit)
    frame = MeshFrame(fit["up"], float(fit["scale"]), np.asarray(fit["shift"], np.float64), mpu, float(heading_deg))
    return frame, mesh


def world_to_scene(p: np.ndarray, translation: np.ndarray, yaw: float, scale: float) -> np.ndarray:
    """[..., 3] world points -> the env's scene frame (its placement ``t + s Rz(yaw) p`` inverted)."""
    c, s = math.cos(-yaw), math.sin(-yaw)
    q = (np.asarray(p, np.float64) - np.asarray(translation, np.float64)) / scale
    return np.stack([c * q[..., 0] - s * q[..., 1], s * q[..., 0] + c * q[..., 1], q[..., 2]], -1)


def view_angles(poses: np.ndarray, env_yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """(yaw, pitch) in degrees of world poses [V, 5] in the z-up file frame (the fit neither turns nor tilts)."""
    yaw = np.degrees(np.asarray(poses[:, 4], np.float64) - env_yaw)
    return (yaw + 180.0) % 360.0 - 180.0, np.degrees(np.asarray(poses[:, 3], np.float64))


def enu_to_wgs84(enu: np.ndarray, origin: tuple[float, float, float]) -> np.ndarray:
    """[..., 3] local east, north, up metres around ``origin`` (lat, lon degrees, height metres) -> [..., 3] lat, lon
    degrees and height metres on WGS84 (pyproj: inverse topocentric, then geocentric -> geodetic)."""
    from pyproj import Transformer

    lat0, lon0, h0 = origin
    pipeline = (f"+proj=pipeline +step +inv +proj=topocentric +ellps=WGS84 +lat_0={lat0!r} +lon_0={lon0!r} "
                f"+h_0={h0!r} +step +inv +proj=cart +ellps=WGS84 +step +proj=unitconvert +xy_in=rad +xy_out=deg")
    tr = Transformer.from_pipeline(pipeline)
    e = np.asarray(enu, np.float64)
    lon, lat, h = tr.transform(e[..., 0], e[..., 1], e[..., 2])
    return np.stack([lat, lon, h], -1)
