"""What docs/reliability.md promises: hostile and broken checkpoints, argument validation with one-line errors, saves
that are killed or hit a full disk, and any float32 action keeping the task finite and counted (hypothesis)."""

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gennbv_warp.checkpoint import (
    CheckpointError,
    find_checkpoint,
    load_checkpoint,
    remove_partial_saves,
    save_checkpoint,
)
from gennbv_warp.cli import UsageError
from gennbv_warp.policies.learned import LearnedPolicy
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.tasks import make_task

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(REPO, "checkpoints", "nbv_houses.pt")
sys.path.insert(0, REPO)
import play  # noqa: E402
import train  # noqa: E402


def cli(script, *args, cwd=None):
    """Run a command line in a fresh interpreter: (exit code, stdout, stderr)."""
    env = dict(os.environ, PYTHONPATH=REPO, OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, os.path.join(REPO, script), *args], env=env, capture_output=True,
                         text=True, timeout=300, cwd=cwd)
    return out.returncode, out.stdout, out.stderr


def shipped_with(tmp_path, name, edit):
    """The shipped checkpoint with ``edit(data)`` applied, saved as ``tmp_path / name``."""
    data = torch.load(SHIPPED, weights_only=True)
    edit(data)
    path = str(tmp_path / name)
    torch.save(data, path)
    return path


# --- checkpoints choose no code ------------------------------------------------------------------------------------
@pytest.mark.parametrize("where, name", [("actor", "this:s"), ("actor", "builtins:print"), ("actor", "os.system"),
                                         ("distribution", "builtins:exec"), ("distribution", "this:s")])
def test_a_checkpoint_naming_code_is_refused_before_anything_is_imported_or_called(tmp_path, capsys, where, name):
    def edit(data):
        actor = data["infos"]["train_cfg"]["actor"]
        (actor if where == "actor" else actor["distribution_cfg"])["class_name"] = name

    path = shipped_with(tmp_path, "hostile.pt", edit)
    sys.modules.pop("this", None)
    with pytest.raises(CheckpointError, match=f"{path}.*{name}.*refusing"):
        LearnedPolicy.from_checkpoint(path)
    assert "this" not in sys.modules  # `import this` would have printed the Zen of Python
    assert capsys.readouterr().out == ""


def test_the_allow_listed_spellings_still_load(tmp_path):
    def edit(data):
        actor = data["infos"]["train_cfg"]["actor"]
        actor["class_name"] = "gennbv_warp.policies.model.MultiSourceModel"
        actor["distribution_cfg"]["class_name"] = "rsl_rl.modules.distribution:GaussianDistribution"

    policy = LearnedPolicy.from_checkpoint(shipped_with(tmp_path, "ok.pt", edit))
    assert type(policy.model).__name__ == "MultiSourceModel"


def test_files_that_are_not_checkpoints_are_called_so(tmp_path):
    text = tmp_path / "notes.pt"
    text.write_text("hello\n" * 100)
    noise = tmp_path / "noise.pt"
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    pickled = tmp_path / "pickled.pt"
    pickled.write_bytes(b"\x80\x02" + bytes(range(200)))  # a pickle header, then garbage
    for path in (text, noise, pickled):
        with pytest.raises(CheckpointError, match="not a (readable )?checkpoint") as err:
            load_checkpoint(path)
        assert "allow_unsafe" not in str(err.value)


def test_resume_from_a_policy_only_checkpoint_says_to_use_init_from(tmp_path):
    run = tmp_path / "nbv_houses" / "2026-01-01_00-00-00"
    run.mkdir(parents=True)
    data = torch.load(SHIPPED, weights_only=True)
    save_checkpoint(run / "model_5.pt", data)
    with pytest.raises(CheckpointError, match="policy-only.*--init_from.*--resume"):
        train.main(["--device", "cpu", "--resume", "--log_root", str(tmp_path), "--num_envs", "1",
                    "--num_scenes", "1", "--set", "sim.res=16", "--set", "sim.obs_res=16"])


