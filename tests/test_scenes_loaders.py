"""Mesh loaders: every format (files written here with trimesh and usd-core), up axis, multi-part merging, fitting,
albedo, dataset layouts, bad input, export round trips."""

import warnings

import numpy as np
import pytest
import trimesh
from PIL import Image
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from gennbv_warp.scenes import (
    SceneError,
    dataset_layout,
    export_scene,
    find_mesh_files,
    load_mesh,
    load_scenes,
    make_house,
)
from gennbv_warp.scenes import guess_up

FIT = np.array([15.0, 15.0, 8.0])


def _two_boxes() -> trimesh.Scene:
    """Two coloured boxes placed by scene-graph transforms (z-up, units: cm, offset far from the origin)."""
    a = trimesh.creation.box(extents=(400.0, 300.0, 250.0))
    a.visual.face_colors = [200, 200, 200, 255]
    b = trimesh.creation.box(extents=(100.0, 100.0, 500.0))
    b.visual.face_colors = [40, 40, 40, 255]
    sc = trimesh.Scene()
    sc.add_geometry(a, node_name="a", transform=trimesh.transformations.translation_matrix((1000.0, 2000.0, 125.0)))
    sc.add_geometry(b, node_name="b", transform=trimesh.transformations.translation_matrix((1150.0, 2100.0, 250.0)))
    return sc


def _expected_fit(vertices: np.ndarray, fit=FIT) -> np.ndarray:
    lo, hi = vertices.min(0), vertices.max(0)
    s = np.min(np.asarray(fit) / (hi - lo))
    return vertices * s - s * np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])


def _same_point_set(a: np.ndarray, b: np.ndarray, tol=1e-6):
    a = np.unique(np.round(a / tol).astype(np.int64), axis=0)
    b = np.unique(np.round(b / tol).astype(np.int64), axis=0)
    assert a.shape == b.shape and np.array_equal(a, b)


@pytest.fixture(scope="module")
def ref():
    sc = _two_boxes()
    merged = sc.to_mesh()
    return sc, np.asarray(merged.vertices), merged


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb", "gltf"])
def test_trimesh_formats_merge_parts_and_fit(tmp_path, ref, ext):
    sc, world, merged = ref
    path = tmp_path / f"two.{ext}"
    if ext in ("glb", "gltf"):
        # glTF is y-up: write the scene rotated into y-up so that the auto up axis brings it back.
        yup = sc.copy()
        yup.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))
        yup.export(str(path))
    elif ext == "obj":
        sc.export(str(path))
    else:
        merged.export(str(path))
    mesh, albedo = load_mesh(path, up="auto" if ext in ("glb", "gltf") else "z")
    assert len(mesh.faces) == 24 and albedo.shape == (24,)
    _same_point_set(np.asarray(mesh.vertices), _expected_fit(world), tol=1e-4)
    assert np.isclose(mesh.area, (merged.area) * (8.0 / 500.0) ** 2, rtol=1e-6)
    if ext != "stl" and ext != "off":  # STL and OFF carry no colour: the default albedo
        grey = sorted(set(np.round(albedo, 3)))
        assert np.allclose(grey, [40 / 255, 200 / 255], atol=2e-3)
    else:
        assert np.allclose(albedo, 0.7)


def test_fitting_box_centre_base_and_uniform_scale(tmp_path):
    rng = np.random.default_rng(0)
    m = trimesh.creation.icosphere(subdivisions=2)
    m.apply_scale((3000.0, 1000.0, 2000.0))  # millimetres
    m.apply_translation((12345.0, -6789.0, 420.0))
    m.export(tmp_path / "blob.ply")
    mesh, _ = load_mesh(tmp_path / "blob.ply", up="z")
    lo, hi = mesh.bounds
    assert abs(lo[2]) < 1e-9 and np.allclose((lo[:2] + hi[:2]) / 2, 0, atol=1e-9)
    ext = hi - lo
    assert np.all(ext <= FIT + 1e-9) and np.isclose(np.max(ext / FIT), 1.0)
    # uniform: all pairwise distances scale by one factor
    i, j = rng.integers(0, len(m.vertices), (2, 50))
    d0 = np.linalg.norm(m.vertices[i] - m.vertices[j], axis=1)
    d1 = np.linalg.norm(mesh.vertices[i] - mesh.vertices[j], axis=1)
    scale = np.min(FIT / np.ptp(m.vertices, axis=0))
    np.testing.assert_allclose(d1[d0 > 0] / d0[d0 > 0], scale, rtol=1e-6)  # PLY stores float32
    small, _ = load_mesh(tmp_path / "blob.ply", fit=(2.0, 2.0, 2.0), up="z")
    assert np.isclose(np.ptp(small.vertices, axis=0).max(), 2.0)
    raw, _ = load_mesh(tmp_path / "blob.ply", fit=None, up="z")  # no fit: size kept, recentred
    np.testing.assert_allclose(np.ptp(raw.vertices, axis=0), np.ptp(m.vertices, axis=0), rtol=1e-9)
    assert abs(raw.bounds[0, 2]) < 1e-9


