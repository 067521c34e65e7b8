"""A rerun recording of a mission at the building's real size, in local east-north-up metres around the geo origin.

| entity | archetype | content |
| --- | --- | --- |
| ``mission/mesh`` | Mesh3D (static) | the building, real size |
| ``mission/path`` | LineStrips3D (static) | the flight path: launch, climb, views, return |
| ``mission/views`` | Points3D (static) | the view positions, labelled by index |
| ``mission/camera`` | Transform3D + Pinhole | the camera at the view (timeline ``view``) |
| ``mission/camera/gray``, ``mission/camera/depth`` | Image, DepthImage | what it sees (depth in real metres) |
| ``curves/coverage``, ``curves/scanned_coverage`` | Scalars | the CRs after each view |
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import rerun as rr

from gennbv_warp.replay.recorder import square_pinhole

TIMELINE = "view"


def enu_camera_axes(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """[3, 3] columns: the camera's right, down and forward axes (rerun's RDF) for a yaw (counter-clockwise from
    east) and pitch in ENU, degrees."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    f = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    r = np.array([math.sin(y), -math.cos(y), 0.0])
    return np.stack([r, -np.cross(r, f), f], axis=1)


def record_mission(m, path: str | Path, fov_deg: float = 90.0) -> Path:
    """Write the recording of mission ``m`` (a :class:`~gennbv_warp.mission.run.Mission`) to ``path``."""
    path = Path(path)
    rec = rr.RecordingStream("gennbv_warp_mission")
    rec.save(str(path))
    f = m.frame
    rec.log("mission", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    verts = f.metric_to_enu(m.real.vertices).astype(np.float32)
    rec.log("mission/mesh", rr.Mesh3D(vertex_positions=verts, triangle_indices=m.real.faces.astype(np.uint32),
                                      albedo_factor=[0.75, 0.75, 0.75, 1.0]), static=True)
    rec.log("mission/path", rr.LineStrips3D([f.metric_to_enu(m.report.waypoints).astype(np.float32)],
                                            colors=[(255, 165, 0)]), static=True)
    enu = f.metric_to_enu(m.metric).astype(np.float32)
    rec.log("mission/views", rr.Points3D(enu, radii=0.3, labels=[str(i) for i in range(len(enu))]), static=True)
    pinhole = square_pinhole(m.gray.shape[-1], fov_deg, image_plane_distance=1.0)  # the same at every view
    to_m = 1.0 / (m.env_scale * f.box_per_meter)
    for i in range(len(enu)):
        rec.set_time(TIMELINE, sequence=i)
        rec.log("mission/camera", rr.Transform3D(translation=enu[i],
                                                 mat3x3=enu_camera_axes(m.yaw[i] - f.heading_deg, m.pitch[i])))
        rec.log("mission/camera", pinhole)
        depth = np.where(m.depth[i] < m.far, m.depth[i] * to_m, 0.0).astype(np.float32)
        rec.log("mission/camera/depth", rr.DepthImage(depth, meter=1.0))
        rec.log("mission/camera/gray", rr.Image(m.gray[i].astype(np.float32), color_model="L"))
        rec.log("curves/coverage", rr.Scalars(float(m.coverage[i])))
        rec.log("curves/scanned_coverage", rr.Scalars(float(m.scan_coverage[i])))
    rec.flush()
    rec.disconnect()
    return path
