"""``python -m gennbv_warp.scenes {preview,export,info}`` (run in-process through ``main``)."""

import json
import subprocess
import sys

import matplotlib.image as mpimg
import numpy as np
import pytest
import trimesh

from gennbv_warp.scenes import load_mesh, load_scenes
from gennbv_warp.scenes.__main__ import main


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))


def test_preview_writes_a_contact_sheet(tmp_path, capsys):
    out = tmp_path / "sheet.png"
    assert main(["preview", "--split", "houses-test", "--num", "4", "--samples", "2000", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    img = mpimg.imread(out)
    assert img.shape[0] > 300 and img.shape[1] > 300
    grey = img[..., :3].mean(-1)
    assert (grey < 0.5).mean() > 0.02  # shaded buildings drawn, not an empty white sheet
    # tiles in a 2 x 2 grid: every quadrant has drawn pixels
    h, w = grey.shape
    for qi in range(2):
        for qj in range(2):
            assert (grey[qi * h // 2:(qi + 1) * h // 2, qj * w // 2:(qj + 1) * w // 2] < 0.9).mean() > 0.01


def test_preview_of_a_folder(tmp_path):
    folder = tmp_path / "meshes"
    assert main(["export", "shapes-test", "-n", "2", "--samples", "1000", "-o", str(folder), "-f", "ply"]) == 0
    out = tmp_path / "f.png"
    assert main(["preview", str(folder), "--samples", "1000", "-o", str(out)]) == 0
    assert out.stat().st_size > 1000


def test_export_formats(tmp_path):
    for fmt in ("obj", "usda"):
        folder = tmp_path / fmt
        assert main(["export", "--split", "houses-test", "-n", "2", "--samples", "1000", "-o", str(folder),
                     "-f", fmt]) == 0
        files = sorted(folder.iterdir())
        assert [f.name for f in files] == [f"houses-test_00000{i}.{fmt}" for i in range(2)]
        scenes = load_scenes("houses-test", count=2, num_samples=1000, progress=False)
        mesh, _ = load_mesh(files[1])
        assert len(mesh.faces) == scenes[1].num_triangles


def test_export_keeps_scenes_whose_names_clash_once_slashes_become_underscores(tmp_path, capsys):
    src = tmp_path / "src"
    (src / "sub").mkdir(parents=True)
    trimesh.creation.box(extents=(4, 3, 2)).export(src / "sub" / "house.obj")
    trimesh.creation.box(extents=(2, 2, 6)).export(src / "sub_house.obj")
    out = tmp_path / "out"
    assert main(["export", str(src), "--samples", "500", "-o", str(out), "-f", "ply"]) == 0
    assert "wrote 2 .ply files" in capsys.readouterr().out
    files = sorted(f.name for f in out.iterdir())
    assert files == ["sub_house.ply", "sub_house_2.ply"]
    heights = sorted(round(float(np.ptp(load_mesh(out / f, fit=None)[0].vertices[:, 2])), 3) for f in files)
    assert len(set(heights)) == 2  # both scenes written, neither overwrote the other


def test_info_table_and_json(capsys):
    assert main(["info", "houses-test", "-n", "3", "--samples", "1500", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    scenes = load_scenes("houses-test", count=3, num_samples=1500, progress=False)
    assert [r["name"] for r in rows] == [s.name for s in scenes]
    for r, s in zip(rows, scenes):
        assert r["triangles"] == s.num_triangles and r["samples"] == 1500
        assert r["fine_voxels"] == len(s.fine_voxels)
        np.testing.assert_allclose(r["size_m"], np.ptp(s.vertices, axis=0), atol=0.01)
        assert max(np.array(r["size_m"]) / [15, 15, 8]) == pytest.approx(1.0, abs=1e-3)
        assert all(6 - 1e-3 <= e <= 18 + 1e-3 for e in r["raw_size_m"][:2]) and 4 - 1e-3 <= r["raw_size_m"][2] <= 14.001
    assert main(["info", "houses-test", "-n", "2", "--samples", "1500"]) == 0
    text = capsys.readouterr().out
    assert "houses-test/000001" in text and "2 scenes:" in text


def test_errors_exit_2(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing")]) == 2
    assert "not a split name" in capsys.readouterr().err
    assert main(["info", "houses-test", "--fine-voxel", "0.5"]) == 2


def test_module_entry_point():
    r = subprocess.run([sys.executable, "-m", "gennbv_warp.scenes", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "preview" in r.stdout and "export" in r.stdout and "info" in r.stdout


def test_export_and_info_default_to_the_whole_split(tmp_path, capsys):
    folder = tmp_path / "all"
    assert main(["export", "shapes-test", "--samples", "500", "-o", str(folder)]) == 0
    assert len(list(folder.glob("*.obj"))) == 20  # shapes-test has 20 scenes
    assert "wrote 20 .obj files" in capsys.readouterr().out
    assert main(["info", "shapes-test", "--samples", "500", "--json"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 20
    assert main(["preview", "shapes-test", "--samples", "500", "-o", str(tmp_path / "p.png")]) == 0
    assert "(16 scenes)" in capsys.readouterr().out  # a sheet: 16 tiles unless --num


def test_preview_prints_the_file_it_writes(tmp_path, capsys):
    """A name without a suffix gets .png and an existing folder gets scenes.png inside it; the line says which."""
    base = ["preview", "houses-test", "-n", "1", "--samples", "500"]
    assert main([*base, "--out", str(tmp_path / "new" / "p")]) == 0
    assert f"wrote {tmp_path / 'new' / 'p.png'} " in capsys.readouterr().out
    assert (tmp_path / "new" / "p.png").stat().st_size > 1000 and not (tmp_path / "new" / "p").exists()
    assert main([*base, "--out", str(tmp_path / "new")]) == 0
    assert f"wrote {tmp_path / 'new' / 'scenes.png'} " in capsys.readouterr().out
    assert (tmp_path / "new" / "scenes.png").is_file() and not (tmp_path / "new.png").exists()


@pytest.mark.parametrize("args, message", [
    (["preview", "--out", "{tmp}/p.txt"], "--out {tmp}/p.txt: '.txt' is not an image format matplotlib can write"),
    (["preview", "--out", "{tmp}/file/p.png"], "{tmp}/file is a file, not a folder"),
    (["preview", "--cols", "-1"], "--cols -1: must be >= 1"),
    (["preview", "--cols", "0"], "--cols 0: must be >= 1"),
    (["export", "--out", "{tmp}/file"], "--out {tmp}/file: it is a file, not a folder"),
    (["export", "--out", "{tmp}/file/sub"], "--out {tmp}/file/sub: {tmp}/file is a file, not a folder"),
    (["info", "--grid-res", "0"], "--grid-res 0: must be >= 1"),
    (["info", "--grid-res", "-3"], "--grid-res -3: must be >= 1"),
    (["info", "--grid-box", "0", "0", "0"], "--grid-box 0 0 0: each extent must be a positive number of metres"),
    (["info", "--grid-box", "20", "20", "-1"], "--grid-box 20 20 -1: each extent must be a positive"),
])
def test_bad_outputs_and_numbers_are_refused_before_any_scene_is_loaded(args, message, tmp_path, capsys,
                                                                        monkeypatch):
    def no_loading(*a, **k):
        raise AssertionError("scenes loaded before the arguments were checked")

    monkeypatch.setattr("gennbv_warp.scenes.__main__.load_scenes", no_loading)
    (tmp_path / "file").write_text("not a folder")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args]
    assert main([argv[0], "houses-test", "-n", "1", *argv[1:]]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("python -m gennbv_warp.scenes: error: ") and message.replace("{tmp}", str(tmp_path)) in err
    assert (tmp_path / "file").read_text() == "not a folder" and sorted(p.name for p in tmp_path.iterdir()) == ["file"]