def test_up_axis_y_and_z_and_guess(tmp_path):
    house, _ = make_house(2, fit=None)
    v = np.asarray(house.vertices)
    y_up = np.column_stack([v[:, 0], v[:, 2], -v[:, 1]])  # the same house written y-up
    trimesh.Trimesh(y_up, house.faces, process=False).export(tmp_path / "y.obj")
    trimesh.Trimesh(v, house.faces, process=False).export(tmp_path / "z.obj")
    ref = _expected_fit(v)
    for name, up in (("y.obj", "y"), ("y.obj", "auto"), ("z.obj", "z"), ("z.obj", "auto")):
        mesh, _ = load_mesh(tmp_path / name, up=up)
        _same_point_set(np.asarray(mesh.vertices), ref, tol=1e-5)
    assert guess_up(y_up, np.asarray(house.faces)) == "y" and guess_up(v, np.asarray(house.faces)) == "z"
    box = trimesh.creation.box()
    assert guess_up(np.asarray(box.vertices), np.asarray(box.faces)) == "z"  # no evidence: z


def test_an_unclear_up_guess_warns_once_a_load_naming_the_file(tmp_path, monkeypatch):
    """House 22 written y-up has almost no sloped-area evidence: ``--up auto`` still picks z (the pick is unchanged)
    but warns once per load of the folder, naming the file, the axis and how to force one; house 2 (clear) and a
    forced axis do not warn."""
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))
    for seed in (2, 22):
        house, _ = make_house(seed, fit=None)
        v = np.asarray(house.vertices)
        trimesh.Trimesh(np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]), house.faces, process=False).export(
            tmp_path / f"y{seed}.obj")
    for up in ("auto", "y"):
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            for _ in range(2):  # the second load hits the cache, whose meta keeps the evidence: warned again
                scenes = load_scenes(tmp_path, up=up, num_samples=500, outer_surface=False, progress=False)
        msgs = [str(x.message) for x in w if "up axis" in str(x.message)]
        if up == "auto":
            assert [s.meta["up"] for s in scenes] == ["y", "z"] and len(msgs) == 2 and msgs[0] == msgs[1], msgs
            assert msgs[0].startswith(f"{tmp_path}: up axis guessed, but not clear-cut")
            assert "1 of 2 mesh(es): y22.obj as z;" in msgs[0]
            assert "force it with --up y or --up z" in msgs[0] and "\n" not in msgs[0]
        else:
            assert [s.meta["up"] for s in scenes] == ["y", "y"] and msgs == []


def test_an_up_guess_is_unclear_near_where_its_answer_flips():
    from gennbv_warp.scenes.readers import UP_CLEAR, Y_WINS, up_guess_unclear

    assert up_guess_unclear(Y_WINS) and up_guess_unclear(Y_WINS + 0.9 * UP_CLEAR)  # y by a hair
    assert up_guess_unclear(Y_WINS - 0.9 * UP_CLEAR)  # z by a hair
    assert not up_guess_unclear(Y_WINS + 1.1 * UP_CLEAR) and not up_guess_unclear(Y_WINS - 1.1 * UP_CLEAR)
    assert not up_guess_unclear(-0.08)  # z by 0.13: clear, though within 0.1 of 0 (the old band's centre)


def _usd_mesh(stage, path, points, counts, indices, translate=(0, 0, 0), scale=1.0):
    xf = UsdGeom.Xform.Define(stage, path)
    xf.AddTranslateOp().Set(Gf.Vec3d(*translate))
    xf.AddScaleOp().Set(Gf.Vec3f(scale, scale, scale))
    m = UsdGeom.Mesh.Define(stage, path + "/mesh")
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    m.CreateFaceVertexCountsAttr(Vt.IntArray(list(counts)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray(list(indices)))
    return m


_CUBE_PTS = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], np.float64)
_CUBE_QUADS = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]  # outward


