"""Command-line mistakes of bench, bench_update, checkpoint, mission and scenes: one line naming the input and the
reason, exit code 2, before the expensive work (and Ctrl-C as one line, exit code 130)."""

from __future__ import annotations

import os
import runpy
import sys
import warnings

import pytest
import torch

from gennbv_warp.checkpoint import CheckpointError, checkpoint_infos, load_checkpoint
from gennbv_warp.cli import run_cli

CKPT = "checkpoints/nbv_houses.pt"


def one_line(capsys, *parts: str) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for part in parts:
        assert part in err, err
    return err


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "afile"
    path.write_text("a file")
    return path


def unwritable(tmp_path, name: str, a_file):
    """Output paths that cannot be written: a folder, a path under a file, a file in /proc."""
    return [str(tmp_path), str(a_file / name), f"/proc/{name}"]


# --- bench / bench_update --------------------------------------------------------------------------------------

def test_bench_json_that_cannot_be_written_is_refused_before_the_work(tmp_path, a_file, capsys, monkeypatch):
    from gennbv_warp import bench

    monkeypatch.setattr(bench, "run", lambda args: pytest.fail("benchmarked before --json was checked"))
    for path in unwritable(tmp_path, "b.json", a_file):
        assert run_cli(bench.main, "bench", ["--device", "cpu", "--json", path]) == 2
        one_line(capsys, f"bench: error: --json {path}: ")


BAD_UPDATE_ARGS = [
    (["--num_envs", "0"], "--num_envs 0: must be >= 1"),
    (["--num_envs", "-4"], "--num_envs -4: must be >= 1"),
    (["--steps", "0"], "--steps 0: must be >= 1"),
    (["--steps", "-1"], "--steps -1: must be >= 1"),
    (["--iters", "0"], "--iters 0: must be >= 1"),
    (["--device", "foo"], "--device foo: expected cuda"),
    (["--variants", "nope"], "--variants nope: no such variant"),
    (["--variants", ","], "--variants ',': names no variant"),
    (["--profile", "nope"], "--profile nope: no such variant"),
    (["--sim_step_ms", "nan"], "--sim_step_ms nan: must be a finite number"),
]


@pytest.mark.parametrize("args, message", BAD_UPDATE_ARGS)
def test_bench_update_refuses_bad_arguments_before_the_work(args, message, capsys, monkeypatch):
    from gennbv_warp import bench_update

    monkeypatch.setattr(bench_update, "run_variant", lambda *a, **k: pytest.fail("timed before the checks"))
    device = [] if "--device" in args else ["--device", "cpu"]
    assert run_cli(bench_update.main, "bench_update", [*device, *args]) == 2
    one_line(capsys, f"bench_update: error: {message}")


def test_bench_update_refuses_cuda_without_a_gpu(capsys, monkeypatch):
    from gennbv_warp import bench_update

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert run_cli(bench_update.main, "bench_update", ["--device", "cuda"]) == 2
    one_line(capsys, "--device cuda: CUDA is not available here")


def test_bench_update_json_that_cannot_be_written_is_refused(tmp_path, a_file, capsys, monkeypatch):
    from gennbv_warp import bench_update

    monkeypatch.setattr(bench_update, "run_variant", lambda *a, **k: pytest.fail("timed before the checks"))
    for path in unwritable(tmp_path, "b.json", a_file):
        assert run_cli(bench_update.main, "bench_update", ["--device", "cpu", "--json", path]) == 2
        one_line(capsys, f"--json {path}: ")


def run_as_main(module: str, argv: list[str], monkeypatch) -> int:
    """The exit code of ``python -m module argv`` (its ``__main__`` block, run here)."""
    monkeypatch.setattr(sys, "argv", [module, *argv])
    with pytest.raises(SystemExit) as done, warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "found in sys.modules": the tests imported it
        runpy.run_module(module, run_name="__main__")
    return done.value.code


def interrupt(*args, **kwargs):
    raise KeyboardInterrupt


