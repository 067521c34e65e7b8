"""A mesh file as a cache source: its fingerprint (what its scene depends on), its source key and its build."""

from __future__ import annotations

import hashlib
import json
import mmap
import os
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from . import cache as _cache
from .fitting import fit_points
from .layouts import dataset_layout
from .outer_surface import outer_rejection
from .readers import Z_UP, SceneError, gltf_json, read_mesh


def _sha256(path: Path) -> str:
    """sha256 of a file's bytes, read in 1 MiB chunks (``hashlib.file_digest`` needs Python 3.11)."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# Files a mesh never reads from beside it (other meshes): left out of the folder stamp.
_MESH_SUFFIXES = {".obj", ".gltf", ".glb", ".ply", ".off", ".stl", ".usd", ".usda", ".usdc", ".usdz", ".pmd"}
MAX_STAMPED = 4096  # a folder tree with more files than this is stamped only at its top level


def _folder_stamp(folder: Path, stamps: dict | None = None) -> str:
    """Digest of (relative path, size, mtime) of the files that an OBJ / glTF in ``folder`` may read: every file of
    its folder tree but meshes and the scene cache (when it lies in the tree, its writes would change the stamp); a
    tree of more than ``MAX_STAMPED`` files gives its top folder's files only. ``stamps`` (one load's dict) keeps it
    per folder, so that a folder of N OBJs is walked once."""
    if stamps is not None and folder in stamps:
        return stamps[folder]
    cache = Path(os.path.abspath(_cache.cache_dir()))
    out = []
    for f in _tree_files(folder):
        if f.suffix.lower() not in _MESH_SUFFIXES and cache not in Path(os.path.abspath(f)).parents:
            st = f.stat()
            out.append((f.relative_to(folder).as_posix(), st.st_size, st.st_mtime_ns))
    digest = hashlib.sha256(json.dumps(out).encode()).hexdigest()
    if stamps is not None:
        stamps[folder] = digest
    return digest


def _tree_files(folder: Path) -> list[Path]:
    """The files under ``folder`` (one walk), sorted; the top folder's alone if there are more than ``MAX_STAMPED``."""
    found: list[Path] = []
    for root, _, names in os.walk(folder):
        found += [Path(root) / n for n in names]
        if len(found) > MAX_STAMPED:
            found = [f for f in folder.iterdir() if f.is_file()]
            break
    return sorted(found)


def _mtllib(path: Path) -> str | None:
    """The MTL an OBJ names as trimesh reads it: the rest of the line after the file's first "mtllib"."""
    if path.stat().st_size == 0:
        return None
    with path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        at = mm.find(b"mtllib")
        if at < 0:
            return None
        end = mm.find(b"\n", at)
        return mm[at + 6 : end if end >= 0 else len(mm)].decode("utf-8", "replace").strip() or None


_MTL_MAPS = ("map_", "bump", "disp", "decal", "norm", "refl")  # MTL statements naming an image (rest of the line)


def _stat(folder: Path, name: str) -> list:
    """(name as written, size, mtime) of the file ``name`` relative to ``folder`` (or absolute)."""
    try:
        st = (folder / name).stat()
        return [name, st.st_size, st.st_mtime_ns]
    except (OSError, ValueError):  # ValueError: a NUL byte in the name
        return [name, None, None]  # missing: one made later changes the stamp


def _mtl_stamp(path: Path) -> list:
    """``_stat`` of an OBJ's MTL and of the images it names, wherever they lie (an absolute path or ``../`` is
    outside the folder stamp)."""
    name = _mtllib(path)
    if name is None:
        return []
    mtl = path.parent / name
    out = [_stat(path.parent, name)]
    try:
        lines = mtl.read_text("utf-8", "replace").splitlines()
    except (OSError, ValueError):
        return out
    for line in lines:  # trimesh finds the images from the OBJ's folder, as the MTL
        key, *rest = line.split(None, 1) or [""]
        if key.lower().startswith(_MTL_MAPS) and rest and rest[0].strip():
            out.append(_stat(path.parent, rest[0].strip()))
    return out