@pytest.mark.parametrize("ext", ["usda", "usdc", "usd"])
def test_usd_meshes_transforms_up_axis_units_colors(tmp_path, ext):
    path = tmp_path / f"stage.{ext}"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)  # centimetres
    flat = [i for q in _CUBE_QUADS for i in q]
    a = _usd_mesh(stage, "/World/a", _CUBE_PTS, [4] * 6, flat, translate=(100, 0, 0), scale=200.0)
    a.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform).Set(Vt.Vec3fArray([Gf.Vec3f(0.2, 0.2, 0.2)] * 6))
    b = _usd_mesh(stage, "/World/b", _CUBE_PTS, [4] * 6, flat, translate=(0, 200, 0), scale=50.0)
    b.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(0.9, 0.9, 0.9)]))
    c = _usd_mesh(stage, "/World/hidden", _CUBE_PTS, [4] * 6, flat, translate=(5000, 0, 0), scale=10.0)
    UsdGeom.Imageable(c.GetPrim()).MakeInvisible()
    stage.GetRootLayer().Save()

    # reference by hand: a = 200 * cube + (100, 0, 0); b = 50 * cube + (0, 200, 0), y-up -> z-up: (x, -z, y)
    world = np.concatenate([_CUBE_PTS * 200 + (100, 0, 0), _CUBE_PTS * 50 + (0, 200, 0)])
    zup = np.column_stack([world[:, 0], -world[:, 2], world[:, 1]])
    mesh, albedo = load_mesh(path)  # auto: the stage's up axis
    assert len(mesh.faces) == 24  # 12 quads fanned into triangles, the invisible mesh skipped
    _same_point_set(np.asarray(mesh.vertices), _expected_fit(zup), tol=1e-4)
    assert mesh.is_winding_consistent and mesh.volume > 0
    assert sorted(set(np.round(albedo, 4))) == [0.2, 0.9]
    raw, _ = load_mesh(path, fit=None)  # no fit: metres from metersPerUnit
    np.testing.assert_allclose(np.ptp(raw.vertices, axis=0), [3.0, 2.0, 2.5], rtol=1e-6)
    forced, _ = load_mesh(path, up="z")  # an explicit up axis overrides the stage's
    _same_point_set(np.asarray(forced.vertices), _expected_fit(world), tol=1e-4)


def test_usd_vertex_and_facevarying_colors(tmp_path):
    path = tmp_path / "colors.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)  # USD's default is centimetres
    flat = [i for q in _CUBE_QUADS for i in q]
    m = _usd_mesh(stage, "/a", _CUBE_PTS, [4] * 6, flat)
    m.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(
        Vt.Vec3fArray([Gf.Vec3f(*(p[2],) * 3) for p in _CUBE_PTS]))  # grey = z
    n = _usd_mesh(stage, "/b", _CUBE_PTS, [4] * 6, flat, translate=(3, 0, 0))
    n.CreateDisplayColorPrimvar(UsdGeom.Tokens.faceVarying).Set(Vt.Vec3fArray([Gf.Vec3f(0.5, 0.5, 0.5)] * 24))
    stage.GetRootLayer().Save()
    mesh, albedo = load_mesh(path, fit=None)
    c = mesh.triangles_center
    first = c[:, 0] < 0.0  # recentred in x: cube a at x in [-2, -1], cube b at [1, 2]
    # vertex colours: a triangle's albedo is the mean of its corners' z
    np.testing.assert_allclose(albedo[first], mesh.vertices[mesh.faces[first]][:, :, 2].mean(1), atol=1e-6)
    np.testing.assert_allclose(albedo[~first], 0.5, atol=1e-6)


