"""Mesh files and folders: reading (trimesh, usd-core), up-axis, merging parts, fitting, validation, dataset layouts
(Houses3K, OmniObject3D) and export."""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
import warnings
from functools import partial
from pathlib import Path

import numpy as np
import trimesh

from .houses import DEFAULT_FIT, fit_transform
from .scene import Scene

TRIMESH_FORMATS = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
USD_FORMATS = (".usd", ".usda", ".usdc")
SUPPORTED_FORMATS = TRIMESH_FORMATS + USD_FORMATS
EXPORT_FORMATS = (".obj", ".ply", ".glb", ".usd", ".usda", ".usdc")
DEFAULT_ALBEDO = 0.7
PARALLEL_MIN = 8  # load_scenes(workers=None) uses processes above this many cache misses

_HOUSES3K = re.compile(r"^BAT(\d+)_SET([A-Za-z]+)_HOUSE(\d+)(_WTR)?\.obj$", re.IGNORECASE)
_OMNI_OBJ = re.compile(r"^(.+)_(\d+)$")


class SceneError(ValueError):
    """A mesh file or folder that cannot be used; the message names the file and the reason."""


# ----------------------------------------------------------------------------------------------------------- layouts
def dataset_layout(path: str | os.PathLike) -> dict | None:
    """Recognize a dataset file layout from its path.

    - Houses3K: ``BAT<b>_SET<X>_HOUSE<n>[_WTR].obj`` -> name ``BAT<b>_SET<X>_HOUSE<n>[_WTR]``.
    - OmniObject3D: ``raw_scans/<cat>/<cat>_<NNN>/Scan/Scan.obj`` -> name ``<cat>_<NNN>``.
    Returns ``{"dataset": ..., "name": ..., <fields>}`` or None.
    """
    p = Path(path)
    m = _HOUSES3K.match(p.name)
    if m:
        return {
            "dataset": "houses3k",
            "name": p.stem,
            "batch": int(m.group(1)),
            "set": m.group(2).upper(),
            "house": int(m.group(3)),
            "wtr": m.group(4) is not None,
        }
    parts = p.parts
    if (
        len(parts) >= 5
        and p.name.lower() == "scan.obj"
        and parts[-2].lower() == "scan"
        and parts[-5] == "raw_scans"
        and parts[-3].startswith(parts[-4] + "_")
    ):
        m = _OMNI_OBJ.match(parts[-3])
        if m and m.group(2).isdigit():
            return {"dataset": "omniobject3d", "name": parts[-3], "category": parts[-4], "index": int(m.group(2))}
    return None


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.as_posix())]


def find_mesh_files(folder: str | os.PathLike) -> list[Path]:
    """Every file with a supported suffix under ``folder`` (recursive), in natural sort order of the relative path."""
    folder = Path(folder)
    files = [p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in SUPPORTED_FORMATS]
    return sorted(files, key=lambda p: _natural_key(p.relative_to(folder)))


def scene_names(files: list[Path], root: Path | None = None) -> list[str]:
    """Unique, readable names: the dataset name where a layout is recognized, else the path relative to ``root``
    without suffix (the file name where ``root`` is None); clashes get their suffix back, then a counter."""
    names = []
    for f in files:
        lay = dataset_layout(f)
        if lay:
            names.append(lay["name"])
        else:
            names.append((f.relative_to(root) if root else Path(f.name)).with_suffix("").as_posix())
    counts: dict[str, int] = {}
    for n in names:
        counts[n] = counts.get(n, 0) + 1
    out, seen = [], set()
    for f, n in zip(files, names):
        if counts[n] > 1:
            n = f"{n}{f.suffix.lower()}"
        base, k = n, 1
        while n in seen:
            k += 1
            n = f"{base}~{k}"
        seen.add(n)
        out.append(n)
    return out