def _gltf_stamp(path: Path) -> list:
    """``_stat`` of the buffers and images a .gltf names by URI, wherever they lie (``../`` or absolute ones are
    outside the folder stamp); embedded ``data:`` URIs are in the file's own bytes."""
    tree = gltf_json(path)
    uris = [item.get("uri") for key in ("buffers", "images") for item in tree.get(key) or [] if isinstance(item, dict)]
    return [_stat(path.parent, unquote(u)) for u in uris if isinstance(u, str) and not u.startswith("data:")]


def file_fingerprint(path: Path, stamps: dict | None = None) -> list:
    """What a file's scene depends on: its bytes, and for OBJ and .gltf (which read material, buffer and texture
    files beside them) the name, size and mtime of every non-mesh file in its folder tree (``_folder_stamp``;
    ``stamps``: one load's dict of them), so a changed texture is a new source; for OBJ also its MTL and the images
    the MTL names, for .gltf the buffers and images it names, wherever they lie (``_mtl_stamp``, ``_gltf_stamp``)."""
    try:
        items: list = [_sha256(path)]
        if path.suffix.lower() in (".obj", ".gltf"):
            items.append(_folder_stamp(path.parent, stamps))
        if path.suffix.lower() == ".obj":
            items.append(_mtl_stamp(path))
        if path.suffix.lower() == ".gltf":
            items.append(_gltf_stamp(path))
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
    raw = np.ptp(mesh.vertices, axis=0) * info["meters_per_unit"]  # metres, fitted or not
    v, s, t = fit_points(np.asarray(mesh.vertices, np.float64) * unit, fit)
    mesh = type(mesh)(v, np.asarray(mesh.faces), process=False)
    meta = {
        "up": info["up"], "up_guess": None if info["up_guess"] is None else round(info["up_guess"], 4),
        "fit": fit, "scale": float(s),
        "raw_size": [round(float(e), 6) for e in raw],
        "size_m": [round(float(e), 3) for e in np.ptp(mesh.vertices, axis=0)],
        "file_to_scene": {
            "up": info["up"], "meters_per_unit": float(info["meters_per_unit"]), "rotation": Z_UP[info["up"]],
            "scale": float(unit * s), "shift": [float(x) for x in t],
        },
        **file_meta(path),
    }
    return _cache.Built(mesh, albedo, meta, color=info["color"], **outer_rejection(mesh, outer_surface))


LAYOUT_KEYS = ("dataset", "batch", "set", "house", "wtr", "category", "index")  # what ``dataset_layout`` sets


def file_meta(path: Path) -> dict:
    """The meta that follows a file's path, not its bytes: ``path`` and its dataset layout's fields but the name."""
    return {"path": str(path), **{k: v for k, v in (dataset_layout(path) or {}).items() if k != "name"}}


@dataclass(frozen=True)
class FileBuild:
    """``build_file`` of one file, picklable; ``refresh`` gives a cached meta (maybe another file's with the same
    bytes) this file's ``file_meta``."""

    path: Path
    fit: object
    up: str
    outer_surface: bool = True

    def __call__(self) -> _cache.Built:
        return build_file(self.path, self.fit, self.up, self.outer_surface)

    def refresh(self, meta: dict) -> dict:
        return {**{k: v for k, v in meta.items() if k not in LAYOUT_KEYS}, **file_meta(self.path)}


def file_source(path: Path, name: str, fit, up: str, gt: dict, stamps: dict | None = None):
    """(source key, build function, name, source string) of one mesh file; the build function is a picklable
    ``FileBuild``. ``stamps``: a dict one load passes to all its files (``file_fingerprint``)."""
    code = _cache.scene_code("sources", "readers", "fitting", "layouts")
    skey = _cache.source_key("file", file_fingerprint(path, stamps), fit, up, code, gt)
    return skey, FileBuild(Path(path), fit, up, gt.get("outer_surface", True)), name, str(path)