def _z_up_stage(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    return stage


def test_usd_instance_proxies_are_read_with_their_transforms(tmp_path):
    path = tmp_path / "instanced.usda"
    stage = _z_up_stage(path)
    flat = [i for q in _CUBE_QUADS for i in q]
    proto = _usd_mesh(stage, "/Proto", _CUBE_PTS, [4] * 6, flat)
    proto.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(0.3, 0.3, 0.3)]))
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)  # only its instances are drawn
    for name, translate, scale in (("i0", (0, 0, 0), 1.0), ("i1", (5, 0, 0), 2.0)):
        xf = UsdGeom.Xform.Define(stage, f"/World/{name}")
        xf.AddTranslateOp().Set(Gf.Vec3d(*translate))
        xf.AddScaleOp().Set(Gf.Vec3f(scale, scale, scale))
        xf.GetPrim().GetReferences().AddInternalReference("/Proto")
        xf.GetPrim().SetInstanceable(True)
    stage.GetRootLayer().Save()
    assert not [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]  # instance proxies only
    mesh, albedo = load_mesh(path)
    assert len(mesh.faces) == 24 and mesh.is_winding_consistent and mesh.volume > 0
    world = np.concatenate([_CUBE_PTS, _CUBE_PTS * 2 + (5, 0, 0)])
    _same_point_set(np.asarray(mesh.vertices), _expected_fit(world), tol=1e-4)
    np.testing.assert_allclose(albedo, 0.3, atol=1e-6)


def test_usd_time_sampled_points_and_transforms_use_the_earliest_sample(tmp_path):
    path = tmp_path / "animated.usda"
    stage = _z_up_stage(path)
    flat = [i for q in _CUBE_QUADS for i in q]
    m = _usd_mesh(stage, "/a", _CUBE_PTS, [4] * 6, flat)
    m.GetPointsAttr().Clear()  # time samples only, no default value
    m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((_CUBE_PTS * (4, 3, 2)).astype(np.float32)), 1.0)
    m.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((_CUBE_PTS * 9).astype(np.float32)), 2.0)
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/a"))
    xf.GetOrderedXformOps()[1].GetAttr().Clear()  # the scale op, time-sampled too
    xf.GetOrderedXformOps()[1].Set(Gf.Vec3f(2, 1, 1), 1.0)
    xf.GetOrderedXformOps()[1].Set(Gf.Vec3f(7, 7, 7), 2.0)
    _usd_mesh(stage, "/b", _CUBE_PTS, [4] * 6, flat, translate=(20, 0, 0))  # static: default values
    stage.GetRootLayer().Save()
    mesh, _ = load_mesh(path, fit=None)
    assert len(mesh.faces) == 24
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), [21.0, 3.0, 2.0], rtol=1e-6)  # a: 8 x 3 x 2 at t=1


@pytest.mark.parametrize("where", ["beside", "up", "absolute"])
def test_textured_obj_albedo(tmp_path, where):
    """An OBJ's texture is read wherever its MTL names it: beside the OBJ, ``../`` or an absolute path (trimesh 5's
    default resolver reads only the OBJ's folder and drops the others silently)."""
    obj_dir = tmp_path / "house"
    tex = {"beside": obj_dir / "tex.png", "up": tmp_path / "textures" / "tex.png",
           "absolute": tmp_path / "textures" / "tex.png"}[where]
    name = {"beside": "tex.png", "up": "../textures/tex.png", "absolute": str(tex)}[where]
    tex.parent.mkdir(parents=True, exist_ok=True)
    obj_dir.mkdir(exist_ok=True)
    Image.fromarray(np.array([[[0, 0, 0], [255, 255, 255]]], np.uint8)).save(tex)
    (obj_dir / "q.mtl").write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {name}\n")
    (obj_dir / "q.obj").write_text(
        "mtllib q.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\n"
        "vt 0.25 0.5\nvt 0.75 0.5\nusemtl m\nf 1/1 2/1 5/1\nf 2/2 3/2 5/2\nf 3/1 4/1 5/1\nf 4/2 1/2 5/2\n"
    )
    mesh, albedo = load_mesh(obj_dir / "q.obj", fit=None, up="z")  # an open pyramid (no bottom): fine
    assert not mesh.is_watertight
    c = mesh.triangles_center - mesh.bounds[0]  # undo the recentring
    dark = np.isclose(c[:, 0], 1 / 3)  # faces 1 and 3 (centres at x = 1/3) map to the black texel
    white = ~dark
    assert np.all(albedo[white] > 0.9) and np.all(albedo[dark] < 0.1)


