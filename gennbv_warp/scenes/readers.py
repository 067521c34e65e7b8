"""Reading mesh files: trimesh (OBJ, PLY, STL, OFF, GLB, GLTF) and usd-core (USD, USDA, USDC) into one z-up mesh
with per-face albedo and colour (face, vertex or texture, ``SurfaceColor``), validated; the up-axis guess for files
without one."""

from __future__ import annotations

import hashlib
import json
import os
import struct
from pathlib import Path

import numpy as np
import trimesh

from .scene import SurfaceColor

TRIMESH_FORMATS = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
USD_FORMATS = (".usd", ".usda", ".usdc")
SUPPORTED_FORMATS = TRIMESH_FORMATS + USD_FORMATS
DEFAULT_ALBEDO = 0.7


class SceneError(ValueError):
    """A mesh file or folder that cannot be used; the message names the file and the reason, on one line."""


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


# ------------------------------------------------------------------------------------------------------------ colour
def _texture_image(mat) -> np.ndarray | None:
    """[H, W, 3] uint8 base-colour image of a trimesh material (PBR ``baseColorTexture`` or simple ``image``)."""
    img = getattr(mat, "baseColorTexture", None)
    if img is None:
        img = getattr(mat, "image", None)
    return None if img is None else np.ascontiguousarray(np.asarray(img.convert("RGB"), np.uint8))


def _surface_color(mesh: trimesh.Trimesh) -> SurfaceColor | None:
    """The colour of a trimesh visual (face colours, vertex colours, or a base-colour texture with uv; a material
    without an image gives its colour to every face), None for a mesh without any."""
    f = np.asarray(mesh.faces, np.int64)
    vis = mesh.visual
    try:
        kind = vis.kind
        if kind == "face":
            return SurfaceColor(np.asarray(vis.face_colors, np.float32)[:, :3] / 255.0)
        if kind == "vertex":
            corner = np.asarray(vis.vertex_colors, np.float32)[f][..., :3] / 255.0
            return SurfaceColor(corner.mean(1), corner_rgb=corner)
        if kind == "texture":
            mat = getattr(vis, "material", None)
            image = _texture_image(mat)
            factor = getattr(mat, "baseColorFactor", None)
            factor = np.ones(3) if factor is None else np.asarray(factor, np.float64)[:3] / 255.0
            if image is not None and vis.uv is not None and len(vis.uv) == len(mesh.vertices):
                uv = np.asarray(vis.uv, np.float32)[f]
                return SurfaceColor(np.tile(factor.astype(np.float32), (len(f), 1)), corner_uv=uv,
                                    face_texture=np.zeros(len(f), np.int32), textures=(image,))
            main = getattr(mat, "main_color", None)
            if main is not None:
                return SurfaceColor(np.tile(np.asarray(main, np.float32)[:3] / 255.0, (len(f), 1)))
    except Exception:  # a broken texture or material leaves the mesh uncoloured (grey)
        pass
    return None


def merge_colors(colors: list[SurfaceColor | None], albedos: list[np.ndarray]) -> SurfaceColor | None:
    """One SurfaceColor for parts concatenated in order, in the richest mode among them (face < vertex < texture):
    an uncoloured part gets its grey albedo, a face-colour part repeats its colour at the corners, an untextured part
    of a textured scene keeps its face colour; equal images are kept once. None when no part has colour."""
    if all(c is None for c in colors):
        return None
    colors = [SurfaceColor(np.repeat(np.asarray(a, np.float32)[:, None], 3, 1)) if c is None else c
              for c, a in zip(colors, albedos)]
    modes = {c.mode for c in colors}
    face = np.concatenate([c.face_rgb for c in colors]).astype(np.float32)
    if "texture" in modes:
        uv, tex, textures, index = [], [], [], {}  # index: one copy of an image that several parts use
        for c in colors:
            n = len(c.face_rgb)
            uv.append(c.corner_uv if c.corner_uv is not None else np.zeros((n, 3, 2), np.float32))
            t = c.face_texture if c.face_texture is not None else np.full(n, -1, np.int32)
            remap = []
            for image in c.textures:
                key = (image.shape, hashlib.sha256(image.tobytes()).digest())
                if key not in index:
                    index[key] = len(textures)
                    textures.append(image)
                remap.append(index[key])
            tex.append(np.where(t >= 0, np.asarray(remap + [-1], np.int32)[np.maximum(t, 0)], -1))
        return SurfaceColor(face, corner_uv=np.concatenate(uv).astype(np.float32),
                            face_texture=np.concatenate(tex).astype(np.int32), textures=tuple(textures))
    if "vertex" in modes:
        corner = [c.corner_rgb if c.corner_rgb is not None else np.repeat(c.face_rgb[:, None], 3, 1) for c in colors]
        return SurfaceColor(face, corner_rgb=np.concatenate(corner).astype(np.float32))
    return SurfaceColor(face)


