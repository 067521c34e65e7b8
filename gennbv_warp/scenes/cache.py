"""On-disk cache of preprocessed scenes: one ``.npz`` per scene, keyed by a content hash.

``<key>.npz`` holds a Scene and its own key; the key hashes the mesh bytes, albedo, ground-truth parameters, the
ground-truth code and ``FORMAT_VERSION``. A small ``<source key>.ref`` maps a source (a file's bytes + fit + up, or a
procedural generator + seed, with the code that builds it) to its content key, so reloads skip reading and generating
too; it holds both keys. A file whose stored key is not the one it is loaded for (files renamed or swapped on disk)
is a miss, and so is a truncated or foreign one. Writes are atomic (a temporary file, then a rename); a failed write
removes its temporary file. The folder is ``$GENNBV_CACHE`` or ``~/.cache/gennbv_warp/scenes``; delete it to clear
the cache.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import trimesh

from .scene import Scene, SurfaceColor

FORMAT_VERSION = 2  # 2: every file stores the key it was written under
_ARRAYS = ("vertices", "faces", "face_albedo", "surface_points", "fine_origin", "fine_dims", "fine_voxels")
_HERE = Path(__file__).resolve().parent
_warned = False


def cache_dir() -> Path:
    """The cache folder: ``$GENNBV_CACHE`` or ``~/.cache/gennbv_warp/scenes``."""
    return Path(os.environ.get("GENNBV_CACHE") or Path.home() / ".cache" / "gennbv_warp" / "scenes").expanduser()


# Modules (under gennbv_warp) whose code shapes every cached scene's ground truth: in every content and source key.
GT_MODULES = ("scenes.ground_truth", "scenes.parts", "scenes.outer_surface", "scenes.scene", "kernels.visibility")


def _module_source(module: str) -> bytes:
    """Source bytes of ``module``: a name in ``gennbv_warp.scenes``, or dotted under ``gennbv_warp``."""
    if "." not in module:
        return (_HERE / f"{module}.py").read_bytes()
    return Path(importlib.util.find_spec(f"gennbv_warp.{module}").origin).read_bytes()


def code_hash(*modules: str) -> str:
    """sha256 of the source of ``modules`` (see ``_module_source``), so code changes invalidate the cache."""
    h = hashlib.sha256()
    for m in modules:
        h.update(_module_source(m))
    return h.hexdigest()


def scene_code(*modules: str) -> str:
    """``code_hash`` of ``GT_MODULES`` and ``modules``: the code part of a source key."""
    return code_hash(*GT_MODULES, *modules)


def _digest(*items) -> str:
    h = hashlib.sha256()
    for it in items:
        if isinstance(it, np.ndarray):
            h.update(str((it.dtype.str, it.shape)).encode())
            h.update(np.ascontiguousarray(it).tobytes())
        elif isinstance(it, bytes):
            h.update(it)
        else:
            h.update(json.dumps(it, sort_keys=True, default=str).encode())
        h.update(b"\x00")
    return h.hexdigest()[:40]


def content_key(vertices: np.ndarray, faces: np.ndarray, albedo: np.ndarray, gt_params: dict,
                color: SurfaceColor | None = None) -> str:
    """Key of a scene: its mesh bytes (float32 vertices, int32 faces), albedo, colour (when set: a grey scene keeps
    its key), ground-truth parameters, version."""
    items = [] if color is None else [k for kv in sorted(color.arrays().items()) for k in kv]
    return _digest(
        "scene", FORMAT_VERSION, code_hash(*GT_MODULES),
        np.asarray(vertices, np.float32), np.asarray(faces, np.int32), np.asarray(albedo, np.float32), gt_params,
        *items,
    )


def source_key(*items) -> str:
    """Key of a source (anything hashable by ``_digest``: bytes, arrays, JSON-able values), with the version."""
    return _digest("source", FORMAT_VERSION, *items)


def load(key: str) -> Scene | None:
    """The cached Scene for ``key``, or None (missing, unreadable, or written under another key)."""
    path = cache_dir() / f"{key}.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            text = json.loads(str(z["text"]))
            if text.get("key") != key:  # another entry's file under this name
                return None
            arrays = {k: z[k] for k in _ARRAYS}
            color = {k[6:]: z[k] for k in z.files if k.startswith("color_")}
    except Exception:  # a truncated or foreign file is a miss
        return None
    return Scene(
        name=text["name"], source=text["source"], meta=text["meta"],
        fine_voxel_size=float(text["fine_voxel_size"]), **arrays,
        color=SurfaceColor.from_arrays(color) if color else None,
    )


def _write_atomic(name: str, write: Callable) -> None:
    """Call ``write(binary file)`` on a temporary file in the cache folder, then rename it to ``name``; on any
    error the temporary file is removed and the error raised."""
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, folder / name)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save(key: str, scene: Scene) -> None:
    """Write ``scene`` under ``key`` atomically; an unwritable cache folder (or a full disk) gives one warning and
    no cache."""
    global _warned
    text = {"key": key, "name": scene.name, "source": scene.source, "meta": scene.meta,
            "fine_voxel_size": scene.fine_voxel_size}
    arrays = {k: getattr(scene, k) for k in _ARRAYS}
    if scene.color is not None:
        arrays.update({f"color_{k}": v for k, v in scene.color.arrays().items()})
    try:
        _write_atomic(f"{key}.npz", lambda fh: np.savez(fh, text=np.array(json.dumps(text)), **arrays))
    except OSError as e:
        if not _warned:
            warnings.warn(f"scene cache disabled: cannot write to {cache_dir()} ({e})", stacklevel=3)
            _warned = True


def lookup_source(skey: str) -> str | None:
    """The content key remembered for source key ``skey``, or None (missing, or a file of another source)."""
    try:
        stored, _, key = (cache_dir() / f"{skey}.ref").read_text().partition(" ")
    except (OSError, UnicodeDecodeError):
        return None
    if stored != skey:  # another source's file under this name
        return None
    return key.strip() or None


def remember_source(skey: str, key: str) -> None:
    """Remember ``key`` for ``skey`` in ``<skey>.ref`` (it holds "<skey> <key>"); a failed write is silent."""
    try:
        _write_atomic(f"{skey}.ref", lambda fh: fh.write(f"{skey} {key}".encode()))
    except OSError:
        pass


class Built(NamedTuple):
    """What a source builds before ground truth: the scene-frame mesh, albedo [F], meta, an optional sample
    rejection and excluded faces (see ``sample_surface``) with a tag that identifies them in the cache key, and the
    faces' colour (``Scene.color``)."""

    mesh: trimesh.Trimesh
    albedo: np.ndarray
    meta: dict
    reject: Callable | None = None
    reject_tag: str | None = None
    exclude_faces: np.ndarray | None = None
    color: SurfaceColor | None = None