def test_dataset_layouts(tmp_path):
    box = trimesh.creation.box(extents=(4, 3, 2))
    for rel in [
        "h3k/BAT10_SETB_HOUSE2.obj",
        "h3k/BAT1_SETA_HOUSE1.obj",
        "h3k/BAT1_SETA_HOUSE1_WTR.obj",
        "h3k/BAT2_SETA_HOUSE12.obj",
        "omni/raw_scans/house/house_002/Scan/Scan.obj",
        "omni/raw_scans/house/house_001/Scan/Scan.obj",
        "other/a/thing.stl",
        "other/b/thing.stl",
    ]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        box.export(tmp_path / rel)
    lay = dataset_layout(tmp_path / "h3k/BAT1_SETA_HOUSE1_WTR.obj")
    assert lay == {"dataset": "houses3k", "name": "BAT1_SETA_HOUSE1_WTR", "batch": 1, "set": "A", "house": 1,
                   "wtr": True}
    lay = dataset_layout(tmp_path / "omni/raw_scans/house/house_002/Scan/Scan.obj")
    assert lay == {"dataset": "omniobject3d", "name": "house_002", "category": "house", "index": 2}
    assert dataset_layout(tmp_path / "other/a/thing.stl") is None
    scenes = load_scenes(tmp_path / "h3k", num_samples=2000, cache=False, progress=False)
    assert [s.name for s in scenes] == ["BAT1_SETA_HOUSE1", "BAT1_SETA_HOUSE1_WTR", "BAT2_SETA_HOUSE12",
                                        "BAT10_SETB_HOUSE2"]  # natural order
    assert scenes[3].meta["batch"] == 10 and scenes[3].meta["set"] == "B"
    omni = load_scenes(tmp_path / "omni", num_samples=2000, cache=False, progress=False)
    assert [s.name for s in omni] == ["house_001", "house_002"] and omni[0].meta["category"] == "house"
    other = load_scenes(tmp_path / "other", num_samples=2000, cache=False, progress=False)
    assert [s.name for s in other] == ["a/thing", "b/thing"]  # unique names from relative paths
    everything = load_scenes(tmp_path, count=5, num_samples=2000, cache=False, progress=False)
    assert len(everything) == 5 and len({s.name for s in everything}) == 5
    assert len(find_mesh_files(tmp_path)) == 8


def test_single_file_spec(tmp_path):
    trimesh.creation.box(extents=(4, 3, 2)).export(tmp_path / "shed.off")
    (s,) = load_scenes(tmp_path / "shed.off", num_samples=3000, cache=False, progress=False)
    assert s.name == "shed" and s.source == str(tmp_path / "shed.off") and len(s.surface_points) == 3000
    assert np.isclose(np.ptp(s.vertices, axis=0).max() / 15.0, 1.0)


def test_asking_for_more_scenes_than_there_are_warns_once(tmp_path):
    trimesh.creation.box(extents=(4, 3, 2)).export(tmp_path / "shed.off")
    for spec in (tmp_path, tmp_path / "shed.off"):
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            scenes = load_scenes(spec, count=5, num_samples=500, up="z", cache=False, progress=False)
            assert len(scenes) == 1 and len(load_scenes(spec, count=1, num_samples=500, up="z", cache=False,
                                                        progress=False)) == 1
        assert [str(x.message) for x in w] == [f"{spec}: 5 scenes asked for, 1 usable; loaded 1"]


# ----------------------------------------------------------------------------------------------------- bad input
def _bad_files(tmp_path):
    (tmp_path / "empty.obj").write_text("# no geometry\n")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 inf\nf 1 2 3\nf 1 2 4\n")
    (tmp_path / "degenerate.obj").write_text("v 0 0 0\nv 1 1 1\nv 2 2 2\nf 1 2 3\n")  # collinear: zero area
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")  # no height
    (tmp_path / "garbage.ply").write_text("this is not a ply file\n")
    (tmp_path / "scan.xyz").write_text("0 0 0\n")
    (tmp_path / "negative.ply").write_text(_ply_tetra("3 0 2 -1"))  # used to wrap to the last vertex
    (tmp_path / "beyond.ply").write_text(_ply_tetra("3 0 2 99"))  # used to raise a bare IndexError
    (tmp_path / "bytes.usda").write_bytes(b'#usda 1.0\ndef Mesh "b\xff\xfe"\n{\n  int x = \xff\n}\n')  # not UTF-8
    return {
        "empty.obj": "empty (no triangles)",
        "nan.obj": "2 of 4 vertices are NaN or inf",
        "degenerate.obj": "degenerate (all 1 triangles have zero area)",
        "flat.obj": "degenerate (flat: zero extent along z",
        "garbage.ply": "could not be read",
        "negative.ply": "face vertex indices out of range (0..3): -1..3",
        "beyond.ply": "face vertex indices out of range (0..3): 0..99",
        "bytes.usda": "could not be read (ErrorException: ",
    }