# ------------------------------------------------------------------------------------------------------------ albedo
def _luminance(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb, np.float64)[..., :3] / 255.0
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def _face_albedo(mesh: trimesh.Trimesh) -> np.ndarray:
    """[F] grey albedo from a trimesh visual: face colours, vertex colours, or the texture / material colour."""
    f = len(mesh.faces)
    vis = mesh.visual
    try:
        kind = vis.kind
        if kind == "face":
            return _luminance(vis.face_colors)
        if kind == "vertex":
            return _luminance(vis.vertex_colors)[mesh.faces].mean(1)
        if kind == "texture":
            mat = getattr(vis, "material", None)
            has_image = getattr(mat, "image", None) is not None or getattr(mat, "baseColorTexture", None) is not None
            if has_image and vis.uv is not None and len(vis.uv) == len(mesh.vertices):
                colors = vis.to_color().vertex_colors
                return _luminance(colors)[mesh.faces].mean(1)
            main = getattr(mat, "main_color", None)
            if main is not None:
                return np.full(f, float(_luminance(np.asarray(main)[None])[0]))
    except Exception:  # a broken texture or material leaves the default albedo
        pass
    return np.full(f, DEFAULT_ALBEDO)


# --------------------------------------------------------------------------------------------------------- reading
def _read_trimesh(path: Path) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], str | None, float]:
    """Parts (world vertices [V, 3], faces [F, 3], albedo [F]) of a file trimesh reads, its up axis hint, unit."""
    try:
        scene = trimesh.load_scene(str(path), process=False)
    except Exception as e:
        raise SceneError(f"{path}: could not be read ({type(e).__name__}: {e})") from e
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, gname = scene.graph[node]
        geom = scene.geometry.get(gname)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        v = np.asarray(geom.vertices, np.float64)
        with np.errstate(invalid="ignore", over="ignore"):  # NaN / inf are reported by read_mesh
            v = v @ transform[:3, :3].T + transform[:3, 3]
        faces = np.asarray(geom.faces, np.int64)
        if np.linalg.det(transform[:3, :3]) < 0:
            faces = faces[:, ::-1]
        parts.append((v, faces, _face_albedo(geom)))
    up = "y" if path.suffix.lower() in (".glb", ".gltf") else None  # glTF is y-up by specification
    return parts, up, 1.0


def _read_usd(path: Path) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], str | None, float]:
    """Every visible ``UsdGeom.Mesh`` with its world transform and displayColor, the stage's up axis and unit."""
    from pxr import Usd, UsdGeom

    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as e:
        raise SceneError(f"{path}: could not be read ({type(e).__name__}: {e})".replace("\n", " ")) from e
    if stage is None:
        raise SceneError(f"{path}: could not be read (usd-core returned no stage)")
    up = str(UsdGeom.GetStageUpAxis(stage)).lower()
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    time = Usd.TimeCode.Default()
    xf = UsdGeom.XformCache(time)
    parts = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible or img.ComputePurpose() in (
            UsdGeom.Tokens.guide,
            UsdGeom.Tokens.proxy,
        ):
            continue
        mesh = UsdGeom.Mesh(prim)
        pts = mesh.GetPointsAttr().Get(time)
        counts = mesh.GetFaceVertexCountsAttr().Get(time)
        idx = mesh.GetFaceVertexIndicesAttr().Get(time)
        if pts is None or counts is None or idx is None or len(pts) == 0 or len(counts) == 0:
            continue
        pts = np.asarray(pts, np.float64).reshape(-1, 3)
        counts = np.asarray(counts, np.int64)
        idx = np.asarray(idx, np.int64)
        if counts.sum() != len(idx) or (len(idx) and (idx.min() < 0 or idx.max() >= len(pts))):
            raise SceneError(f"{path}: mesh {prim.GetPath()} has invalid face vertex indices")
        m = np.asarray(xf.GetLocalToWorldTransform(prim), np.float64)  # row-vector convention: p' = p @ M
        with np.errstate(invalid="ignore", over="ignore"):  # NaN / inf are reported by read_mesh
            world = pts @ m[:3, :3] + m[3, :3]
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        ntri = np.maximum(counts - 2, 0)
        poly = np.repeat(np.arange(len(counts)), ntri)
        k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
        s0 = starts[poly]
        corner = np.column_stack([s0, s0 + k, s0 + k + 1])  # fan, indices into faceVertexIndices
        faces = idx[corner]
        flip = (mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded) != (np.linalg.det(m[:3, :3]) < 0)
        if flip:
            faces = faces[:, ::-1]
            corner = corner[:, ::-1]
        albedo = np.full(len(faces), DEFAULT_ALBEDO)
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        if pv and pv.HasValue():
            col = pv.ComputeFlattened(time)
            if col is not None and len(col):
                lum = np.asarray(col, np.float64).reshape(-1, 3) @ np.array([0.2126, 0.7152, 0.0722])
                interp = pv.GetInterpolation()
                if interp == UsdGeom.Tokens.constant or len(lum) == 1:
                    albedo[:] = lum[0]
                elif interp == UsdGeom.Tokens.uniform and len(lum) == len(counts):
                    albedo = lum[poly]
                elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(lum) == len(pts):
                    albedo = lum[faces].mean(1)
                elif interp == UsdGeom.Tokens.faceVarying and len(lum) == len(idx):
                    albedo = lum[corner].mean(1)
        parts.append((world, faces, np.clip(albedo, 0.0, 1.0)))
    return parts, up, mpu


