"""``python -m gennbv_warp.evaluate``: distinct labels and JSON files, --out checked before anything is loaded, the
accuracy step on the progress bar, greedy_orbit in the checkpoint's frame, one-line warnings, integer view ticks."""

import json
import os
import re
import shutil
import subprocess
import sys

import pytest
import trimesh

from gennbv_warp import evaluate
from gennbv_warp.cli import UsageError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(ROOT, "checkpoints", "nbv_houses.pt")
SMALL = ["--views", "2", "--greedy_candidates", "4", "--num_scenes", "1"]


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    box = trimesh.creation.box(extents=(6, 6, 5))
    box.apply_translation((0, 0, 2.5))
    box.export(d / "block.obj")
    tower = trimesh.creation.cylinder(radius=3.0, height=6.0, sections=24)
    tower.apply_translation((0, 0, 3.0))
    tower.export(d / "tower.obj")
    return str(d)


pytestmark = pytest.mark.usefixtures("shared_scene_cache")


def test_labels_of_two_runs_model_files_and_of_repeated_names_are_distinct():
    a, b = "logs/x/runA/model_100.pt", "logs/x/runB/model_100.pt"
    assert evaluate.policy_label("learned", a) == "learned (runA/model_100.pt)"
    assert evaluate.policy_label("learned", "ckpts/nbv_houses.pt") == "learned (nbv_houses.pt)"
    assert evaluate.policy_label("greedy_orbit", None, SHIPPED) == "greedy_orbit (frame of nbv_houses.pt)"
    assert evaluate.distinct(["random", "random", "orbit", "random"]) == ["random", "random #2", "orbit", "random #3"]
    assert evaluate.json_names(["random"], [a, b, "c/random.pt"]) == [
        "random.json", "runA_model_100.json", "runB_model_100.json", "c_random.json"]


def test_two_runs_with_one_model_name_get_two_rows_two_jsons_and_two_lines(mesh_dir, tmp_path, capsys, monkeypatch):
    runs = [tmp_path / "runA", tmp_path / "runB"]
    for run in runs:
        run.mkdir()
        shutil.copy(SHIPPED, run / "model_100.pt")
    drawn = {}
    monkeypatch.setattr(evaluate, "plot_curves", lambda curves, *a, **k: drawn.update(curves))
    out = tmp_path / "ev"
    evaluate.main(["--policies", "--checkpoint", *map(str, runs), "--scenes", mesh_dir, *SMALL, "--out", str(out)])
    text = capsys.readouterr().out
    assert "learned (runA/model_100.pt)" in text and "learned (runB/model_100.pt)" in text
    assert sorted(os.listdir(out)) == ["runA_model_100.json", "runB_model_100.json"]
    assert list(drawn) == ["learned (runA/model_100.pt)", "learned (runB/model_100.pt)"]


@pytest.mark.parametrize("bad, reason", [("file", "is a file, not a folder"),
                                         ("file/sub", "{tmp}/file is a file, not a folder")])
def test_out_that_cannot_be_a_folder_is_refused_before_anything_is_loaded(tmp_path, bad, reason):
    (tmp_path / "file").write_text("x")
    out = str(tmp_path / bad)
    proc = subprocess.run([sys.executable, "-m", "gennbv_warp.evaluate", "--policies", "random", "--scenes",
                           "no_such_split", "--checkpoint", "no_such.pt", "--out", out],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"python -m gennbv_warp.evaluate: error: --out {out}: "
                                   + reason.format(tmp=tmp_path))


def test_repeated_policies_are_refused(tmp_path):
    with pytest.raises(UsageError, match="^--policies random orbit random: random given twice"):
        evaluate.main(["--policies", "random", "orbit", "random", "--scenes", "no_such_split",
                       "--out", str(tmp_path / "ev")])