def _ply_tetra(last_face: str) -> str:
    """An ASCII PLY tetrahedron whose last face is ``last_face``."""
    head = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    head += "element face 4\nproperty list uchar int vertex_indices\nend_header\n"
    return head + "0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 1 2 3\n" + last_face + "\n"


def test_bad_input_errors_name_file_and_reason(tmp_path):
    cases = _bad_files(tmp_path)
    for name, reason in cases.items():
        with pytest.raises(SceneError) as e:
            load_mesh(tmp_path / name, up="z")
        assert str(e.value).startswith(str(tmp_path / name) + ": ") and reason in str(e.value), str(e.value)
    with pytest.raises(SceneError, match=r"missing\.obj: file not found"):
        load_mesh(tmp_path / "missing.obj")
    with pytest.raises(SceneError, match=r"scan\.xyz: unsupported format '\.xyz' \(supported: \.obj, "):
        load_mesh(tmp_path / "scan.xyz")
    with pytest.raises(SceneError, match="is a folder"):
        load_mesh(tmp_path)
    with pytest.raises(SceneError, match="not a split name"):
        load_scenes(tmp_path / "nowhere")
    assert issubclass(SceneError, ValueError)


def test_folder_skips_bad_files_with_one_warning(tmp_path):
    cases = _bad_files(tmp_path)
    with pytest.raises(SceneError) as e:  # nothing usable: fail, listing every file
        load_scenes(tmp_path, cache=False, progress=False)
    assert "no usable mesh files (8 skipped)" in str(e.value)
    assert all(name in str(e.value) for name in cases)
    trimesh.creation.box(extents=(4, 3, 2)).export(tmp_path / "good.stl")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        scenes = load_scenes(tmp_path, num_samples=2000, cache=False, progress=False)
    assert [s.name for s in scenes] == ["good"]
    msgs = [str(x.message) for x in w if "skipped" in str(x.message)]
    assert len(msgs) == 1 and "skipped 8 unusable mesh file(s)" in msgs[0]
    assert all(f"{tmp_path / name}: {reason}" in msgs[0] for name, reason in cases.items())
    empty = tmp_path / "nothing_here"
    empty.mkdir()
    with pytest.raises(SceneError, match="no mesh files"):
        load_scenes(empty)


# -------------------------------------------------------------------------------------------------------- export
@pytest.mark.parametrize("ext", ["obj", "ply", "glb", "usd", "usda", "usdc"])
def test_export_round_trip(tmp_path, ext):
    mesh, albedo = make_house(4)
    path = export_scene((mesh, albedo), tmp_path / f"h.{ext}")
    back, alb2 = load_mesh(path)
    _same_point_set(np.asarray(back.vertices), np.asarray(mesh.vertices), tol=1e-4)
    assert len(back.faces) == len(mesh.faces)
    # the same albedo on the same triangles (8-bit colour in OBJ / PLY / GLB, float in USD)
    key = lambda m: np.round(np.asarray(m.triangles_center), 4)  # noqa: E731
    order_a = np.lexsort(key(mesh).T)
    order_b = np.lexsort(key(back).T)
    np.testing.assert_allclose(alb2[order_b], albedo[order_a], atol=0.5 / 255 + (1e-6 if "usd" in ext else 0))
    if "usd" in ext:
        stage = Usd.Stage.Open(str(path))
        assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
        prim = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)][0]
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        assert pv.GetInterpolation() == UsdGeom.Tokens.uniform
    with pytest.raises(ValueError, match="cannot export"):
        export_scene((mesh, albedo), tmp_path / "h.xyz")


