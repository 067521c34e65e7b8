"""0 A.D. splits on a small fake public.zip written here: the selection rule, the splits, the scenes, the errors."""

import hashlib
import os
import sys
import zipfile

import numpy as np
import pytest
import trimesh

from gennbv_warp.cli import run_cli
from gennbv_warp.scenes import SceneError, load_scenes
from gennbv_warp.scenes import zeroad
from gennbv_warp.scenes.zeroad import above_ground, select, split_names, split_of

from test_scenes_pmd import write_pmd

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import play  # noqa: E402


def game_bytes(mesh: trimesh.Trimesh, invert=()) -> bytes:
    """A z-up mesh as 0 A.D.'s converter writes it (y and z swapped, the winding kept; one vertex per corner with
    the face normal); faces in ``invert`` are written wound the other way with the same normal."""
    tri = np.asarray(mesh.vertices)[mesh.faces].copy()
    normal = np.repeat(mesh.face_normals, 3, axis=0)
    tri[list(invert)] = tri[list(invert)][:, ::-1]
    pos = tri.reshape(-1, 3)[:, [0, 2, 1]]
    faces = np.arange(len(pos)).reshape(-1, 3)
    return write_pmd(pos, normal[:, [0, 2, 1]], np.zeros((len(pos), 1, 2)), faces)


def block(extents, center=(0, 0, 0), subdivide=3) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    for _ in range(subdivide):
        m = m.subdivide()
    m.apply_translation(center)
    return m


def house(k: int) -> trimesh.Trimesh:
    """A 10 x 12 m block from 3 m under the ground to 8 + k / 10 m above it (768 triangles)."""
    h = 8.0 + k / 10
    return block((10.0, 12.0, h + 3.0), (0.0, 0.0, (h - 3.0) / 2))


def names_in_each_split(per_split=2):
    out, k = {"train": [], "val": [], "test": []}, 0
    while min(map(len, out.values())) < per_split:
        name = f"tst_house_{k:02d}"
        if len(out[split_of(name)]) < per_split:
            out[split_of(name)].append(name)
        k += 1
    return out


def far_blocks():
    return trimesh.util.concatenate([block((8, 8, 8), (x, 0, 4)) for x in (-15, 0, 15)])