def _to_z_up(v: np.ndarray, up: str) -> np.ndarray:
    """Rotate a y-up point set into z-up (+90 deg about x: (x, y, z) -> (x, -z, y)); z-up is returned as is."""
    if up == "y":
        return np.column_stack([v[:, 0], -v[:, 2], v[:, 1]])
    return v


def guess_up(vertices: np.ndarray, faces: np.ndarray) -> str:
    """Guess "y" or "z" for a file without up-axis metadata: buildings have sloped surfaces looking up (roofs,
    open-bottom scans) and few looking down, so the axis with the larger area-weighted excess of up-tilted over
    down-tilted faces wins; ties (boxes, flat roofs) go to z."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(n, axis=1)
    total = area.sum()
    if total <= 0:
        return "z"
    n = n / np.maximum(area, 1e-300)[:, None]
    score = {}
    for name, ax in (("y", 1), ("z", 2)):
        c = n[:, ax]
        score[name] = (area[(c > 0.2) & (c < 0.985)].sum() - area[(c < -0.2) & (c > -0.985)].sum()) / total
    return "y" if score["y"] > max(score["z"], 0.0) + 0.05 else "z"


def read_mesh(path: str | os.PathLike, up: str = "auto") -> tuple[trimesh.Trimesh, np.ndarray, dict]:
    """Read, merge and validate a mesh file, z-up, in metres where the file says (USD metersPerUnit), unfitted.

    Returns (mesh, per-face albedo [F] float32, info {"up": "y"|"z", "meters_per_unit": float}).
    Raises SceneError naming the file and the reason: missing, unsupported, unreadable, empty, NaN/inf, degenerate.
    """
    path = Path(path)
    if up not in ("auto", "y", "z"):
        raise ValueError(f"up must be 'auto', 'y' or 'z' (got {up!r})")
    if not path.exists():
        raise SceneError(f"{path}: file not found")
    if path.is_dir():
        raise SceneError(f"{path}: is a folder, not a mesh file (load_scenes reads folders)")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_FORMATS:
        raise SceneError(f"{path}: unsupported format '{path.suffix}' (supported: {', '.join(SUPPORTED_FORMATS)})")
    parts, up_hint, mpu = _read_usd(path) if suffix in USD_FORMATS else _read_trimesh(path)
    parts = [p for p in parts if len(p[1])]
    if not parts:
        raise SceneError(f"{path}: empty (no triangles)")
    offs = np.cumsum([0] + [len(p[0]) for p in parts])
    v = np.concatenate([p[0] for p in parts])
    faces = np.concatenate([p[1] + offs[k] for k, p in enumerate(parts)])
    albedo = np.concatenate([p[2] for p in parts]).astype(np.float32)
    bad = ~np.isfinite(v).all(1)
    if bad.any():
        raise SceneError(f"{path}: {int(bad.sum())} of {len(v)} vertices are NaN or inf")
    tri = v[faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = area > 1e-12 * max(float(np.ptp(v, axis=0).max()), 1e-30) ** 2
    if not keep.any():
        raise SceneError(f"{path}: degenerate (all {len(faces)} triangles have zero area)")
    faces, albedo = faces[keep], albedo[keep]
    axis = up if up != "auto" else (up_hint or guess_up(v, faces))
    v = _to_z_up(v, axis)
    mesh = trimesh.Trimesh(v, faces, process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    ok = mesh.nondegenerate_faces()
    if not ok.all():
        mesh.update_faces(ok)
        albedo = albedo[ok]
    mesh.remove_unreferenced_vertices()
    ext = np.ptp(mesh.vertices, axis=0)
    if len(mesh.faces) == 0 or (ext <= 1e-9 * max(ext.max(), 1e-30)).any():
        flat = "xyz"[int(np.argmin(ext))]
        raise SceneError(f"{path}: degenerate (flat: zero extent along {flat} after making it z-up)")
    return mesh, albedo, {"up": axis, "meters_per_unit": mpu}


def fit_mesh(mesh: trimesh.Trimesh, fit=DEFAULT_FIT) -> tuple[trimesh.Trimesh, float]:
    """Scale ``mesh`` uniformly into the box ``fit`` (x, y, z metres; the largest ratio decides), centre x, y on the
    bounding-box centre, base at z = 0. ``fit=None`` only recentres. Returns (new mesh, scale)."""
    v = np.asarray(mesh.vertices, np.float64)
    s, t = fit_transform(v, fit)
    return trimesh.Trimesh(v * s + t, np.asarray(mesh.faces), process=False), s


def load_mesh(path: str | os.PathLike, fit=DEFAULT_FIT, up: str = "auto") -> tuple[trimesh.Trimesh, np.ndarray]:
    """Read a mesh file (OBJ, PLY, STL, OFF, GLB, GLTF, USD, USDA, USDC) into the scene frame: all parts merged,
    z-up (``up``: "auto" uses USD's up axis, y for glTF, else ``guess_up``), fitted into ``fit`` metres (None: keep
    the file's size, in metres for USD, but centred with the base at z = 0).

    Returns (mesh, per-face albedo [F] float32 in [0, 1]). Raises SceneError naming the file and the reason.
    """
    mesh, albedo, info = read_mesh(path, up)
    if fit is None:
        mesh = trimesh.Trimesh(np.asarray(mesh.vertices) * info["meters_per_unit"], mesh.faces, process=False)
    mesh, _ = fit_mesh(mesh, fit)
    return mesh, albedo


# ------------------------------------------------------------------------------------------------------------ export
def _export_arrays(obj, albedo=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    if isinstance(obj, Scene):
        return obj.vertices, obj.faces, obj.face_albedo, obj.name
    if isinstance(obj, tuple) and len(obj) == 2:
        obj, albedo = obj
    if isinstance(obj, trimesh.Trimesh):
        a = _face_albedo(obj) if albedo is None else np.asarray(albedo)
        return np.asarray(obj.vertices), np.asarray(obj.faces), a, "mesh"
    raise TypeError(f"export_scene: expected a Scene, a trimesh.Trimesh or (mesh, albedo), got {type(obj).__name__}")


def export_scene(scene_or_mesh, path: str | os.PathLike, albedo: np.ndarray | None = None) -> Path:
    """Write a Scene, a trimesh.Trimesh or a (mesh, albedo) pair to ``path``; the suffix picks the format.

    OBJ: one vertex per face corner with the face's grey as vertex colour. PLY: face colours. GLB: vertex colours,
    y-up as glTF specifies.
    USD (.usd binary, .usda text, .usdc binary): one ``UsdGeom.Mesh`` with a uniform (per-face) ``displayColor``,
    z-up, 1 metre per unit.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in EXPORT_FORMATS:
        raise ValueError(f"{path}: cannot export '{path.suffix}' (supported: {', '.join(EXPORT_FORMATS)})")
    v, f, a, name = _export_arrays(scene_or_mesh, albedo)
    v, f = np.asarray(v, np.float64), np.asarray(f, np.int64)
    grey = np.clip(np.asarray(a, np.float64), 0, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix in USD_FORMATS:
        _export_usd(v, f, grey, name, path)
        return path
    rgba = np.column_stack([np.repeat(np.round(grey * 255)[:, None], 3, 1), np.full(len(f), 255)]).astype(np.uint8)
    if suffix == ".glb":  # glTF is y-up: (x, y, z) z-up -> (x, z, -y)
        v = np.column_stack([v[:, 0], v[:, 2], -v[:, 1]])
    if suffix in (".obj", ".glb"):
        mesh = trimesh.Trimesh(v[f.ravel()], np.arange(3 * len(f)).reshape(-1, 3), process=False)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.repeat(rgba, 3, axis=0))
    else:
        mesh = trimesh.Trimesh(v, f, process=False)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=rgba)
    mesh.export(str(path))
    return path