@pytest.mark.parametrize("module", ["gennbv_warp.bench_update", "gennbv_warp.bench"])
def test_bad_value_is_exit_2_and_ctrl_c_is_one_line_and_exit_130(module, capsys, monkeypatch):
    """The command as run (``python -m``): a bad value is exit code 2, and Ctrl-C in the work is 130."""
    from rsl_rl.algorithms import PPO

    import gennbv_warp.scenes

    assert run_as_main(module, ["--device", "cpu", "--iters", "0"], monkeypatch) == 2
    one_line(capsys, "--iters 0: must be >= 1")
    monkeypatch.setattr(PPO, "construct_algorithm", interrupt)  # bench_update's first model
    monkeypatch.setattr(gennbv_warp.scenes, "house_scene", interrupt)  # bench's first scene
    assert run_as_main(module, ["--device", "cpu", "--num_envs", "2", "--variants", "fp32"]
                       if module.endswith("update") else ["--device", "cpu", "--num_envs", "2"], monkeypatch) == 130
    one_line(capsys, f"python -m {module}: interrupted")


# --- checkpoint ------------------------------------------------------------------------------------------------

def test_checkpoint_destination_that_cannot_be_written_is_refused(tmp_path, a_file, capsys, monkeypatch):
    import gennbv_warp.checkpoint as ckpt

    monkeypatch.setattr(ckpt, "load_checkpoint", lambda *a, **k: pytest.fail("loaded before the destination check"))
    for dst in [str(a_file / "x.pt"), "/proc/x.pt"]:
        assert ckpt.main(["policy", CKPT, dst]) == 2
        one_line(capsys, f"destination {dst}: ")
        assert ckpt.main(["soup", dst, CKPT, CKPT]) == 2
        one_line(capsys, f"destination {dst}: ")


@pytest.fixture(scope="module")
def shipped():
    return torch.load(CKPT, map_location="cpu", weights_only=True)


def damaged(shipped, folder, field: str, value):
    """The shipped checkpoint re-saved with ``field`` (``infos.<key>`` for its infos) set to ``value``."""
    data = {**shipped, "infos": dict(shipped["infos"])}
    if field.startswith("infos."):
        data["infos"][field[6:]] = value
    else:
        data[field] = value
    path = folder / f"{field.replace('.', '_')}.pt"
    torch.save(data, path)
    return str(path)


DAMAGE = [("actor_state_dict", 5, "'actor_state_dict' is of type int, not a dict of tensors"),
          ("actor_state_dict", {"w": "x"}, "'actor_state_dict' holds values that are not tensors"),
          ("infos.task_cfg", "str", "infos.task_cfg is of type str, not a dict"),
          ("infos.train_cfg", None, "infos.train_cfg is of type NoneType, not a dict"),
          ("infos.format", 999, "infos.format=999 is not a checkpoint format")]


@pytest.mark.parametrize("field, value, message", DAMAGE)
def test_checkpoint_with_bad_values_is_a_checkpoint_error_naming_file_and_field(field, value, message, shipped,
                                                                                 tmp_path, capsys):
    import gennbv_warp.checkpoint as ckpt

    path = damaged(shipped, tmp_path, field, value)
    with pytest.raises(CheckpointError, match=message) as err:
        checkpoint_infos(load_checkpoint(path), path)
    assert path in str(err.value)
    dst = str(tmp_path / "out.pt")
    assert ckpt.main(["policy", path, dst]) == 2 and not os.path.exists(dst)
    one_line(capsys, path, message)
    assert ckpt.main(["soup", dst, CKPT, path]) == 2 and not os.path.exists(dst)
    one_line(capsys, path, message)


def test_learned_policy_refuses_a_damaged_checkpoint(shipped, tmp_path, capsys, monkeypatch):
    """play, evaluate, quality_curve and mission load checkpoints through LearnedPolicy; play, evaluate and the
    mission end in one line with exit code 2 before any scene is loaded."""
    import play
    import gennbv_warp.mission.__main__ as mission
    from gennbv_warp import evaluate
    from gennbv_warp.evaluate import load_learned

    path = damaged(shipped, tmp_path, "infos.train_cfg", None)
    with pytest.raises(CheckpointError, match="infos.train_cfg"):
        load_learned(path, "cpu")
    monkeypatch.setattr("gennbv_warp.scenes.load_scenes", lambda *a, **k: pytest.fail("loaded scenes"))
    assert run_cli(play.main, "play.py", ["--checkpoint", path, "--num_scenes", "1"]) == 2
    one_line(capsys, "play.py: error: ", path, "infos.train_cfg")
    assert run_cli(evaluate.main, "evaluate", ["--checkpoint", path, "--num_scenes", "1"]) == 2
    one_line(capsys, "evaluate: error: ", path, "infos.train_cfg")
    mesh = tmp_path / "box.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert mission.main([str(mesh), "--checkpoint", path, "--geo_origin", "1,2,3", "--out", str(tmp_path / "o")]) == 2
    one_line(capsys, "python -m gennbv_warp.mission: error: ", path, "infos.train_cfg")