# --- saves -----------------------------------------------------------------------------------------------------------
def test_a_full_disk_names_the_cause_and_leaves_no_partial_file(tmp_path, monkeypatch):
    import gennbv_warp.checkpoint as ckpt

    def full_disk(prefix, dir):
        return os.open("/dev/full", os.O_WRONLY), os.path.join(dir, prefix + "x")

    monkeypatch.setattr(ckpt.tempfile, "mkstemp", full_disk)
    with pytest.raises(CheckpointError, match="No space left on device"):
        save_checkpoint(tmp_path / "model_1.pt", {"w": torch.zeros(1000)})
    assert os.listdir(tmp_path) == []


def test_checkpoints_get_the_mode_of_other_outputs(tmp_path):
    save_checkpoint(tmp_path / "model_1.pt", {"w": torch.zeros(3)})
    (tmp_path / "other.txt").write_text("x")
    assert os.stat(tmp_path / "model_1.pt").st_mode & 0o777 == os.stat(tmp_path / "other.txt").st_mode & 0o777


_SAVER = """
import sys, torch
from gennbv_warp.checkpoint import save_checkpoint
state = {"actor_state_dict": {"w": torch.ones(8_000_000)}, "iter": 0}
for it in range(1, 1000):
    state["iter"] = it
    save_checkpoint(f"{sys.argv[1]}/model_{it}.pt", state)
"""


def test_a_save_killed_midway_never_leaves_a_partial_newest_model_and_the_next_start_cleans_up(tmp_path):
    run = tmp_path / "exp" / "2026-01-01_00-00-00"
    run.mkdir(parents=True)
    proc = subprocess.Popen([sys.executable, "-c", _SAVER, str(run)], env=dict(os.environ, PYTHONPATH=REPO))
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # kill it while a later save is being written
            names = os.listdir(run)
            if any(n.startswith("model_") for n in names) and any(n.startswith(".tmp_") for n in names):
                break
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    leftovers = [n for n in os.listdir(run) if n.startswith(".tmp_")]
    assert leftovers, "the kill did not land during a save; the test proves nothing"
    newest = find_checkpoint(str(tmp_path), "exp")
    data = load_checkpoint(newest)  # complete: every model_<it>.pt is
    assert data["iter"] == int(os.path.basename(newest)[6:-3]) and data["actor_state_dict"]["w"].sum() == 8_000_000
    assert remove_partial_saves(run, min_age_s=600.0) == []  # fresh: could be a live run's save
    said = []
    train.clean_partial_saves(str(tmp_path), "exp", newest, said.append)  # train.py --resume of that run
    assert not [n for n in os.listdir(run) if n.startswith(".tmp_")] and "partial checkpoint" in said[0]


# --- the checkpoint tool (python -m gennbv_warp.checkpoint) ------------------------------------------------------
def _training(data):
    """Give a policy-only checkpoint what a training checkpoint has besides: a critic and an optimizer."""
    data["critic_state_dict"] = dict(data["actor_state_dict"])
    data["optimizer_state_dict"] = {"state": {}, "param_groups": []}


