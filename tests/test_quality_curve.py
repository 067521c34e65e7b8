"""python -m gennbv_warp.quality_curve on a tiny CPU run: every snapshot scored as play.py scores it, placed by the
wall-clock time and env-steps its checkpoint records, the best one scored once on a test split."""

import json
import os
import sys

import pytest

from gennbv_warp import quality_curve
from gennbv_warp.checkpoint import CheckpointError
from gennbv_warp.cli import UsageError
from gennbv_warp.scenes import SceneError

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import play  # noqa: E402
import train  # noqa: E402
from tests.test_train import TINY  # noqa: E402

VAL = ["--scenes", "houses-val", "--num_scenes", "2", "--views", "3"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("logs"))
    return train.main([*TINY, "--max_iterations", "3", "--set", "save_interval=1", "--log_root", root])


def test_rows_match_play_and_the_recorded_progress(run, tmp_path):
    out = str(tmp_path / "q")
    report = quality_curve.main([run, *VAL, "--test", "houses-test", "--out", out])
    rows = report["rows"]
    assert [r["iterations"] for r in rows] == [1, 2, 3]
    assert [r["env_steps"] for r in rows] == [n * 4 * 4 for n in (1, 2, 3)]  # iterations x steps x envs
    minutes = [r["minutes"] for r in rows]
    assert 0 < minutes[0] < minutes[1] < minutes[2]
    for r in rows:  # the same numbers as play.py's evaluation of that checkpoint
        played = play.main(["--checkpoint", r["checkpoint"], *VAL, "--no_progress"])["mean"]
        assert r["scan_auc"] == pytest.approx(played["scan_auc"]) and r["auc"] == pytest.approx(played["auc"])
    best = max(rows, key=lambda r: r["scan_auc"])
    assert report["picked"] == best["checkpoint"]
    tested = play.main(["--checkpoint", best["checkpoint"], "--scenes", "houses-test", "--views", "3",
                        "--no_progress"])["mean"]
    assert [t["scenes"] for t in report["test"]] == ["houses-test"]
    assert report["test"][0]["scan_auc"] == pytest.approx(tested["scan_auc"])
    # how the run trained (TINY's settings), and where it was scored
    assert report["trained"] == {"task": "nbv_houses", "num_envs": 4, "scenes": "houses-train", "actions_mode": "orbit",
                                 "gamma": 0.95, "num_steps_per_env": 4, "num_learning_epochs": 2,
                                 "num_mini_batches": 2}
    assert report["scored_on"] == "cpu"
    with open(os.path.join(out, "quality.json")) as f:
        assert json.load(f)["picked"] == best["checkpoint"]
    assert os.path.getsize(os.path.join(out, "quality.png")) > 10_000


def test_a_validation_mixture_picks_by_the_weighted_mean(run, tmp_path):
    """--scenes a:w,b:w scores every snapshot on each split (as play.py does) and picks by the weighted mean of the
    scanned Mean AUC; without weights the splits weigh the same; --test a,b scores the pick once on each."""
    mix = ["--num_scenes", "2", "--views", "3", "--from_iteration", "2"]
    report = quality_curve.main([run, "--scenes", "houses-val:3,structures-val:1", *mix, "--test",
                                 "houses-test,structures-test", "--out", str(tmp_path / "m")])
    assert report["weights"] == {"houses-val": 0.75, "structures-val": 0.25}
    rows = report["rows"]
    assert [r["iterations"] for r in rows] == [2, 3]
    for r in rows:
        for split in ("houses-val", "structures-val"):
            played = play.main(["--checkpoint", r["checkpoint"], "--scenes", split, "--num_scenes", "2", "--views",
                                "3", "--no_progress"])["mean"]
            assert r["splits"][split]["scan_auc"] == pytest.approx(played["scan_auc"])
        for k in ("scan_auc", "final_coverage", "accuracy_cm"):
            assert r[k] == pytest.approx(0.75 * r["splits"]["houses-val"][k] + 0.25 * r["splits"]["structures-val"][k])
    assert report["picked"] == max(rows, key=lambda r: r["scan_auc"])["checkpoint"]
    assert [t["scenes"] for t in report["test"]] == ["houses-test", "structures-test"]
    assert "structures-val (scan)" in quality_curve.format_report(report)
    assert quality_curve.validation_mixture("houses-val,structures-val") == [("houses-val", 0.5),
                                                                            ("structures-val", 0.5)]
    with pytest.raises(UsageError, match="--from_iteration 9: no snapshot"):
        quality_curve.main([run, *VAL, "--from_iteration", "9"])
    with pytest.raises(SceneError, match="'houses-tset' is not a split name"):  # before any snapshot is scored
        quality_curve.main([run, *VAL, "--test", "houses-test,houses-tset"])