# --- mission ---------------------------------------------------------------------------------------------------

@pytest.fixture
def building(tmp_path):
    import trimesh

    path = tmp_path / "box.obj"
    trimesh.creation.box(extents=(8, 6, 4)).export(path)
    return str(path)


def mission(argv, monkeypatch):
    import gennbv_warp.mission.__main__ as cmd

    monkeypatch.setattr(cmd, "plan_mission", lambda cfg: pytest.fail("planned before the checks"))
    return cmd.main(argv)


@pytest.mark.parametrize("extra, message", [
    (["--rrd", "/proc/x.rrd"], "--rrd /proc/x.rrd: cannot write in /proc"),
    (["--launch", "1e9,1e9"], "--launch 1000000000.0,1000000000.0: 1.41e+06 km from --geo_origin"),
    (["--launch", "-20000,0"], "not latitude,longitude"),
])
def test_mission_refuses_bad_outputs_and_launch_points_before_planning(extra, message, building, tmp_path,
                                                                       capsys, monkeypatch):
    argv = [building, "--policy", "random", "--geo_origin", "1,2,3", "--out", str(tmp_path / "out"), *extra]
    assert mission(argv, monkeypatch) == 2
    assert one_line(capsys, message).startswith("python -m gennbv_warp.mission: error: ")


def test_mission_says_a_missing_mesh_file_does_not_exist(tmp_path, capsys, monkeypatch):
    for mesh, reason in [(tmp_path / "none.glb", "no such file"), (tmp_path, "is a folder, not a mesh file")]:
        argv = [str(mesh), "--policy", "random", "--geo_origin", "1,2,3", "--out", str(tmp_path / "out")]
        assert mission(argv, monkeypatch) == 2
        err = one_line(capsys, f"{mesh}: {reason}")
        assert "split" not in err


def test_mission_ctrl_c_is_one_line_and_exit_130(building, tmp_path, capsys, monkeypatch):
    import gennbv_warp.mission.__main__ as cmd

    monkeypatch.setattr(cmd, "plan_mission", interrupt)
    argv = [building, "--policy", "random", "--geo_origin", "1,2,3", "--out", str(tmp_path / "out")]
    assert cmd.main(argv) == 130
    one_line(capsys, "python -m gennbv_warp.mission: interrupted")


# --- scenes ----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("args, message", [
    (["info", "houses-test", "--num", "-1"], "--num -1: must be >= 1"),
    (["info", "houses-test", "--samples", "0"], "--samples 0: must be >= 1"),
    (["info", "houses-test", "--workers", "0"], "--workers 0: must be >= 1"),
    (["info", "houses-test", "--fine-voxel", "0"], "--fine-voxel 0: must be in (0, 0.25]"),
    (["info", "houses-test", "--fit", "1", "0", "1"], "--fit 1 0 1: each extent must be a positive"),
    (["info", "houses-test", "--split", "shapes-test"], "houses-test and --split shapes-test: give the scenes once"),
    (["preview", "houses-test", "--elev", "nan"], "--elev nan: must be a finite number"),
    (["preview", "houses-test", "--azim", "inf"], "--azim inf: must be a finite number"),
])
def test_scenes_messages_name_the_flag(args, message, tmp_path, capsys, monkeypatch):
    from gennbv_warp.scenes.__main__ import main

    monkeypatch.setattr("gennbv_warp.scenes.__main__.load_scenes", lambda *a, **k: pytest.fail("loaded"))
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    one_line(capsys, f"python -m gennbv_warp.scenes: error: {message}")


def test_scenes_split_flag_alone_or_equal_to_the_positional_is_used(capsys, monkeypatch):
    from gennbv_warp.scenes.__main__ import main

    seen = []
    monkeypatch.setattr("gennbv_warp.scenes.__main__.load_scenes", lambda spec, **k: seen.append(spec) or [])
    for args in (["info", "--split", "shapes-test"], ["info", "shapes-test", "--split", "shapes-test"], ["info"]):
        assert main(args) == 2  # no scenes (the stand-in loader)
    assert seen == ["shapes-test", "shapes-test", "houses-train"]


def test_zeroad_errors_name_the_program(tmp_path, capsys):
    from gennbv_warp.scenes.zeroad import main

    assert main(["--zip", str(tmp_path / "none.zip")]) == 2
    err = one_line(capsys, "none.zip")
    assert err.startswith("python -m gennbv_warp.scenes.zeroad: error: ")