def test_the_checkpoint_tool_refuses_to_overwrite_a_source_or_a_training_checkpoint(tmp_path, capsys):
    """policy / soup never write over one of their sources (by any path or link) nor over a training checkpoint:
    one line on stderr, exit code 2, every file as it was. Overwriting a policy-only output is still allowed."""
    from gennbv_warp.checkpoint import main as checkpoint_main

    train_pt = shipped_with(tmp_path, "train.pt", _training)
    a, b = (shipped_with(tmp_path, name, lambda data: None) for name in ("a.pt", "b.pt"))
    (tmp_path / "link.pt").symlink_to(a)
    link, hard = str(tmp_path / "link.pt"), str(tmp_path / "hard.pt")
    os.link(b, hard)
    before = {p: open(p, "rb").read() for p in (train_pt, a, b)}
    cases = [(["soup", a, a, b], f"{a}: is the source {a}"), (["soup", link, b, a], f"{link}: is the source {a}"),
             (["soup", hard, a, b], f"{hard}: is the source {b}"),
             (["policy", a, a], f"{a}: is the source {a}"), (["policy", train_pt, train_pt], "is the source"),
             (["soup", train_pt, a, b], f"{train_pt}: is a training checkpoint"),
             (["policy", a, train_pt], f"{train_pt}: is a training checkpoint")]
    for argv, expected in cases:
        assert checkpoint_main(argv) == 2, argv
        out, err = capsys.readouterr()
        assert out == "" and err.startswith("python -m gennbv_warp.checkpoint: error: ") and expected in err, err
        assert len(err.strip().splitlines()) == 1
    assert {p: open(p, "rb").read() for p in before} == before
    assert checkpoint_main(["policy", train_pt, str(tmp_path / "new.pt")]) == 0
    assert checkpoint_main(["policy", train_pt, str(tmp_path / "new.pt")]) == 0  # a policy-only file: rewritten
    done = subprocess.run([sys.executable, "-m", "gennbv_warp.checkpoint", "soup", train_pt, a, b], capture_output=True,
                          text=True, timeout=300, env=dict(os.environ, PYTHONPATH=REPO))
    assert done.returncode == 2 and "Traceback" not in done.stderr and done.stdout == "", done.stderr
    assert set(torch.load(train_pt, weights_only=True)) >= {"critic_state_dict", "optimizer_state_dict"}


def test_the_checkpoint_tool_says_what_a_folder_lacks(tmp_path, capsys):
    from gennbv_warp.checkpoint import main as checkpoint_main

    run = tmp_path / "run"
    run.mkdir()
    assert checkpoint_main(["policy", str(run), str(tmp_path / "p.pt")]) == 2
    assert f"error: {run}: a folder without a model_<it>.pt, not a checkpoint file" in capsys.readouterr().err
    save_checkpoint(run / "model_3.pt", torch.load(SHIPPED, weights_only=True))
    assert checkpoint_main(["policy", str(run), str(tmp_path / "p.pt")]) == 2
    assert f"the newest: {run / 'model_3.pt'}" in capsys.readouterr().err


def test_a_soups_mismatch_labels_each_value_with_its_file(tmp_path):
    """A source that does not fit the first: each value is shown after the name of the file it is from."""
    from gennbv_warp.checkpoint import CheckpointMismatchError, soup_checkpoint

    def edit(data):
        data["infos"]["obs_shapes"]["frames"] = [3, 64, 64]
        data["actor_state_dict"]["mlp.4.bias"] = data["actor_state_dict"]["mlp.4.bias"][:4]

    ref, other = shipped_with(tmp_path, "ref.pt", lambda data: None), shipped_with(tmp_path, "other.pt", edit)
    with pytest.raises(CheckpointMismatchError) as err:
        soup_checkpoint([ref, other], tmp_path / "soup.pt")
    message = str(err.value)
    assert message.startswith(f"{other} does not fit {ref} in a soup: ")
    assert f"observation 'frames' shape: {other} [3, 64, 64] vs {ref} [2, 64, 64]" in message
    assert f"mlp.4.bias: {other} [4] vs {ref} [5]" in message
    fewer = shipped_with(tmp_path, "fewer.pt", lambda data: data["actor_state_dict"].pop("mlp.4.bias"))
    with pytest.raises(CheckpointMismatchError, match=rf"actor weights only in {ref}: \['mlp.4.bias'\]"):
        soup_checkpoint([ref, fewer], tmp_path / "soup.pt")
    assert not os.path.exists(tmp_path / "soup.pt")


