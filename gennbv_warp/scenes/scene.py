"""The Scene record: one building's geometry, albedo, colour and ground truth, in its own (mesh) frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

COLOR_MODES = ("face", "vertex", "texture")  # SurfaceColor.mode; the index is the kernels' mode number


@dataclass(frozen=True, eq=False)
class SurfaceColor:
    """The RGB of a scene's faces (all in [0, 1], the file's values: no colour-space conversion), in one of three modes:

    - "face": ``face_rgb`` [F, 3] float32 is the colour of each face;
    - "vertex": ``corner_rgb`` [F, 3, 3] float32, the colour at each face corner (per-vertex or face-varying
      colours), interpolated with the hit's barycentric coordinates;
    - "texture": ``corner_uv`` [F, 3, 2] float32 texture coordinates per face corner, ``face_texture`` [F] int32
      (index into ``textures``, -1: untextured) and ``textures``, a tuple of [H, W, 3] uint8 images (row 0 at the
      top, v = 1); a textured face's colour is the bilinear texel at the interpolated uv (repeat wrap) times its
      ``face_rgb`` (the material's colour factor), an untextured face's is ``face_rgb``.
    """

    face_rgb: np.ndarray
    corner_rgb: np.ndarray | None = None
    corner_uv: np.ndarray | None = None
    face_texture: np.ndarray | None = None
    textures: tuple = ()

    @property
    def mode(self) -> str:
        if self.corner_uv is not None:
            return "texture"
        return "vertex" if self.corner_rgb is not None else "face"

    def subset(self, keep: np.ndarray) -> SurfaceColor:
        """The colours of the faces ``keep`` (a bool mask or an index array over the faces), in that order."""
        def take(a):
            return None if a is None else a[keep]
        return SurfaceColor(self.face_rgb[keep], take(self.corner_rgb), take(self.corner_uv),
                            take(self.face_texture), self.textures)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by name (for the disk cache and the cache key): the set fields, textures as ``texture_<i>``."""
        out = {k: getattr(self, k) for k in ("face_rgb", "corner_rgb", "corner_uv", "face_texture")}
        out.update({f"texture_{i}": t for i, t in enumerate(self.textures)})
        return {k: v for k, v in out.items() if v is not None}

    @classmethod
    def from_arrays(cls, arrays: dict) -> SurfaceColor:
        textures = tuple(arrays[f"texture_{i}"] for i in range(sum(k.startswith("texture_") for k in arrays)))
        return cls(arrays["face_rgb"], arrays.get("corner_rgb"), arrays.get("corner_uv"), arrays.get("face_texture"),
                   textures)


@dataclass(frozen=True, eq=False)
class Scene:
    """A preprocessed scene. All lengths in metres, z-up, base at z = 0, footprint centred on x = y = 0, except the
    procedural structures (``structures-*``), which lie off-centre by ``meta["shift_m"]`` (within 7.5 m of the axis).

    Attributes:
        name: unique, human-readable name (file stem or ``houses-train/000123``).
        vertices: [V, 3] float32.
        faces: [F, 3] int32, counter-clockwise seen from outside (outward normals) where the mesh is closed.
        face_albedo: [F] float32 in [0, 1], the grey albedo of each face (what ``SimCfg.color = "gray"`` renders).
        surface_points: [P, 3] float32, area-weighted samples on the surface (ground truth for accuracy and for the
            per-env coarse surface voxels).
        fine_voxel_size: edge of the fine ground-truth voxels, metres (<= 0.25).
        fine_origin: [3] float32, min corner of the fine voxel lattice.
        fine_dims: [3] int32, lattice size (nx, ny, nz).
        fine_voxels: [S] int64, sorted unique linear keys ``i + nx * (j + ny * k)`` of lattice voxels that hold surface.
        source: where it came from (a path, or ``procedural:<split>:<seed>``).
        meta: free-form facts about the scene (generator spec, dataset layout fields, fitting scale), JSON-safe.
            A scene loaded from a file has ``meta["file_to_scene"] = {"up", "meters_per_unit", "rotation" (3 x 3),
            "scale", "shift" (3)}``: a file vertex ``p`` (scene-graph / USD transforms applied) is at
            ``scale * rotation @ p + shift`` in the scene, so ``p = rotation.T @ (v - shift) / scale``
            (``rotation`` turns the file's up axis into +z; ``scale`` is scene metres per file unit).
        color: the faces' RGB (``SurfaceColor``) for ``SimCfg.color = "rgb"``, or None: grey, the albedo in all three
            channels.

    Ground truth leaves out the faces lying in the ground plane (z = 0), which no camera above the ground sees, and,
    for procedural scenes, the pieces of surface buried inside another of the scene's closed bodies.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_albedo: np.ndarray
    surface_points: np.ndarray
    fine_voxel_size: float
    fine_origin: np.ndarray
    fine_dims: np.ndarray
    fine_voxels: np.ndarray
    source: str = ""
    meta: dict = field(default_factory=dict)
    color: SurfaceColor | None = None

    @property
    def bounds(self) -> np.ndarray:
        """[2, 3] float32: min and max corner of the vertices."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)]).astype(np.float32)

    @property
    def num_triangles(self) -> int:
        return int(len(self.faces))