@pytest.fixture(scope="module")
def written_zip(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("zeroad")
    houses = names_in_each_split()
    meshes = {n: house(i) for i, n in enumerate(sum(houses.values(), []))}
    meshes.update({
        "tst_house_props": house(0),                          # a prop
        "found_4x4": house(0),                                # a foundation
        "tst_ship_trireme": house(0),                         # a ship
        "tst_wall_long": house(0),                            # a wall piece
        "tst_rock": house(0),                                 # no building word
        "campaigns/tst_house": house(0),                      # a campaign settlement
        "tst_tower_thin": block((2, 2, 8), (0, 0, 4)),        # footprint below 6
        "tst_market_flat": block((30, 30, 3), (0, 0, 1.5)),   # height / footprint 0.1
        "tst_barracks_apart": far_blocks(),                   # three blocks apart: the main cluster is a third
        "tst_temple_few": block((10, 10, 8), (0, 0, 4), subdivide=0),  # 12 triangles
        "tst_gate_buried": block((10, 10, 5), (0, 0, -3)),    # nothing above ground
        "tst_house_zz_copy": house(0),                        # the same geometry as the first house
    })
    path = tmp_path / "public.zip"
    with zipfile.ZipFile(path, "w") as zf:
        for name, mesh in meshes.items():
            zf.writestr(f"{zeroad.MESH_DIR}{name}.dae.cached.pmd", game_bytes(mesh))
        zf.writestr(f"{zeroad.MESH_DIR}readme.txt", "not a mesh")
        zf.writestr("art/meshes/props/tst_house_b.pmd", game_bytes(house(0)))  # outside the building folder
    return path, houses


@pytest.fixture()
def fake_zip(written_zip, monkeypatch):
    """The fake zip through $GENNBV_ZEROAD_ZIP, with a scene cache of its own (shared by this module's tests)."""
    monkeypatch.setenv("GENNBV_CACHE", str(written_zip[0].parent / "cache"))
    monkeypatch.setenv(zeroad.ZIP_ENV, str(written_zip[0]))
    return written_zip


def test_selection_rule_keeps_the_houses_and_says_why_it_drops_the_rest(fake_zip):
    path, houses = fake_zip
    sel = select(path)
    assert set(sel.kept) == set(sum(houses.values(), []))
    assert list(sel.kept) == sorted(sel.kept)
    want = {
        "tst_house_props": "name: prop or decoration (props)",
        "found_4x4": "name: construction state (found)",
        "tst_ship_trireme": "name: ship (ship)",
        "tst_wall_long": "name: wall piece (long)",
        "tst_rock": "name: no building word",
        "campaigns/tst_house": "name: campaign settlement",
        "tst_tower_thin": "geometry: footprint out of range (2.0 not in [6.0, 60.0])",
        "tst_market_flat": "geometry: flat or slender (height / footprint 0.10 not in [0.2, 3.5])",
        "tst_temple_few": "geometry: too few triangles (10 < 200)",  # the 2 at the bottom lie on the ground
        "tst_gate_buried": "geometry: too few triangles (0 < 200)",
        "tst_house_zz_copy": f"duplicate (of {sum(houses.values(), [])[0]})",  # house(0)
    }
    for name, why in want.items():
        assert sel.dropped[name] == why, name
    assert sel.dropped["tst_barracks_apart"].startswith("geometry: floating parts (main cluster 3")
    assert sel.facts["tst_barracks_apart"]["main_cluster"] == pytest.approx(1 / 3, abs=0.01)  # area samples
    assert sel.reasons()["geometry: too few triangles"] == 2
    assert sel.facts["tst_house_00"]["size"] == pytest.approx([10.0, 12.0, 8.0], abs=1e-4)
    assert sel.facts["tst_house_00"]["main_cluster"] == 1.0


def test_selection_is_remembered_in_the_cache(fake_zip, monkeypatch):
    path, _ = fake_zip
    first = select(path)

    def fail(*_):
        raise AssertionError("meshes read again")

    monkeypatch.setattr(zeroad, "above_ground", fail)
    again = select(path)
    assert again.kept == first.kept and again.dropped == first.dropped


def test_splits_are_disjoint_stable_and_by_name_hash(fake_zip):
    path, houses = fake_zip
    parts = {p: split_names(f"zeroad-{p}", path) for p in ("train", "val", "test")}
    assert parts == {p: sorted(n) for p, n in houses.items()}
    for name in ("hele_house_a", "kart_house_01", "x"):  # hand-computed: sha1's first 8 bytes as a fraction
        u = int.from_bytes(hashlib.sha1(name.encode()).digest()[:8], "big") / 2 ** 64
        assert split_of(name) == ("train" if u < 0.7 else "val" if u < 0.8 else "test")
    counts = np.unique([split_of(f"b{i}") for i in range(20_000)], return_counts=True)
    frac = dict(zip(counts[0], counts[1] / 20_000))
    assert frac["train"] == pytest.approx(0.7, abs=0.015) and frac["test"] == pytest.approx(0.2, abs=0.015)
    with pytest.raises(KeyError, match="zeroad-train"):
        split_names("zeroad-dev", path)


def test_load_scenes_fits_the_part_above_ground_and_caches_it(fake_zip, monkeypatch):
    path, houses = fake_zip
    scenes = load_scenes("zeroad-test", num_samples=2000, workers=1, progress=False)
    assert [s.name for s in scenes] == [f"zeroad/{n}" for n in sorted(houses["test"])]
    s = scenes[0]
    k = sum(houses.values(), []).index(sorted(houses["test"])[0])
    height = 8.0 + k / 10
    scale = min(15 / 10, 15 / 12, 8 / height)
    np.testing.assert_allclose(s.bounds, [[-5 * scale, -6 * scale, 0], [5 * scale, 6 * scale, height * scale]],
                               atol=1e-4)
    assert s.meta["scale"] == pytest.approx(scale)
    assert s.meta["raw_size"] == pytest.approx([10.0, 12.0, height], abs=1e-4)
    assert s.meta["file_triangles"] == 768 and s.meta["underground_faces"] > 0 and s.meta["cut_faces"] > 0
    assert s.meta["flipped_faces"] == 0 and s.source == f"{path}:{zeroad.MESH_DIR}{s.meta['mesh']}.dae.cached.pmd"
    # ground truth: on the walls and the roof, none on the ground plane
    assert s.surface_points[:, 2].min() > 0 and s.surface_points[:, 2].max() == pytest.approx(height * scale, abs=1e-4)
    assert len(load_scenes("zeroad-train", count=99, num_samples=2000, workers=1, progress=False)) == 2  # all
    monkeypatch.setattr(zeroad, "build_building", lambda *a: (_ for _ in ()).throw(AssertionError("rebuilt")))
    again = load_scenes("zeroad-test", num_samples=2000, workers=1, progress=False)
    np.testing.assert_array_equal(again[0].surface_points, s.surface_points)
    assert [x.name for x in load_scenes("zeroad-test", count=1, num_samples=2000, progress=False)] == [s.name]


def test_above_ground_cuts_at_the_ground_and_turns_inward_faces(fake_zip):
    mesh = house(0)
    inward = np.flatnonzero(mesh.face_normals[:, 0] > 0.5)[:40]
    cut, report = above_ground(game_bytes(mesh, invert=inward), "x.pmd")
    assert report["flipped_faces"] == 40 and report["file_triangles"] == 768
    assert cut.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    # the box above the ground, open at the bottom: the roof and four walls 8 m high
    assert cut.area == pytest.approx(10 * 12 + 2 * (10 + 12) * 8, rel=1e-6)
    outward = np.einsum("ij,ij->i", cut.face_normals, cut.triangles_center - [0, 0, 4])
    assert (outward > 0).all()


def test_a_missing_zip_says_what_to_install(tmp_path, monkeypatch, capsys):
    missing = tmp_path / "nowhere" / "public.zip"
    monkeypatch.setenv(zeroad.ZIP_ENV, str(missing))
    with pytest.raises(SceneError, match=rf"^{missing}: 0 A.D.'s public.zip not found.*apt-get install 0ad-data"):
        load_scenes("zeroad-test")
    assert zeroad.main([]) == 2
    assert "0ad-data" in capsys.readouterr().err
    # play.py: one line and exit code 2, no traceback
    assert run_cli(play.main, "play.py", ["--policy", "random", "--scenes", "zeroad-test"]) == 2
    assert "apt-get install 0ad-data" in capsys.readouterr().err
    not_a_zip = tmp_path / "public.zip"
    not_a_zip.write_text("hello")
    with pytest.raises(SceneError, match="could not be read as a zip"):
        select(not_a_zip)


def test_a_zip_without_buildings_of_the_split_says_so(tmp_path, monkeypatch, capsys):
    """A public.zip whose meshes the selection rule drops (here a prop and an unreadable file) names the split and
    the zip in one line, where the task used to say only that it needs a scene."""
    path = tmp_path / "public.zip"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(f"{zeroad.MESH_DIR}tst_house_props.pmd", game_bytes(house(0)))
        zf.writestr(f"{zeroad.MESH_DIR}tst_house_broken.pmd", b"PSMD not a mesh")
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv(zeroad.ZIP_ENV, str(path))
    with pytest.raises(SceneError, match=rf"^zeroad-test: {path} holds no building of this split"):
        load_scenes("zeroad-test")
    assert run_cli(play.main, "play.py", ["--policy", "random", "--scenes", "zeroad-test"]) == 2
    assert "holds no building of this split" in capsys.readouterr().err


def test_cli_prints_the_counts(fake_zip, capsys):
    assert zeroad.main(["--list"]) == 0
    out = capsys.readouterr().out
    assert "18 meshes under art/meshes/structural/: 6 kept, 12 dropped" in out
    assert "zeroad-test: 2 buildings" in out and "tst_rock: name: no building word" in out