# --- arguments -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (["--num_envs", "0"], "--num_envs 0: must be >= 1"),
    (["--num_envs", "-5"], "--num_envs -5: must be >= 1"),
    (["--max_iterations", "0"], "--max_iterations 0: must be >= 1"),
    (["--max_iterations", "-3"], "--max_iterations -3: must be >= 1"),
    (["--num_scenes", "0"], "--num_scenes 0: must be >= 1"),
    (["--critic_warmup", "-1"], "--critic_warmup -1: must be >= 0"),
    (["--max_minutes", "-1"], "--max_minutes -1.0: must be >= 0"),
    (["--set", "save_interval=0"], "save_interval=0: must be >= 1"),
    (["--set", "sim.res=0"], "sim.res=0: must be >= 1"),
    (["--set", "algorithm.num_mini_batches=0"], "algorithm.num_mini_batches=0: must be >= 1"),
    (["--set", "algorithm.learning_rate=-1e-3"], "algorithm.learning_rate=-0.001: must be > 0"),
    (["--set", "sim.res=abc"], "--set sim.res=abc: Config key 'sim.res' expects a number"),
    (["--device", "tpu"], "--device tpu"),
])
def test_train_refuses_bad_numbers_up_front(tmp_path, args, message):
    with pytest.raises(UsageError, match=message.replace(".", r"\.").replace("-1e", "-1e")):
        train.main(["--device", "cpu", "--log_root", str(tmp_path), *args])
    assert os.listdir(tmp_path) == []  # nothing built, nothing written


@pytest.mark.parametrize("args, message", [
    (["--views", "0"], "--views 0: must be >= 1"),
    (["--episodes", "-1"], "--episodes -1: must be >= 1"),
    (["--num_scenes", "0"], "--num_scenes 0: must be >= 1"),
    (["--checkpoint", "/no/such/run"], "no such file or folder"),
])
def test_play_refuses_bad_numbers_up_front(args, message):
    with pytest.raises(UsageError, match=message):
        play.main([*(["--policy", "random"] if "--checkpoint" not in args else []), *args])


def test_command_lines_report_project_errors_in_one_line_with_exit_code_2(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "texts").mkdir()
    (tmp_path / "texts" / "a.txt").write_text("not a mesh")
    (tmp_path / "bad.pt").write_text("not a checkpoint")
    newer = shipped_with(tmp_path, "newer.pt", lambda data: data["infos"]["task_cfg"]["sim"].update(no_such_key=1))
    cases = [
        ("train.py", ["--device", "cpu", "--num_envs", "-5"], "--num_envs -5"),
        ("train.py", ["--device", "cpu", "--task", "nbv_mesh_folder", "--scenes", str(tmp_path / "empty")],
         str(tmp_path / "empty")),
        ("play.py", ["--policy", "random", "--scenes", str(tmp_path / "texts")], str(tmp_path / "texts")),
        ("play.py", ["--checkpoint", str(tmp_path / "bad.pt")], "not a checkpoint"),
        ("play.py", ["--checkpoint", newer], "sim.no_such_key"),
    ]
    for script, args, expected in cases:
        code, out, err = cli(script, *args, "--log_root" if script == "train.py" else "--no_progress",
                             *([str(tmp_path / "logs")] if script == "train.py" else []))
        lines = err.strip().splitlines()
        assert code == 2, (script, args, err[-2000:])
        assert "Traceback" not in err and len(lines) == 1 and lines[0].startswith(f"{script}: error: "), err
        assert expected in lines[0]


# --- broken policies and actions -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def box_scene():
    m = trimesh.creation.box(extents=(6.0, 5.0, 4.0))
    m.apply_translation((0.0, 0.0, 2.0))
    return [scene_from_trimesh(m, "box", num_samples=4000)]


def test_nan_weights_warn_and_every_action_counts_as_non_finite(tmp_path, box_scene):
    from gennbv_warp.evaluate import build_eval_task, evaluate, format_table

    def edit(data):
        for v in data["actor_state_dict"].values():
            if v.is_floating_point():
                v.fill_(math.nan)

    path = shipped_with(tmp_path, "nan.pt", edit)
    with pytest.warns(UserWarning, match="NaN or infinite"):
        policy = LearnedPolicy.from_checkpoint(path)
    env = build_eval_task(box_scene, 2, 1, policy.task_name, task_cfg=policy.task_cfg)
    result = evaluate(env, policy, 2, progress=False, checkpoint=path)
    assert result.to_json()["mean"]["nonfinite_actions"] == 2.0  # both views of the one episode
    assert "non-finite" in format_table(result).splitlines()[1]
    assert torch.isfinite(env.sim.poses).all()