def _usd_color(pv, time, counts, poly, faces, corner, num_points: int, num_corners: int) -> SurfaceColor | None:
    """The SurfaceColor of a ``primvars:displayColor`` (constant, uniform, vertex / varying or faceVarying) over the
    fan triangles ``faces`` (of polygons ``poly``, corners ``corner`` into faceVertexIndices), or None."""
    from pxr import UsdGeom

    if not (pv and pv.HasValue()):
        return None
    col = pv.ComputeFlattened(time)
    if col is None or not len(col):
        return None
    rgb = np.clip(np.asarray(col, np.float32).reshape(-1, 3), 0.0, 1.0)
    interp = pv.GetInterpolation()
    if interp == UsdGeom.Tokens.constant or len(rgb) == 1:
        return SurfaceColor(np.tile(rgb[0], (len(faces), 1)))
    if interp == UsdGeom.Tokens.uniform and len(rgb) == len(counts):
        return SurfaceColor(rgb[poly])
    at = None
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(rgb) == num_points:
        at = rgb[faces]
    elif interp == UsdGeom.Tokens.faceVarying and len(rgb) == num_corners:
        at = rgb[corner]
    return None if at is None else SurfaceColor(at.mean(1), corner_rgb=at)


# --------------------------------------------------------------------------------------------------------- reading
def gltf_json(path: Path) -> dict:
    """The JSON of a .gltf, or the JSON chunk of a .glb; {} where it does not parse (trimesh then says why)."""
    try:
        with path.open("rb") as fh:
            if path.suffix.lower() == ".gltf":
                tree = json.loads(fh.read())
            else:
                magic, _, _, size, kind = struct.unpack("<4sIIII", fh.read(20))
                tree = json.loads(fh.read(size)) if magic == b"glTF" and kind == 0x4E4F534A else {}
    except Exception:
        return {}
    return tree if isinstance(tree, dict) else {}


DRACO = "KHR_draco_mesh_compression"


def needs_draco(tree: dict) -> bool:
    """Whether a glTF JSON tree can only be read by decoding Draco: the extension is required, or a Draco-compressed
    primitive's POSITION has no uncompressed fallback (an accessor without a bufferView; exporters that list the
    extension as used alone, against the spec, write such files)."""
    required = tree.get("extensionsRequired")
    if isinstance(required, list) and DRACO in required:
        return True
    try:
        accessors = tree.get("accessors", [])
        for mesh in tree.get("meshes", []):
            for prim in mesh.get("primitives", []):
                if DRACO in prim.get("extensions", {}):
                    position = prim.get("attributes", {}).get("POSITION")
                    if position is None or "bufferView" not in accessors[position]:
                        return True
    except (AttributeError, TypeError, IndexError, KeyError):  # a malformed tree: trimesh then says why
        return False
    return False


def _check_draco(path: Path) -> None:
    """Raise for a glTF / GLB that needs Draco decoding (``needs_draco``) while DracoPy is missing: trimesh would
    leave its geometry as zeros (a "degenerate" mesh)."""
    if path.suffix.lower() not in (".glb", ".gltf"):
        return
    try:
        import DracoPy  # noqa: F401
        return
    except ImportError:
        pass
    if needs_draco(gltf_json(path)):
        raise SceneError(f"{path}: could not be read: it uses Draco mesh compression ({DRACO}), "
                         "which trimesh decodes with the package 'DracoPy' (pip install DracoPy)")