def _export_usd(v: np.ndarray, f: np.ndarray, grey: np.ndarray, name: str, path: Path) -> None:
    from pxr import Gf, Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Scene")
    stage.SetDefaultPrim(root.GetPrim())
    prim_name = re.sub(r"[^A-Za-z0-9_]", "_", name) or "mesh"
    if prim_name[0].isdigit():
        prim_name = "_" + prim_name
    mesh = UsdGeom.Mesh.Define(stage, f"/Scene/{prim_name}")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(v.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.astype(np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = v.min(0), v.max(0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    color = mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform)
    color.Set(Vt.Vec3fArray.FromNumpy(np.repeat(grey[:, None], 3, 1).astype(np.float32)))
    if path.exists():
        path.unlink()
    stage.GetRootLayer().Export(str(path))


# ------------------------------------------------------------------------------------------------------ load_scenes
def _check_fit(fit):
    if fit is None:
        return None
    fit_t = tuple(float(f) for f in fit)
    if len(fit_t) != 3 or not all(np.isfinite(f) and f > 0 for f in fit_t):
        raise ValueError(f"fit must be None or three positive extents in metres (got {fit!r})")
    return fit_t


def _file_fingerprint(path: Path) -> list:
    """What a file's scene depends on: its bytes, and for OBJ its material files (bytes) and their textures (size,
    mtime); for .gltf the size and mtime of the files beside it (buffers, images)."""
    try:
        with path.open("rb") as fh:
            items: list = [hashlib.file_digest(fh, "sha256").hexdigest()]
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


def build_file(path: Path, fit, up: str):
    """Mesh, albedo and meta of one mesh file in the scene frame (before ground truth); top level, so that
    ``functools.partial(build_file, ...)`` pickles into a process-pool worker."""
    from . import cache as _cache

    mesh, albedo, info = read_mesh(path, up)
    raw = np.ptp(mesh.vertices, axis=0) * (info["meters_per_unit"] if fit is None else 1.0)
    if fit is None:
        mesh = trimesh.Trimesh(np.asarray(mesh.vertices) * info["meters_per_unit"], mesh.faces, process=False)
    mesh, scale = fit_mesh(mesh, fit)
    meta = {
        "path": str(path), "up": info["up"], "fit": fit, "scale": float(scale),
        "raw_size": [round(float(e), 6) for e in raw],
        "size_m": [round(float(e), 3) for e in np.ptp(mesh.vertices, axis=0)],
        **{k: v for k, v in (dataset_layout(path) or {}).items() if k != "name"},
    }
    return _cache.Built(mesh, albedo, meta)


def file_source(path: Path, name: str, fit, up: str, gt: dict):
    """(source key, build function, name, source string) of one mesh file; the build function is a picklable
    ``functools.partial``."""
    from . import cache as _cache

    skey = _cache.source_key("file", _file_fingerprint(path), fit, up, _cache.code_hash("loaders"), gt)
    return skey, partial(build_file, Path(path), fit, up), name, str(path)


def preprocess(skey: str | None, build, name: str, source: str, gt: dict, use_cache: bool) -> Scene:
    """One cache miss: build, ground truth, write to the cache (``cache.get_or_build``). Top level, so that a
    "spawn" process pool can run it."""
    from . import cache as _cache

    return _cache.get_or_build(skey, build, gt, name, source, use_cache=use_cache)[0]


def _num_workers(workers: int | None, misses: int) -> int:
    if workers is None:
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        return min(cpus, misses) if misses > PARALLEL_MIN else 1
    return max(1, min(int(workers), misses))


def _run_pool(items, misses: list[int], gt: dict, use_cache: bool, workers: int, on_done) -> list[int]:
    """Preprocess ``items[i]`` for ``i`` in ``misses`` in ``workers`` "spawn" processes, calling ``on_done(i, scene
    or SceneError)`` as each finishes. Returns the indices left undone when no pool could start or it broke (a worker
    died, or the main script re-ran without an ``if __name__ == "__main__"`` guard): those run in-process."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    left = set(misses)
    try:  # "spawn": safe after CUDA or threads started in this process, and the same on every OS
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    except (OSError, ImportError, NotImplementedError, ValueError) as e:
        warnings.warn(f"scene preprocessing runs in-process: no process pool ({type(e).__name__}: {e})", stacklevel=4)
        return misses
    try:
        futures = {pool.submit(preprocess, *items[i], gt, use_cache): i for i in misses}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in sorted(done, key=futures.get):
                i = futures[fut]
                try:
                    res = fut.result()
                except SceneError as e:
                    res = e
                left.discard(i)
                on_done(i, res)
    except (BrokenProcessPool, OSError, AssertionError) as e:  # AssertionError: a daemonic process has no children
        warnings.warn(f"scene process pool failed ({type(e).__name__}: {e}); preprocessing {len(left)} scene(s) "
                      "in-process", stacklevel=4)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return sorted(left)


def _run(items, gt: dict, use_cache: bool, progress: bool, label: str, skip_errors: bool, workers: int | None = None):
    """Build the scenes of ``items`` (source key, build, name, source) in order: cache hits first, then the misses
    under a progress bar, in ``workers`` processes (see ``load_scenes``). Returns (scenes, [(source, reason)] of
    skipped items), both in the order of ``items`` whatever order the workers finish in."""
    from tqdm.auto import tqdm

    from . import cache as _cache

    out: list[Scene | None] = [None] * len(items)
    misses = []
    for i, (skey, _, name, source) in enumerate(items):
        key = _cache.lookup_source(skey) if use_cache else None
        scene = _cache.load(key) if key else None
        if scene is not None:
            out[i] = dataclasses.replace(scene, name=name, source=source)
        else:
            misses.append(i)
    n = _num_workers(workers, len(misses))
    errors: dict[int, SceneError] = {}
    bar = tqdm(total=len(misses), desc=f"preprocessing {label}" + (f" ({n} processes)" if n > 1 else ""),
               unit="scene", disable=not progress or len(misses) <= 3)

    def done(i: int, res) -> None:
        if isinstance(res, SceneError):
            if not skip_errors:
                raise res
            errors[i] = res
        else:
            out[i] = res
        bar.update(1)

    try:
        todo = _run_pool(items, misses, gt, use_cache, n, done) if n > 1 else misses
        for i in todo:
            try:
                res = preprocess(*items[i], gt, use_cache)
            except SceneError as e:
                res = e
            done(i, res)
    finally:
        bar.close()
    bad = [(items[i][3], str(errors[i])) for i in sorted(errors)]
    return [s for s in out if s is not None], bad


def load_scenes(
    spec: str | os.PathLike,
    count: int | None = None,
    fit=DEFAULT_FIT,
    num_samples: int = 100_000,
    fine_voxel_size: float = 0.25,
    cache: bool = True,
    progress: bool = True,
    up: str = "auto",
    seed: int = 0,
    workers: int | None = None,
) -> list[Scene]:
    """Preprocessed scenes (scene frame, albedo, ground truth) from a split name, a folder or a mesh file.

    Args:
        spec: a split name (``SPLITS``: houses-train, houses-test, shapes-test; ``FILE_SPLITS``: zeroad-train,
            zeroad-val, zeroad-test, see ``zeroad``), a folder (searched recursively for
            every supported format; Houses3K and OmniObject3D layouts get their dataset names) or one mesh file.
        count: how many scenes (split default: 512 / 50 / 20; folder: all usable files). A folder yields the first
            ``count`` usable files in natural path order.
        fit: target box (x, y, z) in metres, each scene scaled uniformly into it; None keeps the size.
        num_samples: ground-truth surface samples per scene. fine_voxel_size: fine ground-truth voxel edge
            (<= 0.25 m). seed: seed of the surface sampling.
        cache: use the disk cache (``$GENNBV_CACHE``). progress: tqdm bar when more than 3 scenes need preprocessing.
        up: "auto", "y" or "z" for files (see ``load_mesh``).
        workers: processes that preprocess the cache misses ("spawn" start method, each writes its scenes to the
            cache); None uses ``min(os.cpu_count(), misses)`` when more than 8 scenes miss the cache, else 1
            (in-process). Results are identical to in-process ones; without a usable process pool (or when it
            breaks: call from under ``if __name__ == "__main__":`` in scripts) the rest runs in-process.

    Returns scenes in a deterministic order with unique names. A folder skips unusable files with one warning that
    lists them, and raises SceneError only when none is usable.
    """
    from .splits import FILE_SPLITS, SPLITS, file_split_sources, gt_params, procedural_source, split_seeds

    gt = gt_params(num_samples, fine_voxel_size, seed)
    fit_t = _check_fit(fit)
    if count is not None and int(count) < 0:
        raise ValueError(f"count must be >= 0 (got {count})")
    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be None or >= 1 (got {workers})")
    if isinstance(spec, str) and spec in SPLITS:
        n = len(split_seeds(spec, count))
        items = [procedural_source(spec, i, fit_t, gt) for i in range(n)]
        return _run(items, gt, cache, progress, spec, skip_errors=False, workers=workers)[0]
    if isinstance(spec, str) and spec in FILE_SPLITS:  # e.g. zeroad-test: meshes outside the repo
        items = file_split_sources(spec, count, fit_t, gt)
        return _run(items, gt, cache, progress, spec, skip_errors=False, workers=workers)[0]
    path = Path(spec).expanduser()
    if not path.exists():
        raise SceneError(f"{spec}: not a split name ({', '.join([*SPLITS, *FILE_SPLITS])}) and no such file or folder")
    if path.is_file():
        lay = dataset_layout(path)
        item = file_source(path, lay["name"] if lay else path.stem, fit_t, up, gt)
        scenes = _run([item], gt, cache, progress, path.name, skip_errors=False, workers=workers)[0]
        return scenes[: count if count is not None else 1]
    files = find_mesh_files(path)
    if not files:
        raise SceneError(f"{path}: no mesh files ({', '.join(SUPPORTED_FORMATS)}) in this folder or below")
    names = scene_names(files, path)
    want = len(files) if count is None else min(int(count), len(files))
    scenes, bad, nxt = [], [], 0
    while len(scenes) < want and nxt < len(files):
        take = range(nxt, min(len(files), nxt + want - len(scenes)))
        items = []
        for i in take:
            try:
                items.append(file_source(files[i], names[i], fit_t, up, gt))
            except SceneError as e:
                bad.append((str(files[i]), str(e)))
        got, skipped = _run(items, gt, cache, progress, path.name, skip_errors=True, workers=workers)
        scenes += got
        bad += skipped
        nxt = take.stop
    if bad:
        lines = "\n".join(f"  {src}: {why.split(': ', 1)[-1]}" for src, why in bad)
        if not scenes:
            raise SceneError(f"{path}: no usable mesh files ({len(bad)} skipped):\n{lines}")
        warnings.warn(f"{path}: skipped {len(bad)} unusable mesh file(s):\n{lines}", stacklevel=2)
    return scenes