def _refresh(build) -> Callable[[dict], dict]:
    """``build.refresh`` (a file's path-bound meta: ``sources.FileBuild``), or the identity."""
    return getattr(build, "refresh", lambda meta: meta)


def cached_source(skey: str | None, build, name: str, source: str) -> Scene | None:
    """The cached Scene of source key ``skey`` with ``name``, ``source`` and ``build``'s refreshed meta (whichever
    file with these bytes was cached first), or None on a miss."""
    key = lookup_source(skey) if skey is not None else None
    scene = load(key) if key else None
    if scene is None:
        return None
    return dataclasses.replace(scene, name=name, source=source, meta=_refresh(build)(scene.meta))


def get_or_build(skey: str | None, build: Callable[[], Built], gt_params: dict, name: str, source: str,
                 use_cache: bool = True) -> tuple[Scene, bool]:
    """Return (Scene, hit). ``build()`` is called on a miss of the source key; ground truth is computed only when
    the content key misses too. The Scene gets ``name``, ``source`` and, on a hit, ``build.refresh(meta)`` where
    ``build`` has one."""
    from .ground_truth import scene_from_trimesh

    scene = cached_source(skey, build, name, source) if use_cache else None
    if scene is not None:
        return scene, True
    mesh, albedo, meta, reject, tag, exclude, color = build()
    meta = json.loads(json.dumps(meta))  # the same JSON types on a miss as on a hit
    params = dict(gt_params, reject=tag)
    key = content_key(mesh.vertices, mesh.faces, albedo, params, color)
    scene = load(key) if use_cache else None
    hit = scene is not None
    if hit:
        meta = _refresh(build)({**meta, **{k: v for k, v in scene.meta.items() if k not in meta}})
    if scene is None:
        scene = scene_from_trimesh(
            mesh, name, albedo, num_samples=gt_params["num_samples"], fine_voxel_size=gt_params["fine_voxel_size"],
            seed=gt_params["seed"], source=source, drop_base=gt_params["drop_base"], reject=reject, meta=meta,
            exclude_faces=exclude,
        )
        if hasattr(reject, "report"):  # what the rejection dropped, e.g. the hidden share of a file's surface
            meta = {**meta, **reject.report()}
        scene = dataclasses.replace(scene, color=color, meta=meta)
        if use_cache:
            save(key, scene)
    if use_cache and skey is not None:
        remember_source(skey, key)
    return dataclasses.replace(scene, name=name, source=source, meta=meta), hit