@pytest.fixture(scope="module")
def small_task(box_scene):
    return make_task("nbv_houses", actions={"mode": "box"}, num_envs=3, scenes=box_scene,
                     sim={"res": 8, "obs_res": 8, "grid_res": 4}, env={"max_episode_length": 4})


_FLOAT32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
_SPECIAL = st.sampled_from([float(np.float32(v))
                            for v in (math.nan, math.inf, -math.inf, 1e10, -1e30, 3.4e38, 1.0000001)])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(arrays(np.float32, (3, 5), elements=st.one_of(_FLOAT32, _SPECIAL)))
def test_any_float32_action_keeps_observations_and_rewards_finite_and_counted(small_task, actions):
    env = small_task
    obs, rew, _, extras = env.step(torch.from_numpy(actions))
    log = extras["log"]
    finite = np.isfinite(actions)
    assert torch.isfinite(rew).all(), (actions, rew)
    assert all(torch.isfinite(obs[k].float()).all() for k in obs.keys())
    assert torch.isfinite(env.sim.poses).all() and torch.isfinite(env.target_poses).all()
    assert log["Actions/nonfinite_envs"].item() == (~finite).any(axis=1).sum()
    assert log["Actions/out_of_range"].item() == pytest.approx(((np.abs(actions) > 1) & finite).mean())
    excess = np.clip(np.where(finite, np.abs(actions.astype(np.float64)) - 1, 0), 0, 3.0)
    np.testing.assert_allclose(env.action_excess.numpy(), (excess ** 2).sum(axis=1), rtol=1e-5)



# --- checkpoints from before a setting existed ----------------------------------------------------------------------
def test_a_checkpoint_from_before_the_orbit_frame_plays_and_resumes_in_the_box_frame(tmp_path):
    """The orbit frame is the default now; a checkpoint whose task cfg has no ``actions.mode`` was trained in the box
    frame, so it plays there, and resuming it under the orbit frame is refused with the setting to use."""
    from gennbv_warp.checkpoint import compatibility_problems

    def edit(data):
        data["infos"]["task_cfg"]["actions"].pop("mode")

    old = LearnedPolicy.from_checkpoint(shipped_with(tmp_path, "old.pt", edit))
    assert old.task_cfg["actions"]["mode"] == "box"
    assert LearnedPolicy.from_checkpoint(SHIPPED).task_cfg["actions"]["mode"] == "orbit"
    orbit = {**old.infos, "task_cfg": {**old.task_cfg, "actions": {**old.task_cfg["actions"], "mode": "orbit"}}}
    assert compatibility_problems(old.infos, orbit) == [
        "actions.mode: checkpoint 'box' vs now 'orbit' (--set actions.mode=box)"]
    assert compatibility_problems(old.infos, old.infos) == []


def test_a_checkpoint_with_a_retired_setting_loads_and_one_with_an_unknown_setting_is_refused(tmp_path):
    """``sim.integrate_quads`` (a kernel choice, gone since the integration became two kernels) is dropped from the
    task cfg of a checkpoint that saved it, so the checkpoint loads; an unknown setting is refused in one line."""
    from gennbv_warp.checkpoint import CheckpointError

    old = LearnedPolicy.from_checkpoint(shipped_with(
        tmp_path, "quads.pt", lambda data: data["infos"]["task_cfg"]["sim"].update(integrate_quads=False)))
    assert "integrate_quads" not in old.task_cfg["sim"]
    with pytest.raises(CheckpointError, match="sim.integrate_max_blocks"):
        LearnedPolicy.from_checkpoint(shipped_with(
            tmp_path, "typo.pt", lambda data: data["infos"]["task_cfg"]["sim"].update(integrate_max_blocks=4)))
