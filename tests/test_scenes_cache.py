"""Disk cache: hits return the same arrays without recomputing; keys follow content and ground-truth parameters."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

import gennbv_warp.scenes.cache as cache
import gennbv_warp.scenes.ground_truth as ground_truth
import gennbv_warp.scenes.sources as sources
import gennbv_warp.scenes.splits as splits
from gennbv_warp.scenes import house_scene, load_scenes

ARRAYS = ("vertices", "faces", "face_albedo", "surface_points", "fine_origin", "fine_dims", "fine_voxels")


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("GENNBV_CACHE", str(d))
    return d


def _forbid(monkeypatch, *targets):
    def boom(*a, **k):
        raise AssertionError("recomputed on a cache hit")

    for mod, name in targets:
        monkeypatch.setattr(mod, name, boom)


def _same(a, b):
    assert a.name == b.name and a.source == b.source and a.meta == b.meta
    assert a.fine_voxel_size == b.fine_voxel_size
    for k in ARRAYS:
        x, y = getattr(a, k), getattr(b, k)
        assert x.dtype == y.dtype and np.array_equal(x, y), k


def test_procedural_hit_without_recomputation(cache_dir, monkeypatch):
    first = load_scenes("houses-test", count=3, num_samples=4000, progress=False)
    assert len(list(cache_dir.glob("*.npz"))) == 3 and len(list(cache_dir.glob("*.ref"))) == 3
    _forbid(monkeypatch, (ground_truth, "sample_surface"), (splits, "build_house"), (splits, "build_shape"))
    again = load_scenes("houses-test", count=3, num_samples=4000, progress=False)
    for a, b in zip(first, again):
        _same(a, b)
    _same(house_scene(1, "houses-test", num_samples=4000), first[1])


def test_cached_equals_uncached(cache_dir):
    cached = load_scenes("shapes-test", count=2, num_samples=3000, progress=False)
    fresh = load_scenes("shapes-test", count=2, num_samples=3000, progress=False, cache=False)
    for a, b in zip(cached, fresh):
        _same(a, b)


def test_gt_parameters_change_the_key(cache_dir):
    a = house_scene(0, "houses-test", num_samples=3000)
    b = house_scene(0, "houses-test", num_samples=3000, fine_voxel_size=0.2)
    c = house_scene(0, "houses-test", num_samples=2000)
    assert len(list(cache_dir.glob("*.npz"))) == 3
    assert b.fine_voxel_size == 0.2 and len(c.surface_points) == 2000
    assert np.array_equal(a.vertices, b.vertices) and not np.array_equal(a.fine_dims, b.fine_dims)
    with pytest.raises(ValueError, match="fine_voxel_size"):
        house_scene(0, "houses-test", fine_voxel_size=0.3)


def test_file_hit_skips_reading_and_content_hit_skips_gt(cache_dir, tmp_path, monkeypatch):
    src = tmp_path / "m" / "bunker.ply"
    src.parent.mkdir()
    trimesh.creation.box(extents=(5, 4, 3)).export(src)
    (first,) = load_scenes(src, num_samples=3000, progress=False)
    # the same bytes under another name: the file is read (new source) but the ground truth comes from the cache
    copy = tmp_path / "m2" / "copy.ply"
    copy.parent.mkdir()
    shutil.copy(src, copy)
    _forbid(monkeypatch, (ground_truth, "sample_surface"))
    (dup,) = load_scenes(copy, num_samples=3000, progress=False)
    assert dup.name == "copy" and np.array_equal(dup.surface_points, first.surface_points)
    _forbid(monkeypatch, (sources, "read_mesh"))
    (again,) = load_scenes(src, num_samples=3000, progress=False)
    _same(again, first)
    # editing the file changes its key: read again
    trimesh.creation.box(extents=(6, 4, 3)).export(src)
    with pytest.raises(AssertionError, match="recomputed"):
        load_scenes(src, num_samples=3000, progress=False)


def test_corrupt_entry_is_a_miss(cache_dir):
    a = house_scene(2, "houses-test", num_samples=2000)
    for f in cache_dir.glob("*.npz"):
        f.write_bytes(b"not an npz")
    b = house_scene(2, "houses-test", num_samples=2000)
    _same(a, b)


def test_progress_bar_when_preprocessing(cache_dir, capsys):
    load_scenes("houses-test", count=5, num_samples=1000)
    assert "preprocessing houses-test" in capsys.readouterr().err
    load_scenes("houses-test", count=5, num_samples=1000)  # all hits: no bar
    assert "preprocessing" not in capsys.readouterr().err
    load_scenes("houses-test", count=7, num_samples=1000)  # 2 misses: too few for a bar
    assert "preprocessing" not in capsys.readouterr().err


def test_cache_dir_default(monkeypatch):
    monkeypatch.delenv("GENNBV_CACHE", raising=False)
    assert str(cache.cache_dir()).endswith(".cache/gennbv_warp/scenes")


def _entry_files(split: str, count: int, gt: dict) -> list:
    """(content .npz, source .ref) of the first ``count`` scenes of ``split`` in the cache."""
    out = []
    for i in range(count):
        skey = splits.procedural_source(split, i, gt=gt)[0]
        out.append((cache.cache_dir() / f"{cache.lookup_source(skey)}.npz", cache.cache_dir() / f"{skey}.ref"))
    return out


def _swap(a, b):
    tmp = a.with_suffix(".swap")
    a.rename(tmp)
    b.rename(a)
    tmp.rename(b)


def test_swapped_cache_files_are_misses_not_the_other_scene(cache_dir):
    fresh = load_scenes("houses-test", count=4, num_samples=1000, progress=False, cache=False)
    load_scenes("houses-test", count=4, num_samples=1000, progress=False)
    files = _entry_files("houses-test", 4, splits.gt_params(1000))
    _swap(files[0][0], files[3][0])  # two valid scene files change places on disk
    got = load_scenes("houses-test", count=4, num_samples=1000, progress=False)
    for a, b in zip(got, fresh):
        _same(a, b)
    _swap(files[1][1], files[2][1])  # and two source references
    for a, b in zip(load_scenes("houses-test", count=4, num_samples=1000, progress=False), fresh):
        _same(a, b)
    assert cache.load(files[0][0].stem) is not None  # rebuilt and rewritten under its own key
    for name in (files[0][0].stem, files[3][0].stem):
        (cache_dir / "x.npz").write_bytes((cache_dir / f"{name}.npz").read_bytes())
        assert cache.load("x") is None  # a valid file under a name that is not its key


def test_full_disk_warns_once_and_leaves_no_temporary_files(cache_dir, monkeypatch):
    def full(fh, *a, **k):
        fh.write(b"partial npz")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cache, "_warned", False)
    monkeypatch.setattr(np, "savez", full)
    with pytest.warns(UserWarning, match="scene cache disabled.*No space left"):
        got = load_scenes("houses-test", count=2, num_samples=1000, progress=False)
    assert [s.name for s in got] == ["houses-test/000000", "houses-test/000001"]
    assert sorted(p.suffix for p in cache_dir.iterdir()) == [".ref", ".ref"]  # no .tmp, no .npz
    monkeypatch.setattr(cache.os, "replace", lambda *a: (_ for _ in ()).throw(OSError(28, "No space left")))
    cache.remember_source("abc", "def")  # a failed reference write is silent and leaves nothing either
    assert not list(cache_dir.glob("*.tmp")) and not (cache_dir / "abc.ref").exists()


@pytest.mark.parametrize("module", cache.GT_MODULES)
def test_ground_truth_code_change_recomputes_cached_scenes(cache_dir, tmp_path, monkeypatch, module):
    src = tmp_path / "box.ply"
    trimesh.creation.box(extents=(5, 4, 3)).export(src)
    load_scenes(src, num_samples=1000, progress=False)
    house_scene(0, "houses-test", num_samples=1000)
    _forbid(monkeypatch, (ground_truth, "sample_surface"))
    load_scenes(src, num_samples=1000, progress=False)  # hits while the code is unchanged
    house_scene(0, "houses-test", num_samples=1000)
    read = cache._module_source
    monkeypatch.setattr(cache, "_module_source", lambda m: read(m) + (b"\n# upgraded" if m == module else b""))
    with pytest.raises(AssertionError, match="recomputed"):  # a file's scene
        load_scenes(src, num_samples=1000, progress=False)
    with pytest.raises(AssertionError, match="recomputed"):  # a procedural scene
        house_scene(0, "houses-test", num_samples=1000)


_OBJ = "mtllib house.mtl\nv 0 0 0\nv 4 0 0\nv 4 0 3\nv 0 3 0\nvt 0 0\nvt 1 0\nvt 1 1\nusemtl wall\n" \
       "f 1/1 2/2 3/3\nf 1/1 3/3 4/1\nf 1/1 4/2 2/3\nf 2/1 4/2 3/3\n"


@pytest.mark.parametrize("texture", ["Wood Floor.png", "textures/wood.png"])
def test_changed_obj_texture_is_a_new_source(cache_dir, tmp_path, texture):
    from PIL import Image

    (tmp_path / "house.obj").write_text(_OBJ)
    (tmp_path / "house.mtl").write_text(f"newmtl wall\nKd 1 1 1\nmap_Kd {texture}\n")
    (tmp_path / texture).parent.mkdir(exist_ok=True)

    def colour(rgb, size):
        Image.new("RGB", (size, size), rgb).save(tmp_path / texture)
        (s,) = load_scenes(tmp_path / "house.obj", num_samples=500, outer_surface=False, progress=False)
        return s.color.textures[0].reshape(-1, 3).mean(0)

    red, blue = colour((255, 0, 0), 8), colour((0, 0, 255), 16)
    assert red[0] > red[2] and blue[2] > blue[0]


def test_gltf_fingerprint_stamps_subfolders(tmp_path):
    (tmp_path / "scene.gltf").write_text("{}")
    (tmp_path / "textures").mkdir()
    (tmp_path / "textures" / "a.png").write_bytes(b"x")
    before = sources.file_fingerprint(tmp_path / "scene.gltf")
    (tmp_path / "textures" / "a.png").write_bytes(b"xy")
    assert sources.file_fingerprint(tmp_path / "scene.gltf") != before



def test_gltf_buffers_outside_its_folder_are_read_and_stamped(cache_dir, tmp_path):
    """A .gltf's buffers named by URI outside its folder (``../``) are read, and a change to them is a new source
    (the folder stamp does not see them)."""
    import json

    (tmp_path / "scene").mkdir()
    (tmp_path / "buffers").mkdir()

    def export(extents):
        files = trimesh.creation.box(extents=extents).export(file_type="gltf")
        tree = json.loads(files.pop("model.gltf"))
        for buf in tree["buffers"]:
            (tmp_path / "buffers" / buf["uri"]).write_bytes(files[buf["uri"]])
            buf["uri"] = "../buffers/" + buf["uri"]
        gltf = tmp_path / "scene" / "box.gltf"
        if not gltf.exists():  # written once: the second box changes only the buffers
            gltf.write_text(json.dumps(tree))
        (s,) = load_scenes(tmp_path / "scene" / "box.gltf", fit=None, num_samples=500, outer_surface=False,
                           progress=False)
        return np.ptp(s.vertices, axis=0)

    np.testing.assert_allclose(export((4, 3, 2)), [4, 2, 3], rtol=1e-6)  # glTF is y-up: (x, y, z) -> (x, -z, y)
    np.testing.assert_allclose(export((6, 3, 2)), [6, 2, 3], rtol=1e-6)


def test_a_folder_of_objs_is_walked_once(cache_dir, tmp_path, monkeypatch):
    """Loading a folder of N OBJs walks its tree once (each OBJ walked it: O(N^2) for a large folder)."""
    folder = tmp_path / "objs"
    folder.mkdir()
    (folder / "house.mtl").write_text("newmtl wall\nKd 1 1 1\n")
    for i in range(4):
        (folder / f"h{i}.obj").write_text(_OBJ)
    walk, tops = sources.os.walk, []
    monkeypatch.setattr(sources.os, "walk", lambda top, *a, **k: (tops.append(Path(top)), walk(top, *a, **k))[1])
    assert len(load_scenes(folder, num_samples=500, outer_surface=False, progress=False)) == 4
    assert tops.count(folder) == 1


@pytest.mark.parametrize("where", ["absolute", "relative"])
def test_an_mtl_texture_outside_the_folder_is_stamped(tmp_path, where):
    """An MTL naming its texture by an absolute path (or ../) names a file outside the folder stamp: it is stamped
    too (trimesh 4 reads such textures; trimesh 5 refuses paths outside the OBJ's folder)."""
    tex = tmp_path / "common textures" / "wood.png"
    tex.parent.mkdir()
    tex.write_bytes(b"x")
    (tmp_path / "obj").mkdir()
    (tmp_path / "obj" / "house.obj").write_text(_OBJ)
    name = tex if where == "absolute" else "../common textures/wood.png"
    (tmp_path / "obj" / "house.mtl").write_text(f"newmtl wall\nKd 1 1 1\nmap_Kd {name}\n")
    before = sources.file_fingerprint(tmp_path / "obj" / "house.obj")
    tex.write_bytes(b"xy")
    assert sources.file_fingerprint(tmp_path / "obj" / "house.obj") != before


def test_an_mtl_in_a_subfolder_names_its_images_from_the_objs_folder(tmp_path):
    """trimesh finds an MTL's images from the OBJ's folder, wherever the MTL lies, and splits its lines on any
    whitespace: the stamp records that file (a tab-separated map_Kd of an MTL in a subfolder here)."""
    (tmp_path / "mtl").mkdir()
    (tmp_path / "house.obj").write_text(_OBJ.replace("mtllib house.mtl", "mtllib mtl/house.mtl"))
    (tmp_path / "mtl" / "house.mtl").write_text("newmtl wall\nKd 1 1 1\nmap_Kd\twood.png\n")
    (tmp_path / "wood.png").write_bytes(b"xyz")
    stamp = sources._mtl_stamp(tmp_path / "house.obj")
    assert stamp[0][0] == "mtl/house.mtl" and stamp[0][1] is not None
    assert stamp[1] == ["wood.png", 3, (tmp_path / "wood.png").stat().st_mtime_ns]


def test_a_copy_with_the_same_bytes_keeps_its_own_path_and_layout(cache_dir, tmp_path):
    """Two files with the same bytes share a cached scene, but each scene's meta has its own path and dataset
    layout (a Houses3K name here), not the file's that was cached first."""
    for rel in ("a/box.obj", "cp/BAT1_SETA_HOUSE7.obj"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(_OBJ)
    (first,) = load_scenes(tmp_path / "a" / "box.obj", num_samples=500, outer_surface=False, progress=False)
    (copy,) = load_scenes(tmp_path / "cp" / "BAT1_SETA_HOUSE7.obj", num_samples=500, outer_surface=False,
                          progress=False)
    assert first.meta["path"].endswith("box.obj") and "house" not in first.meta
    assert copy.meta["path"].endswith("BAT1_SETA_HOUSE7.obj") and copy.meta["house"] == 7


def test_a_cache_inside_the_mesh_folder_leaves_its_fingerprint_alone(cache_dir, tmp_path):
    """The cache folder (here inside the OBJ's folder tree) is not stamped: writing a scene into it must not make
    the OBJ a new source."""
    (tmp_path / "house.obj").write_text(_OBJ)
    before = sources.file_fingerprint(tmp_path / "house.obj")
    load_scenes(tmp_path / "house.obj", num_samples=500, outer_surface=False, progress=False)
    assert any(cache_dir.rglob("*")) and sources.file_fingerprint(tmp_path / "house.obj") == before


def test_a_files_raw_size_is_in_metres_fitted_or_not(tmp_path):
    """``meta["raw_size"]`` (``scenes info``' raw column, in metres) of a USD in centimetres is its size in metres
    whether the scene is fitted or not (fitted, it used to be in the file's units)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "cube.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    box = trimesh.creation.box(extents=(100.0, 200.0, 300.0))
    mesh = UsdGeom.Mesh.Define(stage, "/cube")
    mesh.CreatePointsAttr([tuple(map(float, p)) for p in box.vertices])
    mesh.CreateFaceVertexCountsAttr([3] * len(box.faces))
    mesh.CreateFaceVertexIndicesAttr([int(i) for i in box.faces.ravel()])
    stage.GetRootLayer().Save()
    for fit in ((15.0, 15.0, 8.0), None):  # the default fit box, and none
        built = sources.build_file(tmp_path / "cube.usda", fit, "auto", outer_surface=False)
        np.testing.assert_allclose(built.meta["raw_size"], [1.0, 2.0, 3.0], atol=1e-5)