def test_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no such run folder"):
        quality_curve.run_snapshots(str(tmp_path / "missing"))
    with pytest.raises(CheckpointError, match="no model_<it>.pt"):
        quality_curve.run_snapshots(str(tmp_path))


def test_compare_plots_several_runs_and_names_a_bad_item(run, tmp_path):
    first = quality_curve.main([run, *VAL, "--out", str(tmp_path / "a")])
    out = str(tmp_path / "cmp")
    done = quality_curve.main(["--compare", f"5x4={tmp_path}/a/quality.json", "--compare",
                               f"2x2={tmp_path}/a/quality.json", "--out", out])
    assert done["compare"] == os.path.join(out, "compare.png") and os.path.getsize(done["compare"]) > 10_000
    assert quality_curve.load_compared([f"x={tmp_path}/a/quality.json"])["x"]["rows"] == json.loads(
        json.dumps(first["rows"]))
    with pytest.raises(UsageError, match=r"--compare nolabel\.json: expected LABEL=PATH"):
        quality_curve.load_compared(["nolabel.json"])
    with pytest.raises(UsageError, match=r"--compare y=.*missing.json: cannot read it"):
        quality_curve.load_compared([f"y={tmp_path}/missing.json"])
    (tmp_path / "other.json").write_text('{"rows": []}')
    with pytest.raises(UsageError, match=r"--compare z=.*other.json: not a quality_curve quality.json"):
        quality_curve.load_compared([f"z={tmp_path}/other.json"])
    for argv in (["--compare", "x=a.json"], [run, "--compare", "x=a.json", "--out", out]):
        with pytest.raises(UsageError, match="--compare plots quality.json files"):
            quality_curve.main(argv)
    with pytest.raises(UsageError, match="give a RUN_DIR"):
        quality_curve.main([])


def test_a_bad_device_or_output_folder_is_refused_before_a_scene_is_loaded(run, tmp_path, monkeypatch):
    """--device this machine cannot run, and an --out that cannot be a folder (a file there), end in one line before
    any scene is loaded or snapshot scored (they used to fail after all the scoring, or as "not a readable
    checkpoint")."""
    import subprocess

    import torch

    def never(*args, **kwargs):
        raise AssertionError("scenes loaded or snapshots scored before the arguments were checked")

    monkeypatch.setattr("gennbv_warp.scenes.load_scenes", never)
    monkeypatch.setattr(quality_curve, "quality_rows", never)
    with pytest.raises(UsageError, match="--device foo: expected cuda"):
        quality_curve.main([run, *VAL, "--device", "foo"])
    if not torch.cuda.is_available():
        with pytest.raises(UsageError, match="--device cuda: CUDA is not available"):
            quality_curve.main([run, *VAL, "--device", "cuda"])
    taken = tmp_path / "taken"
    taken.write_text("not a folder")
    with pytest.raises(UsageError, match=f"{taken}: cannot be the output folder"):
        quality_curve.main([run, *VAL, "--out", str(taken)])
    (tmp_path / "q.json").write_text('{"rows": [], "scenes": "houses-val", "views": 3}')
    with pytest.raises(UsageError, match=f"{taken}: cannot be the output folder"):
        quality_curve.main(["--compare", f"x={tmp_path}/q.json", "--out", str(taken)])
    assert taken.read_text() == "not a folder"
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    done = subprocess.run([sys.executable, "-m", "gennbv_warp.quality_curve", run, *VAL, "--device", "foo"],
                          env=dict(os.environ, PYTHONPATH=repo), capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "python -m gennbv_warp.quality_curve: error: --device foo: expected cuda, cuda:<i> or cpu"], done.stderr
