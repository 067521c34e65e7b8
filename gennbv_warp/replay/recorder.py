"""The recorder: logs NBV episodes of a simulator to a rerun recording (rerun-sdk >= 0.46).

One recording holds, for each recorded env ``n`` (only those asked for, to keep it cheap), on the timeline ``view``
(0 is the fixed reset view, then one step per chosen view):

| entity | archetype | content |
| --- | --- | --- |
| ``/`` | ViewCoordinates (static) | the world is right-handed, z up |
| ``env_n/mesh`` | Mesh3D (static) | the scene mesh in the world: face / vertex colours of ``Scene.color``, else grey |
| ``env_n/mesh/texture_i`` | Mesh3D (static) | texture mode: the faces of texture ``i`` with its image and uvs |
| ``env_n/camera`` | Transform3D + Pinhole (static) | the camera pose and intrinsics (the frustum) |
| ``env_n/camera/depth`` | DepthImage | depth along the optical axis, metres (misses are 0, i.e. invalid) |
| ``env_n/camera/gray`` | Image | the grayscale image (misses, the sky, are 0: the simulator renders no ground) |
| ``env_n/camera/rgb`` | Image | the RGB image ``sim.rgb``, when the simulator renders it (``SimCfg.color = "rgb"``) |
| ``env_n/trajectory`` | LineStrips3D | camera positions so far |
| ``env_n/occupancy/occupied`` | Boxes3D | occupied grid cells (orange) |
| ``env_n/occupancy/free`` | Boxes3D | free grid cells (translucent blue; the blueprint hides them) |
| ``env_n/scan`` | Points3D | the accumulated scanned points (world, voxel-downsampled) |
| ``curves/env_n/coverage`` | Scalars | coverage ratio (CR of the occupancy grid) |
| ``curves/env_n/scanned_coverage`` | Scalars | scanned CR (GenNBV's released code) |
| ``curves/env_n/surface_coverage`` | Scalars | fine surface coverage |

The mesh is coloured from its scene whatever the simulator's ``color``; a grey scene (``Scene.color`` None) shows
its albedo. In texture mode ``env_n/mesh`` holds the untextured faces.

The recording carries its blueprint (:func:`~gennbv_warp.replay.blueprint.replay_blueprint`), so ``rerun FILE`` and
the web viewer open on the layout built for it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np
import rerun as rr
import torch

from gennbv_warp.metrics import ScanAccumulator
from gennbv_warp.replay.blueprint import TIMELINE, curves_root, env_root, replay_blueprint

OCCUPIED_RGBA = (255, 140, 30, 255)
FREE_RGBA = (80, 160, 255, 40)
TRAJECTORY_RGBA = (230, 40, 200, 255)
FRUSTUM_DEPTH = 1.5  # metres from the camera to the drawn image plane
CELL_EDGE_RADIUS = 0.01  # metres: thin cell edges, the house shows between them
CURVES = {  # curve entity -> (legend, colour)
    "coverage": ("CR (occupancy)", (255, 140, 30)),
    "scanned_coverage": ("CR (scanned)", (80, 160, 255)),
    "surface_coverage": ("surface coverage", (120, 200, 90)),
}


def square_pinhole(res: int, fov_deg: float, image_plane_distance: float) -> rr.Pinhole:
    """rerun's Pinhole of the simulator's square ``res`` x ``res`` camera (vertical = horizontal FOV ``fov_deg``),
    RDF, its image plane drawn ``image_plane_distance`` in front. Given as a focal length in pixels and the image size:
    rerun's ``Pinhole(fov_y=, aspect_ratio=)`` would describe a 1 x 1 pixel image and ignore ``resolution``."""
    focal = 0.5 * res / math.tan(0.5 * math.radians(fov_deg))
    return rr.Pinhole(focal_length=focal, width=res, height=res, camera_xyz=rr.ViewCoordinates.RDF,
                      image_plane_distance=image_plane_distance)