def test_messy_house_files_load_back_to_the_house(tmp_path):
    """scripts/messy_meshes.py: multi-part, flipped faces, cm, y-up, off the origin, holes -> the loader fits the
    file back onto the clean house (same vertices and albedo; the kept faces only)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("messy_meshes", Path(__file__).parents[1] / "scripts/messy_meshes.py")
    messy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(messy)
    mesh, albedo = make_house(1_000_000)
    for holes in (0.0, 0.05):
        scene = messy.messy_scene(mesh, albedo, np.random.default_rng(0), holes, 0.2)
        assert len(scene.geometry) > 1
        path = tmp_path / f"messy_{holes}.glb"
        scene.export(str(path))
        got, got_albedo = load_mesh(path)
        kept = sum(len(g.faces) for g in scene.geometry.values())
        assert len(got.faces) == kept and (kept == len(mesh.faces)) == (holes == 0.0)
        if holes == 0.0:  # whole: fitted exactly back onto the clean house (face order and winding aside)
            np.testing.assert_allclose(got.bounds, mesh.bounds, atol=1e-4)
            clean_c = np.round(mesh.triangles_center, 3)
            got_c = np.round(got.triangles_center, 3)
            order_clean, order_got = np.lexsort(clean_c.T), np.lexsort(got_c.T)
            np.testing.assert_allclose(got_c[order_got], clean_c[order_clean], atol=2e-3)
            np.testing.assert_allclose(got_albedo[order_got], albedo[order_clean], atol=1 / 255 + 1e-6)


def _file_vertices(scene) -> np.ndarray:
    """Scene vertices mapped back into the file's frame with the inverse of ``meta["file_to_scene"]``."""
    t = scene.meta["file_to_scene"]
    rot = np.asarray(t["rotation"])
    assert np.allclose(rot @ rot.T, np.eye(3)) and np.isclose(np.linalg.det(rot), 1.0)
    return (np.asarray(scene.vertices, np.float64) - t["shift"]) / t["scale"] @ rot  # rot.T @ p, row-wise


@pytest.mark.parametrize("case", ["glb_cm_y_up", "usd_cm_y_up_unfitted", "obj_z_up_fitted", "ply_guessed_y_up"])
def test_file_to_scene_inverts_onto_the_file_vertices(tmp_path, ref, case):
    sc, world, _ = ref  # cm, z-up, far from the origin
    yup = np.column_stack([world[:, 0], world[:, 2], -world[:, 1]])
    fit = None if "unfitted" in case else (15.0, 15.0, 8.0)
    if case == "glb_cm_y_up":
        path, file_v, up = tmp_path / "a.glb", yup, "y"
        sc_y = sc.copy()
        sc_y.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))
        sc_y.export(str(path))
    elif case == "usd_cm_y_up_unfitted":
        path, file_v, up = tmp_path / "a.usda", _CUBE_PTS * 200 + (100, 0, 0), "y"
        stage = Usd.Stage.CreateNew(str(path))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 0.01)
        _usd_mesh(stage, "/a", _CUBE_PTS, [4] * 6, [i for q in _CUBE_QUADS for i in q], (100, 0, 0), 200.0)
        stage.GetRootLayer().Save()
    elif case == "obj_z_up_fitted":
        path, file_v, up = tmp_path / "a.obj", world, "z"
        sc.export(str(path))
    else:  # a house written y-up into a PLY: the up axis is guessed
        house, _ = make_house(2, fit=None)
        v = np.asarray(house.vertices) * 100 + 5000
        file_v = np.column_stack([v[:, 0], v[:, 2], -v[:, 1]])
        path, up = tmp_path / "a.ply", "y"
        trimesh.Trimesh(file_v, house.faces, process=False).export(path)
    (scene,) = load_scenes(path, fit=fit, num_samples=500, cache=False, progress=False)
    t = scene.meta["file_to_scene"]
    assert t["up"] == up and t["rotation"] == ([[1, 0, 0], [0, 0, -1], [0, 1, 0]] if up == "y" else np.eye(3).tolist())
    if fit is None:
        assert t["meters_per_unit"] == 0.01 and t["scale"] == 0.01
    from scipy.spatial import cKDTree

    back, file_v = _file_vertices(scene), np.asarray(file_v, np.float64)
    size = np.ptp(file_v, axis=0).max()
    for a, b in ((back, file_v), (file_v, back)):  # the same point sets, to float32 precision of the scene
        assert cKDTree(b).query(a)[0].max() <= 1e-6 * size


def test_a_fine_lattice_too_large_for_int32_keys_names_the_scene():
    from gennbv_warp.pool import brick_map

    with pytest.raises(ValueError, match=r"^scene 'huge/house': fine lattice \(2000, 2000, 2000\) exceeds int32 keys"):
        brick_map(np.array([0]), (2000, 2000, 2000), name="huge/house")
