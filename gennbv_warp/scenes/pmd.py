"""Pyrogenesis Model Data (``.pmd``), 0 A.D.'s binary mesh format: a reader into numpy arrays.

The layout (little-endian, as 0 A.D.'s ``source/graphics/ModelDef.cpp`` reads it; versions 3 and 4):

    header    char magic[4] = "PSMD", u32 version, u32 size of the data after the header
    vertices  u32 V; version 4: u32 S, the UV sets per vertex (version 3: S = 1);
              V x {f32 position[3], f32 normal[3], f32 uv[S][2], u8 bone[4], f32 weight[4]}   (bone 0xFF: none)
    faces     u32 F; F x u16 vertex[3]
    bones     u32 B; B x {f32 translation[3], f32 rotation[4]}  (the bind pose; quaternion x, y, z, w)
    props     u32 P; P x {u32 n, char name[n], f32 translation[3], f32 rotation[4], u8 bone}

Positions and normals are in the game's left-handed y-up frame (for skinned meshes: in world space at the bind
pose), in the game's units. Versions 1 and 2 stored skinned vertices relative to their bones and are not read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAGIC = b"PSMD"
VERSIONS = (3, 4)
NO_BONE = 0xFF
_HEADER = np.dtype([("magic", "S4"), ("version", "<u4"), ("data_size", "<u4")])
_BONE = np.dtype([("translation", "<f4", 3), ("rotation", "<f4", 4)])
_PROP_TAIL = np.dtype([("translation", "<f4", 3), ("rotation", "<f4", 4), ("bone", "u1")])


class PMDError(ValueError):
    """A .pmd file that cannot be read; the message names the file and the reason."""


def vertex_dtype(uv_sets: int) -> np.dtype:
    """The packed record of one vertex with ``uv_sets`` UV pairs."""
    return np.dtype([("position", "<f4", 3), ("normal", "<f4", 3), ("uv", "<f4", (int(uv_sets), 2)),
                     ("bone", "u1", 4), ("weight", "<f4", 4)])


@dataclass(frozen=True, eq=False)
class PMDModel:
    """One .pmd file's arrays, in the file's frame (left-handed, y-up) and units.

    Attributes:
        version: 3 or 4.
        positions, normals: [V, 3] float32.
        uvs: [V, S, 2] float32 (S UV sets).
        blend_bones: [V, 4] uint8 bone indices (0xFF: none). blend_weights: [V, 4] float32.
        faces: [F, 3] int64 vertex indices (stored as u16).
        bones: [B, 7] float32 bind pose: translation xyz, rotation quaternion xyzw.
        prop_points: ``(name, translation [3], rotation [4] xyzw, bone)`` per prop point (where props attach).
    """

    version: int
    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    blend_bones: np.ndarray
    blend_weights: np.ndarray
    faces: np.ndarray
    bones: np.ndarray
    prop_points: tuple[tuple[str, np.ndarray, np.ndarray, int], ...]

    def z_up(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions, normals) [V, 3] float64 in a right-handed z-up frame: (x, y, z) -> (x, z, y), the inverse of
        the swap with which 0 A.D.'s COLLADA converter made them, so faces keep their winding (counter-clockwise
        seen from where the stored normals point)."""
        return (np.asarray(self.positions, np.float64)[:, [0, 2, 1]],
                np.asarray(self.normals, np.float64)[:, [0, 2, 1]])


class _Cursor:
    """Reads consecutive sections of ``data``, each checked against the bytes left."""

    def __init__(self, data: bytes, name: str, end: int):
        self.data, self.name, self.pos, self.end = data, name, _HEADER.itemsize, end

    def array(self, dtype, count: int, what: str) -> np.ndarray:
        dtype = np.dtype(dtype)
        need = dtype.itemsize * int(count)
        if self.pos + need > self.end:
            raise PMDError(f"{self.name}: truncated in the {what} ({count} x {dtype.itemsize} bytes at offset "
                           f"{self.pos}, {self.end - self.pos} left)")
        out = np.frombuffer(self.data, dtype, int(count), self.pos)
        self.pos += need
        return out

    def u32(self, what: str) -> int:
        return int(self.array("<u4", 1, what)[0])


def read_pmd(data: bytes, name: str = "<pmd>") -> PMDModel:
    """Parse the bytes of a .pmd file (versions 3 and 4). Raises PMDError naming ``name`` and the reason: not a
    PSMD file, another version, truncated, a face index out of range, a non-finite position."""
    data = bytes(data)
    if len(data) < _HEADER.itemsize:
        raise PMDError(f"{name}: not a .pmd file ({len(data)} bytes, shorter than the header)")
    head = np.frombuffer(data, _HEADER, 1)[0]
    if head["magic"] != MAGIC:
        raise PMDError(f"{name}: not a .pmd file (magic {bytes(head['magic'])!r}, expected {MAGIC!r})")
    version = int(head["version"])
    if version not in VERSIONS:
        raise PMDError(f"{name}: PMD version {version} is not supported (only {' and '.join(map(str, VERSIONS))})")
    end = _HEADER.itemsize + int(head["data_size"])
    if end > len(data):
        raise PMDError(f"{name}: truncated (header says {head['data_size']} data bytes, the file has "
                       f"{len(data) - _HEADER.itemsize})")
    cur = _Cursor(data, name, end)
    num_vertices = cur.u32("vertex count")
    uv_sets = 1 if version == 3 else cur.u32("UV set count")
    if uv_sets > 16:
        raise PMDError(f"{name}: {uv_sets} UV sets per vertex (corrupt header?)")
    vert = cur.array(vertex_dtype(uv_sets), num_vertices, "vertices")
    faces = cur.array("<u2", 3 * cur.u32("face count"), "faces").reshape(-1, 3).astype(np.int64)
    bones = cur.array(_BONE, cur.u32("bone count"), "bones")
    props = []
    for k in range(cur.u32("prop point count")):  # variable-length names: one record at a time (a few per file)
        n = cur.u32(f"prop point {k}")
        label = cur.array("S1", n, f"prop point {k} name").tobytes().decode("utf-8", "replace")
        tail = cur.array(_PROP_TAIL, 1, f"prop point {k}")[0]
        props.append((label, tail["translation"].copy(), tail["rotation"].copy(), int(tail["bone"])))
    if len(faces) and faces.max() >= num_vertices:
        raise PMDError(f"{name}: face index {int(faces.max())} out of range ({num_vertices} vertices)")
    if not np.isfinite(vert["position"]).all():
        raise PMDError(f"{name}: {int((~np.isfinite(vert['position']).all(1)).sum())} vertices are NaN or inf")
    return PMDModel(
        version=version, positions=vert["position"].copy(), normals=vert["normal"].copy(), uvs=vert["uv"].copy(),
        blend_bones=vert["bone"].copy(), blend_weights=vert["weight"].copy(), faces=faces,
        bones=np.column_stack([bones["translation"], bones["rotation"]]).astype(np.float32).reshape(-1, 7),
        prop_points=tuple(props),
    )
