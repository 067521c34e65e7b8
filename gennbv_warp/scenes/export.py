"""Writing scenes as mesh files: OBJ, PLY, GLB (trimesh) and USD, USDA, USDC (usd-core), grey albedo as colour."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import trimesh

from .readers import USD_FORMATS, _face_albedo
from .scene import Scene

EXPORT_FORMATS = (".obj", ".ply", ".glb", ".usd", ".usda", ".usdc")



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