def camera_axes(pose: np.ndarray) -> np.ndarray:
    """[3, 3] rotation whose columns are the camera's right, down and forward axes in the world (rerun's RDF
    convention) for a pose (x, y, z, pitch, yaw)."""
    p, y = float(pose[3]), float(pose[4])
    f = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    r = np.array([math.sin(y), -math.cos(y), 0.0])
    u = np.cross(r, f)
    return np.stack([r, -u, f], axis=1)


def _transform_vertices(v: np.ndarray, t: np.ndarray, yaw: float, scale: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (t + scale * v.astype(np.float64) @ rz.T).astype(np.float32)


def _vec3(x) -> np.ndarray:
    return np.broadcast_to(np.asarray(x, np.float64), (3,)).copy()


def _rgb8(rgb: np.ndarray) -> np.ndarray:
    """Colours in [0, 1] (any leading shape, last axis 3) as rounded uint8."""
    return np.clip(np.rint(np.asarray(rgb, np.float64) * 255.0), 0, 255).astype(np.uint8)


def _mesh(corners: np.ndarray, rgb: np.ndarray, uv: np.ndarray | None = None, texture=None) -> rr.Mesh3D:
    """A Mesh3D of unshared vertices (each face keeps its own colours): ``corners`` [F, 3, 3] world positions,
    ``rgb`` [F, 3, 3] corner colours in [0, 1]; ``uv`` [F, 3, 2] (trimesh's, v = 1 at the top row) and ``texture``
    [H, W, 3] uint8 for a textured part, whose texels rerun multiplies by the corner colours."""
    tri = corners.reshape(-1, 3).astype(np.float32)
    texcoords = None
    if uv is not None:  # rerun's v runs down from the top row
        uv = uv.reshape(-1, 2)
        texcoords = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1).astype(np.float32)
    return rr.Mesh3D(vertex_positions=tri, triangle_indices=np.arange(len(tri), dtype=np.uint32).reshape(-1, 3),
                     vertex_colors=_rgb8(rgb.reshape(-1, 3)), vertex_texcoords=texcoords, albedo_texture=texture)


def scene_meshes(corners: np.ndarray, face_albedo: np.ndarray, color) -> list[tuple[str, rr.Mesh3D]]:
    """(entity path under the env's root, Mesh3D) of a scene whose faces' corners are ``corners`` [F, 3, 3]: ``mesh``
    coloured by the grey albedo (``color`` None), the face or the vertex colours of its ``SurfaceColor``; in texture
    mode ``mesh`` holds the untextured faces (``face_rgb``) and ``mesh/texture_<i>`` the faces of texture ``i``,
    their corner colours the material's factor ``face_rgb``."""
    if color is None:
        rgb = np.repeat(np.asarray(face_albedo, np.float64)[:, None], 3, axis=1)
    else:
        rgb = color.corner_rgb if color.mode == "vertex" else color.face_rgb
    if rgb.ndim == 2:
        rgb = np.repeat(rgb[:, None], 3, axis=1)  # one colour per face -> its three corners
    if color is None or color.mode != "texture":
        return [("mesh", _mesh(corners, rgb))]
    untextured = color.face_texture < 0
    out = [("mesh", _mesh(corners[untextured], rgb[untextured]))] if untextured.any() else []
    for i, texture in enumerate(color.textures):
        keep = color.face_texture == i
        if keep.any():
            out.append((f"mesh/texture_{i}", _mesh(corners[keep], rgb[keep], color.corner_uv[keep], texture)))
    return out


def prepare_rrd_path(path: str) -> None:
    """Create the folders above the recording file ``path``; ``ValueError`` naming it where it is a folder or a file
    stands where one of its folders would go (rerun's own error says only "Failed to create file")."""
    path = os.fspath(path)
    if os.path.isdir(path) or path.endswith(("/", os.sep)):
        raise ValueError(f"{path}: names a folder, not a recording file "
                         f"(give e.g. {os.path.join(path, 'episode.rrd')})")
    from gennbv_warp.cli import file_in_the_way

    folder = os.path.dirname(os.path.abspath(path))
    above = file_in_the_way(folder)
    if above is not None:
        raise ValueError(f"{path}: {above} is a file, not a folder")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{path}: cannot create its folder {folder}: {err.strerror}") from err