def test_the_bar_says_when_the_accuracy_is_computed(mesh_dir, capsys):
    from gennbv_warp.policies import make_policy
    from gennbv_warp.scenes import load_scenes

    env = evaluate.build_eval_task(load_scenes(mesh_dir), views=2)
    r = evaluate.evaluate(env, make_policy("random", seed=0), progress=True)
    shown = re.split(r"[\r\n]", capsys.readouterr().err)
    accuracy = [s for s in shown if s.startswith("accuracy of 2 envs")]  # a bar of its own, counting envs, with ETA
    assert any(re.search(r"\| 2/2 \[\d\d:\d\d<\d\d:\d\d, .*env/s\]", s) for s in accuracy), shown
    assert r.accuracy_cm.shape == (2,)


def test_out_where_no_file_can_be_made_is_refused_before_anything_is_loaded():
    with pytest.raises(UsageError, match="^--out /proc/evout: cannot write in /proc"):
        evaluate.main(["--policies", "random", "--scenes", "no_such_split", "--out", "/proc/evout"])


def test_checkpoint_without_a_value_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_:
        evaluate.main(["--policies", "random", "--scenes", "no_such_split", "--checkpoint", "--out", "ev"])
    assert exit_.value.code == 2 and "--checkpoint: expected at least one argument" in capsys.readouterr().err


def test_greedy_orbit_beside_a_checkpoint_moves_in_its_frame(mesh_dir, tmp_path, capsys):
    out = tmp_path / "ev"
    results = evaluate.main(["--policies", "greedy_orbit", "--checkpoint", SHIPPED, "--scenes", mesh_dir, *SMALL,
                             "--out", str(out)])
    text = capsys.readouterr().out
    assert f"greedy_orbit moves in the action frame of {SHIPPED}" in text
    assert "greedy_orbit (frame of nbv_houses.pt)" in text
    with open(out / "greedy_orbit.json") as f:
        assert json.load(f)["frame_of"] == SHIPPED
    default = evaluate.main(["--policies", "greedy_orbit", "--scenes", mesh_dir, *SMALL, "--out", str(tmp_path / "d")])
    assert "frame_of" not in default[0].extra
    assert "greedy_orbit moves in the default orbit frame" in capsys.readouterr().out
    assert results[0].scan_curves.tolist() != default[0].scan_curves.tolist()  # 90° arc steps, not 45° straight


def test_evaluate_prints_the_projects_warnings_in_one_line(mesh_dir, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "gennbv_warp.evaluate", "--policies", "info_gain", "--scenes",
                           mesh_dir, "--views", "1", "--greedy_candidates", "4", "--out", str(tmp_path / "ev")],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    held = [line for line in proc.stderr.splitlines() if "cannot hold" in line]
    assert len(held) == 1 and held[0].startswith("warning: info_gain: the pose box cannot hold"), proc.stderr
    assert "UserWarning" not in proc.stderr


def test_the_plot_ticks_whole_views(tmp_path, monkeypatch):
    import matplotlib.figure

    ticks = []
    save = matplotlib.figure.Figure.savefig

    def spy(fig, *a, **k):
        ticks.extend(t for ax in fig.axes for t in ax.get_xticks() if 1 <= t <= 3)
        return save(fig, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    evaluate.plot_curves({"a": [0.1, 0.2, 0.3]}, str(tmp_path / "c.png"))
    assert ticks and all(float(t).is_integer() for t in ticks), ticks


def test_blank_evaluates_the_checkpoint_without_those_inputs(mesh_dir, tmp_path, capsys):
    out = tmp_path / "ev"
    results = evaluate.main(["--policies", "--checkpoint", SHIPPED, "--blank", "grid", "frames", "--scenes", mesh_dir,
                             *SMALL, "--out", str(out)])
    assert results[0].policy == "learned, grid and frames blanked"
    with open(out / "nbv_houses_blank-grid-frames.json") as f:
        assert json.load(f)["policy"] == "learned, grid and frames blanked"
    assert "learned, grid and frames blanked (nbv_houses.pt)" in capsys.readouterr().out
    with pytest.raises(UsageError, match="^--blank grid: blanks the inputs of a learned policy; give --checkpoint$"):
        evaluate.main(["--policies", "random", "--blank", "grid", "--scenes", mesh_dir, "--out", str(out)])