def _read_trimesh(path: Path) -> tuple[list[tuple], str | None, float]:
    """Parts (world vertices [V, 3], faces [F, 3], albedo [F], SurfaceColor or None) of a file trimesh reads, its up
    axis hint, unit."""
    _check_draco(path)
    try:
        # textures and MTLs wherever the file names them, as the cache's stamp finds them (trimesh 5's default
        # resolver reads only the file's folder and drops the others silently)
        resolver = trimesh.resolvers.FilePathResolver(str(path), allow_anywhere=True)
        scene = trimesh.load_scene(str(path), process=False, resolver=resolver)
    except ImportError as e:  # an optional trimesh dependency this file needs (e.g. to decode non-UTF-8 text)
        pkg = (e.name or str(e)).replace("_", "-")
        raise SceneError(f"{path}: could not be read: trimesh needs the package '{pkg}' for it (pip install {pkg})")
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
        if faces.size and (faces.min() < 0 or faces.max() >= len(v)):
            raise SceneError(f"{path}: face vertex indices out of range (0..{len(v) - 1}): "
                             f"{int(faces.min())}..{int(faces.max())}")
        color = _surface_color(geom)
        if np.linalg.det(transform[:3, :3]) < 0:
            faces = faces[:, ::-1]
            color = _reverse_corners(color)
        parts.append((v, faces, _face_albedo(geom), color))
    up = "y" if path.suffix.lower() in (".glb", ".gltf") else None  # glTF is y-up by specification
    return parts, up, 1.0


def _reverse_corners(color: SurfaceColor | None) -> SurfaceColor | None:
    """The colour of faces whose corner order was reversed (``faces[:, ::-1]``)."""
    if color is None:
        return None
    flip = None if color.corner_rgb is None else color.corner_rgb[:, ::-1]
    uv = None if color.corner_uv is None else color.corner_uv[:, ::-1]
    return SurfaceColor(color.face_rgb, flip, uv, color.face_texture, color.textures)


def _safe_str(e: BaseException) -> str:
    """``str(e)``, or its ``repr`` where formatting it fails (a pxr Tf error holding non-UTF-8 bytes)."""
    try:
        return str(e)
    except Exception:
        try:
            return repr(e)
        except Exception:
            return "its message is not printable: the file may hold bytes that are not UTF-8"


def _read_usd(path: Path) -> tuple[list[tuple], str | None, float]:
    """Every visible ``UsdGeom.Mesh`` with its world transform and displayColor, the stage's up axis and unit."""
    from pxr import Usd, UsdGeom

    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as e:
        raise SceneError(f"{path}: could not be read ({type(e).__name__}: {_safe_str(e)})".replace("\n", " ")) from e
    if stage is None:
        raise SceneError(f"{path}: could not be read (usd-core returned no stage)")
    up = str(UsdGeom.GetStageUpAxis(stage)).lower()
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    time = Usd.TimeCode.EarliestTime()  # the first time sample, or the default value where there are none
    xf = UsdGeom.XformCache(time)
    parts = []
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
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
        color = _usd_color(pv, time, counts, poly, faces, corner, len(pts), len(idx))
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
        parts.append((world, faces, np.clip(albedo, 0.0, 1.0), color))
    return parts, up, mpu


Z_UP = {"z": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "y": [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]}  # rotation matrix of _to_z_up per up axis


def _to_z_up(v: np.ndarray, up: str) -> np.ndarray:
    """Rotate a y-up point set into z-up (+90 deg about x: (x, y, z) -> (x, -z, y), ``Z_UP["y"]``); z-up is
    returned as is."""
    if up == "y":
        return np.column_stack([v[:, 0], -v[:, 2], v[:, 1]])
    return v


Y_WINS = 0.05  # ``up_guess``: y is the up axis where its evidence exceeds this (ties, boxes and flat roofs, go to z)
UP_CLEAR = 0.1  # a guess whose evidence lies within this of ``Y_WINS`` is not clear-cut


def up_guess_unclear(evidence: float) -> bool:
    """Whether ``up_guess``'s evidence lies so near the point where its answer flips that the guess is not
    clear-cut."""
    return abs(evidence - Y_WINS) < UP_CLEAR