class ReplayRecorder:
    """Logs the envs ``env_ids`` of a :class:`~gennbv_warp.simulator.Simulator` to rerun.

    Args:
        sim: the simulator (read only: poses, depth, gray, rgb if ``cfg.color == "rgb"``, hits, voxel_class,
            occupancy_coverage, scanned_coverage, surface_coverage).
        scenes: the scenes the simulator was built with (indexed by ``sim.scene_ids``).
        env_ids: envs to record (default: the first); one given twice is recorded once.
        path: write an ``.rrd`` file there (its folders are created; a folder is refused); ``spawn``: open the rerun
            viewer instead.
        scan_voxel: voxel edge (metres) of the recorded scanned cloud.
        free_voxels: log free cells too (can be many on fine grids).
    """

    def __init__(self, sim, scenes: Sequence, env_ids: Sequence[int] = (0,), path: str | None = None,
                 spawn: bool = False, scan_voxel: float = 0.1, free_voxels: bool = True,
                 application_id: str = "gennbv_warp"):
        from gennbv_warp.policies.baselines import env_transforms

        if path is None and not spawn:
            raise ValueError("ReplayRecorder needs a path (.rrd) or spawn=True")
        self.sim, self.scenes = sim, scenes
        self.env_ids = list(dict.fromkeys(int(e) for e in env_ids))  # each env once, in the order given
        bad = [e for e in self.env_ids if not 0 <= e < sim.num_envs]
        if bad:
            raise ValueError(f"record_envs {bad} out of range: the simulator has {sim.num_envs} envs")
        self.free_voxels = free_voxels
        self.rec = rr.RecordingStream(application_id)
        if path is not None:
            prepare_rrd_path(path)
            self.rec.save(path)
        else:
            self.rec.spawn()
        cfg = sim.cfg
        self.res, self.far = int(cfg.res), float(cfg.far)
        self.rgb = cfg.color == "rgb"
        self.pinhole = square_pinhole(self.res, float(cfg.fov_deg), FRUSTUM_DEPTH)
        self.grid_lo, self.grid_hi = _vec3(cfg.grid_lo), _vec3(cfg.grid_hi)
        self.grid_res = int(cfg.grid_res)
        self.cell = (self.grid_hi - self.grid_lo) / self.grid_res
        t, yaw, scale = (x.detach().cpu().numpy().astype(np.float64) for x in env_transforms(sim))
        self._t, self._yaw, self._scale = t, yaw, scale
        sel = self.env_ids
        self.scan = ScanAccumulator(np.zeros((len(sel), 3)), np.zeros(len(sel)), np.ones(len(sel)), voxel=scan_voxel)
        self.trajectory: list[list[np.ndarray]] = [[] for _ in sel]
        # depth colours span the world box's diagonal, the same at every view (misses are 0 and not drawn)
        self.depth_range = (0.0, float(np.linalg.norm(self.grid_hi - self.grid_lo)))
        self._log_static()

    def _log_static(self) -> None:
        """The blueprint, the world's up axis, the camera intrinsics, the meshes and the curves' legends."""
        scene_ids = self.sim.scene_ids.detach().cpu().numpy()
        scenes = [self.scenes[int(scene_ids[n])] for n in self.env_ids]
        centres = [self._t[n] + [0.0, 0.0, 0.5 * self._scale[n] * float(np.max(sc.vertices[:, 2]))]
                   for n, sc in zip(self.env_ids, scenes)]
        self.rec.send_blueprint(replay_blueprint(self.env_ids, centres, rgb=self.rgb))
        self.rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for n, sc in zip(self.env_ids, scenes):
            self.rec.log(f"{env_root(n)}/camera", self.pinhole, static=True)
            v = _transform_vertices(sc.vertices, self._t[n], float(self._yaw[n]), float(self._scale[n]))
            for path, mesh in scene_meshes(v[np.asarray(sc.faces)], sc.face_albedo, sc.color):
                self.rec.log(f"{env_root(n)}/{path}", mesh, static=True)
            for curve, (label, rgb) in CURVES.items():
                self.rec.log(f"{curves_root(n)}/{curve}", rr.SeriesLines(names=label, colors=rgb, widths=2.0),
                             static=True)

    def _log_cells(self, entity: str, mask: torch.Tensor, rgba) -> None:
        """Boxes at the grid cells where ``mask`` [R, R, R] (z, y, x) is true."""
        kji = torch.nonzero(mask).cpu().numpy()
        centres = (self.grid_lo + (kji[:, ::-1] + 0.5) * self.cell).astype(np.float32)
        self.rec.log(entity, rr.Boxes3D(centers=centres, half_sizes=np.broadcast_to(self.cell / 2, centres.shape),
                                        colors=rgba, radii=CELL_EDGE_RADIUS))

    def log_view(self, view: int) -> None:
        """Log the current state of the recorded envs at ``view`` on the ``view`` timeline."""
        sim, ids = self.sim, torch.as_tensor(self.env_ids, device=self.sim.depth.device)
        poses = sim.poses[ids].detach().cpu().numpy()
        depth = sim.depth[ids]
        valid = depth < self.far
        self.scan.add(sim.hits[ids], valid)
        depth_np = torch.where(valid, depth, torch.zeros_like(depth)).cpu().numpy()
        gray = (sim.gray[ids].clamp(0, 1) * 255).to(torch.uint8).cpu().numpy()
        rgb = None  # [n, H, W, 3], rerun's channel order
        if self.rgb:
            rgb = (sim.rgb[ids].clamp(0, 1) * 255).to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()
        vclass = sim.voxel_class[ids]
        cov = sim.occupancy_coverage[ids].cpu().numpy()
        scan_cov = sim.scanned_coverage[ids].cpu().numpy()
        scov = sim.surface_coverage[ids].cpu().numpy()
        self.rec.set_time(TIMELINE, sequence=int(view))
        for k, n in enumerate(self.env_ids):
            root = env_root(n)
            pos = poses[k, :3]
            self.trajectory[k].append(pos.copy())
            self.rec.log(f"{root}/camera", rr.Transform3D(translation=pos, mat3x3=camera_axes(poses[k])))
            self.rec.log(f"{root}/camera/depth", rr.DepthImage(depth_np[k], meter=1.0, colormap="turbo",
                                                               depth_range=self.depth_range))
            self.rec.log(f"{root}/camera/gray", rr.Image(gray[k], color_model="L"))
            if rgb is not None:
                self.rec.log(f"{root}/camera/rgb", rr.Image(rgb[k], color_model="RGB"))
            self.rec.log(f"{root}/trajectory", rr.LineStrips3D([np.stack(self.trajectory[k])], colors=TRAJECTORY_RGBA,
                                                              radii=0.06))
            self._log_cells(f"{root}/occupancy/occupied", vclass[k] == 2, OCCUPIED_RGBA)
            if self.free_voxels:
                self._log_cells(f"{root}/occupancy/free", vclass[k] == 1, FREE_RGBA)
            self.rec.log(f"{root}/scan", rr.Points3D(self.scan.points(k).astype(np.float32), radii=0.03))
            for curve, values in (("coverage", cov), ("scanned_coverage", scan_cov), ("surface_coverage", scov)):
                self.rec.log(f"{curves_root(n)}/{curve}", rr.Scalars(float(values[k])))

    def close(self) -> None:
        """Flush everything to the file or viewer."""
        self.rec.flush()
