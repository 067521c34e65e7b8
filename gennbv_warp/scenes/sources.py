"""A mesh file as a cache source: its fingerprint (what its scene depends on), its source key and its build."""

from __future__ import annotations

import hashlib
from functools import partial
from pathlib import Path

import numpy as np

from . import cache as _cache
from .fitting import fit_points
from .layouts import dataset_layout
from .outer_surface import outer_rejection
from .readers import Z_UP, SceneError, read_mesh


def _sha256(path: Path) -> str:
    """sha256 of a file's bytes, read in 1 MiB chunks (``hashlib.file_digest`` needs Python 3.11)."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_fingerprint(path: Path) -> list:
    """What a file's scene depends on: its bytes, and for OBJ its material files (bytes) and their textures (size,
    mtime); for .gltf the size and mtime of the files beside it (buffers, images)."""
    try:
        items: list = [_sha256(path)]
        suffix = path.suffix.lower()
        if suffix == ".obj":
            with path.open("rb") as fh:
                head = fh.read(1 << 16)
            for line in head.splitlines():
                if line.startswith(b"mtllib"):
                    mtl = path.parent / line[6:].strip().decode(errors="replace")
                    if mtl.is_file():
                        text = mtl.read_bytes()
                        items.append(hashlib.sha256(text).hexdigest())
                        for ml in text.splitlines():
                            if ml.strip().lower().startswith(b"map_kd"):
                                tex = path.parent / ml.strip().split()[-1].decode(errors="replace")
                                if tex.is_file():
                                    st = tex.stat()
                                    items.append((tex.name, st.st_size, st.st_mtime_ns))
        elif suffix == ".gltf":
            for sib in sorted(path.parent.iterdir()):
                if sib.is_file() and sib != path:
                    st = sib.stat()
                    items.append((sib.name, st.st_size, st.st_mtime_ns))
        return items
    except OSError as e:
        raise SceneError(f"{path}: could not be read ({e.strerror or e})") from e


def build_file(path: Path, fit, up: str, outer_surface: bool = True) -> _cache.Built:
    """Mesh, albedo and meta of one mesh file in the scene frame (before ground truth); top level, so that
    ``functools.partial(build_file, ...)`` pickles into a process-pool worker.

    ``meta["file_to_scene"]`` is the exact map from a file vertex ``p`` (in the file's world frame: scene-graph and
    USD transforms applied) to the scene: ``scene = scale * rotation @ p + shift``, where ``rotation`` (3 x 3) turns
    the file's ``up`` axis into +z (identity for z-up; (x, y, z) -> (x, -z, y) for y-up) and ``scale`` is scene
    metres per file unit (``meters_per_unit`` without fitting, the fitting factor with it). Inverse:
    ``p = rotation.T @ (scene - shift) / scale``.
    """
    mesh, albedo, info = read_mesh(path, up)
    unit = info["meters_per_unit"] if fit is None else 1.0
    raw = np.ptp(mesh.vertices, axis=0) * unit
    v, s, t = fit_points(np.asarray(mesh.vertices, np.float64) * unit, fit)
    mesh = type(mesh)(v, np.asarray(mesh.faces), process=False)
    meta = {
        "path": str(path), "up": info["up"], "fit": fit, "scale": float(s),
        "raw_size": [round(float(e), 6) for e in raw],
        "size_m": [round(float(e), 3) for e in np.ptp(mesh.vertices, axis=0)],
        "file_to_scene": {
            "up": info["up"], "meters_per_unit": float(info["meters_per_unit"]), "rotation": Z_UP[info["up"]],
            "scale": float(unit * s), "shift": [float(x) for x in t],
        },
        **{k: v for k, v in (dataset_layout(path) or {}).items() if k != "name"},
    }
    return _cache.Built(mesh, albedo, meta, color=info["color"], **outer_rejection(mesh, outer_surface))


def file_source(path: Path, name: str, fit, up: str, gt: dict):
    """(source key, build function, name, source string) of one mesh file; the build function is a picklable
    ``functools.partial``."""
    code = _cache.code_hash("sources", "readers", "fitting", "layouts", "outer_surface")
    skey = _cache.source_key("file", file_fingerprint(path), fit, up, code, gt)
    return skey, partial(build_file, Path(path), fit, up, gt.get("outer_surface", True)), name, str(path)