def up_guess(vertices: np.ndarray, faces: np.ndarray) -> tuple[str, float]:
    """``guess_up``'s axis and its evidence: buildings have sloped surfaces looking up (roofs, open-bottom scans)
    and few looking down, so per axis the area-weighted excess of up-tilted over down-tilted faces (a share of the
    area) is scored; the evidence is y's score less z's (a negative z score counts as 0). y wins where the evidence
    exceeds ``Y_WINS``, so ties (boxes, flat roofs) go to z; within ``UP_CLEAR`` of it the guess is not clear-cut
    (``up_guess_unclear``)."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(n, axis=1)
    total = area.sum()
    if total <= 0:
        return "z", 0.0
    n = n / np.maximum(area, 1e-300)[:, None]
    score = {}
    for name, ax in (("y", 1), ("z", 2)):
        c = n[:, ax]
        score[name] = (area[(c > 0.2) & (c < 0.985)].sum() - area[(c < -0.2) & (c > -0.985)].sum()) / total
    evidence = float(score["y"] - max(score["z"], 0.0))
    return ("y" if evidence > Y_WINS else "z"), evidence


def guess_up(vertices: np.ndarray, faces: np.ndarray) -> str:
    """Guess "y" or "z" for a file without up-axis metadata (``up_guess``)."""
    return up_guess(vertices, faces)[0]


def _merge_close_vertices(v: np.ndarray, faces: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices within 1e-8 units (trimesh's tolerance; 1e-8 of ``size`` for meshes under one unit), keeping
    the first of each group, in order. Rounded relative to the minimum corner, so that a mesh far from the origin
    merges like one at it. The step is at least 1e-15 of ``size`` (float64's resolution), so that huge coordinates
    do not overflow."""
    digits = max(8, 8 - int(np.floor(np.log10(size))))
    step = max(10.0**-digits, 1e-15 * size)
    q = np.round((v - v.min(0)) / step)
    _, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return v[first[order]], rank[inverse.ravel()][faces]


def read_mesh(path: str | os.PathLike, up: str = "auto") -> tuple[trimesh.Trimesh, np.ndarray, dict]:
    """Read, merge and validate a mesh file, z-up, in metres where the file says (USD metersPerUnit), unfitted.

    Returns (mesh, per-face albedo [F] float32, info {"up": "y"|"z", "meters_per_unit": float, "color":
    SurfaceColor of the faces or None, "up_guess": ``up_guess``'s evidence where the axis was guessed, else None}).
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
    color = merge_colors([p[3] for p in parts], [p[2] for p in parts])
    bad = ~np.isfinite(v).all(1)
    if bad.any():
        raise SceneError(f"{path}: {int(bad.sum())} of {len(v)} vertices are NaN or inf")
    with np.errstate(over="ignore"):
        size = float(np.ptp(v, axis=0).max())
    if not np.isfinite(size):
        raise SceneError(f"{path}: coordinates too large (their extent overflows float64)")
    unit_v = (v - v.min(0)) / max(size, 1e-300)  # unit-sized: areas neither overflow nor underflow
    tri = unit_v[faces]
    keep = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 1e-12
    if not keep.any():
        raise SceneError(f"{path}: degenerate (all {len(faces)} triangles have zero area)")
    faces, albedo = faces[keep], albedo[keep]
    color = None if color is None else color.subset(keep)
    axis, evidence = up, None
    if up == "auto":
        axis, evidence = (up_hint, None) if up_hint else up_guess(unit_v, faces)
    v, faces = _merge_close_vertices(v, faces, size)
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])
    mesh = trimesh.Trimesh(_to_z_up(v, axis), faces[ok], process=False)
    albedo = albedo[ok]
    color = None if color is None else color.subset(ok)
    if len(mesh.faces) == 0:
        raise SceneError(f"{path}: degenerate (every triangle collapses when its corners are merged)")
    mesh.remove_unreferenced_vertices()
    ext = np.ptp(mesh.vertices, axis=0)
    if (ext <= 1e-9 * max(ext.max(), 1e-30)).any():
        flat = "xyz"[int(np.argmin(ext))]
        raise SceneError(f"{path}: degenerate (flat: zero extent along {flat} after making it z-up)")
    return mesh, albedo, {"up": axis, "meters_per_unit": mpu, "color": color, "up_guess": evidence}
