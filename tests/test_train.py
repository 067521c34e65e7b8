"""train.py end to end on CPU (tiny: 4 envs, 16^2 camera, 8^3 grid, 2 iterations of 4 steps), resume, mismatch
errors, and the checkpoint helpers (atomic save, weights_only load, run lookup), plus LearnedPolicy."""

import os
import shutil
import re
import sys

import numpy as np
import pytest
import torch
import trimesh
import yaml

from gennbv_warp.checkpoint import (
    CheckpointError,
    CheckpointMismatchError,
    find_checkpoint,
    load_checkpoint,
    newest_checkpoint,
    save_checkpoint,
    soup_checkpoint,
)
from gennbv_warp.cli import UsageError
from gennbv_warp.policies.learned import LearnedPolicy
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.tasks import make_task

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import train  # noqa: E402

TINY = ["--num_envs", "4", "--max_iterations", "2", "--num_scenes", "2", "--device", "cpu", "--seed", "3",
        "--set", "sim.res=16", "--set", "sim.obs_res=16", "--set", "sim.grid_res=8", "--set", "num_steps_per_env=4",
        "--set", "env.max_episode_length=8", "--set", "policy.hidden_dims=[64, 64]", "--set", "policy.embed_dim=64",
        "--set", "algorithm.num_mini_batches=2", "--set", "algorithm.num_learning_epochs=2"]
UPDATES_PER_ITERATION = 2 * 2  # epochs x mini-batches


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("logs"))
    first = train.main([*TINY, "--log_root", root, "--run_name", "first"])
    second = train.main([*TINY, "--log_root", root, "--run_name", "second", "--resume",
                         "--load_run", os.path.basename(first)])
    return root, first, second


def adam_steps(path):
    state = torch.load(path, weights_only=True)["optimizer_state_dict"]["state"]
    return {int(s["step"]) for s in state.values()}


def test_first_run_writes_checkpoint_config_and_events(runs):
    root, first, _ = runs
    assert first.startswith(os.path.join(root, "nbv_houses")) and first.endswith("_first")
    files = os.listdir(first)
    assert "model_2.pt" in files and "config.yaml" in files
    assert any(f.startswith("events.out.tfevents") for f in files)
    assert not any(f.startswith(".tmp_") for f in files)
    data = torch.load(os.path.join(first, "model_2.pt"), weights_only=True)  # plain data only
    assert data["iter"] == 1 and data["infos"]["task"] == "nbv_houses"
    assert data["infos"]["obs_shapes"] == {"grid": [4, 8, 8, 8], "frames": [2, 16, 16], "poses": [9, 6]}
    assert adam_steps(os.path.join(first, "model_2.pt")) == {2 * UPDATES_PER_ITERATION}
    with open(os.path.join(first, "config.yaml")) as f:
        cfg = yaml.safe_load(f)
    assert cfg["task_cfg"]["sim"]["res"] == 16 and cfg["task_cfg"]["env"]["num_envs"] == 4
    assert cfg["train_cfg"]["algorithm"]["learning_rate"] == 3e-4 and cfg["train_cfg"]["num_steps_per_env"] == 4


def test_resume_continues_iterations_and_optimizer(runs):
    _, first, second = runs
    assert os.path.dirname(second) == os.path.dirname(first) and second != first
    data = torch.load(os.path.join(second, "model_4.pt"), weights_only=True)
    assert data["iter"] == 3
    before = torch.load(os.path.join(first, "model_2.pt"), weights_only=True)["infos"]
    assert data["infos"]["env_steps"] == 4 * 4 * 4 and before["env_steps"] == 2 * 4 * 4  # iterations x steps x envs
    assert data["infos"]["wall_seconds"] > before["wall_seconds"] > 0  # the resumed run's time adds up
    assert adam_steps(os.path.join(second, "model_4.pt")) == {4 * UPDATES_PER_ITERATION}  # 2 + 2 iterations
    with open(os.path.join(second, "config.yaml")) as f:
        assert yaml.safe_load(f)["resumed_from"] == os.path.join(first, "model_2.pt")
    assert find_checkpoint(os.path.dirname(os.path.dirname(first)), "nbv_houses") == os.path.join(second, "model_4.pt")


def test_resume_takes_the_configured_learning_rate_and_set_names_the_run(runs, tmp_path):
    """A resumed run with the fixed schedule trains at its own ``algorithm.learning_rate`` (rsl-rl's load restores
    the saved one), and ``--set run_name=`` names the run folder as ``--run_name`` does."""
    _, first, _ = runs
    shutil.copytree(first, tmp_path / "nbv_houses" / os.path.basename(first))  # the fixture's root stays as it is
    third = train.main([*TINY, "--log_root", str(tmp_path), "--set", "run_name=slower", "--resume", "--load_run",
                        os.path.basename(first), "--set", "algorithm.learning_rate=1e-5", "--max_iterations", "1"])
    assert third.endswith("_slower")
    groups = torch.load(os.path.join(third, "model_3.pt"), weights_only=True)["optimizer_state_dict"]["param_groups"]
    assert {g["lr"] for g in groups} == {1e-5}


def test_per_iteration_line_and_cpu_defaults(tmp_path, capsys):
    log_dir = train.main([*TINY[2:], "--log_root", str(tmp_path), "--max_iterations", "1"])  # no --num_envs
    out = capsys.readouterr().out
    assert "Running on CPU: 16 envs" in out
    with open(os.path.join(log_dir, "config.yaml")) as f:
        assert yaml.safe_load(f)["task_cfg"]["env"]["num_envs"] == 16
    line = [ln for ln in out.splitlines() if ln.startswith("[it 1/1]")][0]
    for word in ("env-steps/s", "coverage", "AUC", "reward", "collisions/ep", "ETA 00:00"):
        assert word in line
    # quiet start: the device once, the model summary in the run folder; at the end the model and how to evaluate it
    assert "Device: cpu (" in out and "Actor Model" not in out and "Could not find git repository" not in out
    with open(os.path.join(log_dir, "model.txt")) as f:
        assert "Actor Model" in f.read()
    model = os.path.join(log_dir, "model_1.pt")
    assert out.splitlines()[-2:] == [f"Model after iteration 1: {model}",
                                     f"Evaluate it with: python play.py --checkpoint {model}"]


def test_a_first_iteration_that_ends_no_episode_says_so_instead_of_nan(tmp_path, capsys):
    """1000-step episodes without early ends: the first iteration (4 steps) ends no episode, and the line says so
    rather than printing NaN for every episode statistic."""
    train.main([*TINY, "--log_root", str(tmp_path), "--max_iterations", "1", "--set", "env.max_episode_length=1000",
                "--set", "observations.pose_history=9", "--set", "rewards.terminate_on_collision=false",
                "--set", "rewards.terminate_on_completion=false"])
    line = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[it ")][0]
    assert "no episode ended yet" in line and "nan" not in line


def test_a_resumed_run_randomises_its_first_episode_lengths_as_a_fresh_run_does(runs, tmp_path, capsys):
    """A resumed run's envs start at step 0, as a fresh run's: with random first lengths (rsl-rl's
    ``init_at_random_ep_len``) some of its 8-step episodes end in the first iteration (4 steps), not all at once:
    with 16 envs, none ends there with chance 2^-16 (each start is uniform over the 8 steps)."""
    _, first, _ = runs
    train.main([*TINY, "--num_envs", "16", "--log_root", str(tmp_path), "--resume",  # the shared root untouched
                "--load_run", first])
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[it ")]
    assert "coverage" in lines[0] and "nan" not in lines[0]


def test_env_seed_seeds_torch_too(runs, tmp_path):
    """``--set env.seed=3`` is ``--seed 3``: the policy's init and PPO's sampling follow it, not ``--seed``."""
    _, first, _ = runs
    other = train.main([*TINY, "--log_root", str(tmp_path), "--seed", "9", "--set", "env.seed=3"])
    a, b = (torch.load(os.path.join(d, "model_2.pt"), weights_only=True) for d in (first, other))
    assert b["infos"]["task_cfg"]["env"]["seed"] == 3
    assert all(torch.equal(a["actor_state_dict"][k], v) for k, v in b["actor_state_dict"].items())


def test_load_run_and_checkpoint_need_resume(tmp_path):
    for extra in (["--load_run", "nosuchrun"], ["--checkpoint", "99"]):
        with pytest.raises(UsageError, match="give --resume too"):
            train.main([*TINY, "--log_root", str(tmp_path), *extra])
    assert not os.listdir(tmp_path)  # refused before a run folder exists


@pytest.mark.parametrize("extra, named", [
    (["--log_root", "{file}"], "--log_root {file}: is a file, not a folder"),
    (["--log_root", "{file}/sub"], "--log_root {file}/sub: {file} is a file, not a folder"),
    (["--log_root", "/proc/nope"], "--log_root /proc/nope: cannot write in /proc"),
    (["--experiment_name", "../../escaped"], "--experiment_name ../../escaped (or --set experiment_name): must be a "
                                             "plain folder name"),
    (["--run_name", ".."], "--run_name .. (or --set run_name): must be a plain folder name"),
    (["--set", "run_name=a/b"], "--run_name a/b"),
    (["--scenes", ""], "--scenes '': give a split name"),
    (["--set", "algorithm.num_mini_batches=17"], "algorithm.num_mini_batches=17: more than the rollout's 16 samples "
                                                 "(num_envs 4 x num_steps_per_env 4)"),
    (["--seed", "-1"], "seed -1 (--seed or --set env.seed): must be between 0 and 2**32 - 1"),
])
def test_bad_outputs_names_and_sizes_are_refused_before_the_scenes_load(tmp_path, monkeypatch, extra, named):
    """Each of these used to fail after the envs were built (or escape --log_root, or train on the default split)."""
    monkeypatch.setattr(train, "load_mixture", lambda *a, **k: pytest.fail("loaded the scenes before the check"))
    file = tmp_path / "afile"
    file.write_text("")
    logs = ["--log_root", str(tmp_path / "logs")]
    with pytest.raises(UsageError, match=re.escape(named.format(file=file))):
        train.main([*TINY, *logs, *(e.format(file=file) for e in extra)])
    assert sorted(os.listdir(tmp_path)) == ["afile"]  # nothing written


def test_a_first_ctrl_c_finishes_the_iteration_and_a_second_stops_at_once():
    import signal

    from gennbv_warp.tasks.runner import stop_on_first_interrupt

    class Logger:
        interrupted = False

    logger = Logger()
    with stop_on_first_interrupt(logger):
        os.kill(os.getpid(), signal.SIGINT)
        assert logger.interrupted
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_ctrl_c_saves_the_iteration_it_stops_after_and_exits_130(tmp_path):
    """train.py under Ctrl-C: it finishes the iteration in progress, saves it as ``model_<it>.pt``, says so in one
    line and exits with 130, the shell's code for an interrupt."""
    import signal
    import subprocess

    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "train.py")
    proc = subprocess.Popen([sys.executable, script, *TINY, "--max_iterations", "100000", "--log_root", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:
        if line.startswith("[it 1/"):
            proc.send_signal(signal.SIGINT)
            break
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    stop = [ln for ln in out.splitlines() if ln.startswith("Stopped after iteration")]
    assert stop and stop[0].endswith(": interrupted (Ctrl-C).") and "Traceback" not in err
    it = int(stop[0].split()[3].rstrip(":"))
    run = os.path.join(str(tmp_path), "nbv_houses", os.listdir(os.path.join(str(tmp_path), "nbv_houses"))[0])
    assert os.path.isfile(os.path.join(run, f"model_{it}.pt"))


def test_mismatched_config_gives_a_clear_error(runs):
    root, first, _ = runs
    with pytest.raises(CheckpointMismatchError) as err:
        train.main([*TINY, "--log_root", root, "--resume", "--load_run", first, "--set", "sim.grid_res=10"])
    msg = str(err.value)
    assert "grid" in msg and "[4, 8, 8, 8]" in msg and "[4, 10, 10, 10]" in msg and "sim.grid_res" in msg
    assert "\n" not in msg and "start a new run" in msg
    with pytest.raises(CheckpointMismatchError, match="actor.embed_dim"):
        train.main([*TINY, "--log_root", root, "--resume", "--load_run", first, "--set", "policy.embed_dim=32"])
    with pytest.raises(CheckpointMismatchError, match=r"actor.grid_kernels: checkpoint \[2, 2\] vs now \[3, 3\]"):
        train.main([*TINY, "--log_root", root, "--resume", "--load_run", first, "--set", "policy.grid_kernels=[3,3]"])
    assert len(os.listdir(os.path.dirname(first))) == 2  # the failed resumes left no run folder


def test_learned_policy_from_checkpoint(runs):
    _, first, _ = runs
    policy = LearnedPolicy.from_checkpoint(os.path.join(first, "model_2.pt"))
    box = trimesh.creation.box(extents=(5.0, 5.0, 4.0))
    box.apply_translation((0.0, 0.0, 2.0))
    scenes = [scene_from_trimesh(box, "box", num_samples=3000)]
    env = make_task(policy.task_name, scenes=scenes, eval_views=2, cfg=policy.task_cfg, num_envs=2)
    obs = env.reset()
    policy.reset(env)
    poses = policy.act(env, obs)
    assert poses.shape == (2, 5)
    assert (poses >= env.action_lo - 1e-5).all() and (poses <= env.action_hi + 1e-5).all()
    torch.testing.assert_close(poses[0], poses[1])  # same scene, same observation: the mean action
    wrong = make_task(policy.task_name, scenes=scenes, eval_views=2, cfg=policy.task_cfg, num_envs=1,
                      observations={"use_frames": False})
    with pytest.raises(CheckpointMismatchError, match="observation groups"):
        policy.reset(wrong)


class _Opaque:
    pass


def test_atomic_save_and_safe_load(tmp_path):
    path = tmp_path / "model_0.pt"
    save_checkpoint(path, {"actor_state_dict": {"w": torch.ones(2)}, "iter": 0})
    with pytest.raises(Exception):
        save_checkpoint(path, {"actor_state_dict": {}, "bad": lambda: 0})  # not picklable: nothing replaced
    assert load_checkpoint(path)["iter"] == 0 and os.listdir(tmp_path) == ["model_0.pt"]
    torch.save({"actor_state_dict": {}, "obj": _Opaque()}, tmp_path / "unsafe.pt")
    with pytest.raises(CheckpointError, match="allow_unsafe"):
        load_checkpoint(tmp_path / "unsafe.pt")
    with pytest.warns(UserWarning):
        assert "obj" in load_checkpoint(tmp_path / "unsafe.pt", allow_unsafe=True)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    for run, its in (("2026-01-01_00-00-00", (0, 50)), ("2026-01-02_00-00-00", (0, 10, 5))):
        os.makedirs(tmp_path / "exp" / run)
        for it in its:
            (tmp_path / "exp" / run / f"model_{it}.pt").write_bytes(b"")
    assert find_checkpoint(str(tmp_path), "exp").endswith(os.path.join("2026-01-02_00-00-00", "model_10.pt"))
    assert find_checkpoint(str(tmp_path), "exp", "2026-01-01_00-00-00", 0).endswith("model_0.pt")
    with pytest.raises(CheckpointError, match="available"):
        find_checkpoint(str(tmp_path), "exp", "2026-01-01_00-00-00", 7)
    os.makedirs(tmp_path / "exp" / "2026-01-03_00-00-00_mine")
    with pytest.raises(CheckpointError, match="did you mean 2026-01-03_00-00-00_mine"):  # --load_run <run_name>
        find_checkpoint(str(tmp_path), "exp", "mine")
    with pytest.raises(CheckpointError, match="runs there: 2026-01-01_00-00-00, 2026-01-02_00-00-00"):
        find_checkpoint(str(tmp_path), "exp", "nope")


def test_policy_checkpoint_keeps_the_actions_and_drops_training_state(runs, tmp_path):
    from gennbv_warp.checkpoint import main as checkpoint_main

    _, first, _ = runs
    src, dst = os.path.join(first, "model_2.pt"), str(tmp_path / "policy.pt")
    assert checkpoint_main(["policy", src, dst]) == 0
    slim = torch.load(dst, weights_only=True)
    assert set(slim) == {"actor_state_dict", "iter", "infos"}
    assert os.path.getsize(dst) < os.path.getsize(src)
    box = trimesh.creation.box(extents=(5.0, 5.0, 4.0))
    box.apply_translation((0.0, 0.0, 2.0))
    scenes = [scene_from_trimesh(box, "box", num_samples=3000)]
    full, small = LearnedPolicy.from_checkpoint(src), LearnedPolicy.from_checkpoint(dst)
    env = make_task(full.task_name, scenes=scenes, eval_views=2, cfg=full.task_cfg, num_envs=1)
    obs = env.reset()
    torch.testing.assert_close(full.act(env, obs), small.act(env, obs), rtol=0, atol=0)
    assert checkpoint_main(["policy", str(tmp_path / "missing.pt"), dst]) == 2


def test_a_soup_averages_the_actors_of_one_policys_fine_tunes(runs, tmp_path):
    """checkpoint soup: every actor weight is the mean of the sources' (numpy), the infos name the sources; a source
    of another architecture, or a single source, is refused with exit code 2."""
    from gennbv_warp.checkpoint import main as checkpoint_main

    _, first, second = runs
    srcs = [os.path.join(first, "model_2.pt"), newest_checkpoint(second)]
    dst = str(tmp_path / "soup.pt")
    assert checkpoint_main(["soup", dst, *srcs]) == 0
    soup = torch.load(dst, weights_only=True)
    actors = [torch.load(p, weights_only=True)["actor_state_dict"] for p in srcs]
    for key, value in soup["actor_state_dict"].items():
        np.testing.assert_allclose(value.numpy(), np.mean([a[key].numpy() for a in actors], axis=0), rtol=1e-6,
                                   atol=1e-7)
    assert [s["file"] for s in soup["infos"]["soup"]] == [os.path.basename(p) for p in srcs]
    assert "env_steps" not in soup["infos"] and soup["infos"]["obs_shapes"]
    LearnedPolicy.from_checkpoint(dst)  # it loads and acts as any policy file
    other = torch.load(srcs[1], weights_only=True)
    other["actor_state_dict"] = {k: v[..., :1] if k.endswith("mlp.0.weight") else v
                                 for k, v in other["actor_state_dict"].items()}
    torch.save(other, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match=r"other.pt does not fit .* in a soup: .*mlp.0.weight"):
        soup_checkpoint([srcs[0], tmp_path / "other.pt"], dst)
    assert checkpoint_main(["soup", dst, srcs[0]]) == 2


def test_init_from_an_actor_fine_tunes_after_a_critic_warmup(runs, tmp_path):
    """--init_from loads the actor only (a policy-only file), the critic and optimizer start fresh at iteration 0;
    during --critic_warmup iterations the actor (std and shared encoders included) stays bit-identical."""
    from gennbv_warp.checkpoint import policy_checkpoint

    _, first, _ = runs
    src = str(tmp_path / "policy.pt")
    policy_checkpoint(os.path.join(first, "model_2.pt"), src)
    start = torch.load(src, weights_only=True)["actor_state_dict"]
    args = [*TINY, "--log_root", str(tmp_path / "logs"), "--init_from", src, "--set", "rewards.scales.collision=-5"]
    frozen = train.main([*args, "--critic_warmup", "2", "--run_name", "frozen"])
    tuned = train.main([*args, "--critic_warmup", "1", "--run_name", "tuned"])
    a, b = (torch.load(os.path.join(d, "model_2.pt"), weights_only=True) for d in (frozen, tuned))
    assert a["iter"] == 1 and adam_steps(os.path.join(frozen, "model_2.pt")) == {2 * UPDATES_PER_ITERATION}
    assert all(torch.equal(a["actor_state_dict"][k], v) for k, v in start.items())
    assert not all(torch.equal(b["actor_state_dict"][k], v) for k, v in start.items())
    # Adam keeps state only for the weights it stepped: the critic's alone while frozen, every weight once tuned
    stepped = [len(x["optimizer_state_dict"]["state"]) for x in (a, b)]
    assert 0 < stepped[0] < stepped[1] == len(b["optimizer_state_dict"]["param_groups"][0]["params"])
    with open(os.path.join(frozen, "config.yaml")) as f:
        cfg = yaml.safe_load(f)
    assert cfg["init_from"] == src and cfg["task_cfg"]["rewards"]["scales"]["collision"] == -5
    with pytest.raises(UsageError, match="one of them"):
        train.main([*args, "--resume"])
    with pytest.raises(UsageError, match="needs --init_from"):
        train.main([*TINY, "--log_root", str(tmp_path / "logs"), "--critic_warmup", "1"])
    with pytest.raises(UsageError, match="no such file"):
        train.main([*TINY, "--log_root", str(tmp_path / "logs"), "--init_from", str(tmp_path / "missing.pt")])
    with pytest.raises(CheckpointMismatchError):
        train.main([*args, "--set", "sim.grid_res=10"])


def test_max_minutes_stops_after_the_first_iteration_and_saves_it(tmp_path, capsys):
    log_dir = train.main([*TINY, "--max_iterations", "50", "--max_minutes", "0", "--log_root", str(tmp_path)])
    saved = sorted(f for f in os.listdir(log_dir) if f.startswith("model_"))
    assert saved == ["model_1.pt"]
    assert torch.load(os.path.join(log_dir, "model_1.pt"), weights_only=True)["iter"] == 0
    assert "Stopped after iteration 1" in capsys.readouterr().out


def test_snapshots_follow_iterations_done(tmp_path):
    """save_interval=2 over 5 iterations: model_2, model_4 and the final model_5, each holding its own iteration
    (rsl-rl alone would save after 1, 3 and 5 iterations done); the checkpoint records save_interval=2."""
    log_dir = train.main([*TINY, "--max_iterations", "5", "--set", "save_interval=2", "--log_root", str(tmp_path)])
    saved = sorted(f for f in os.listdir(log_dir) if f.startswith("model_"))
    assert saved == ["model_2.pt", "model_4.pt", "model_5.pt"]
    data = {f: torch.load(os.path.join(log_dir, f), weights_only=True) for f in saved}
    assert [data[f]["iter"] for f in saved] == [1, 3, 4]
    assert [adam_steps(os.path.join(log_dir, f)) for f in saved] == [{n * UPDATES_PER_ITERATION} for n in (2, 4, 5)]
    assert data["model_5.pt"]["infos"]["train_cfg"]["save_interval"] == 2


def test_torchrun_two_cpu_ranks_over_gloo(tmp_path):
    """rsl-rl's multi-process path with CPU ranks (gloo): both ranks step their own envs, rank 0 writes the run."""
    import subprocess

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=repo + os.pathsep + os.environ.get("PYTHONPATH", ""), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port=29517",
           os.path.join(repo, "train.py"), *TINY, "--set", "curriculum.enabled=true", "--log_root", str(tmp_path),
           "--run_name", "ddp"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "4 envs per rank x 2 ranks" in out.stdout
    runs = os.listdir(os.path.join(tmp_path, "nbv_houses"))
    assert len(runs) == 1 and runs[0].endswith("_ddp")
    saved = torch.load(os.path.join(tmp_path, "nbv_houses", runs[0], "model_2.pt"), weights_only=True)
    assert saved["iter"] == 1 and saved["infos"]["train_cfg"]["multi_gpu"]["world_size"] == 2
    levels = saved["curriculum_state_dict"]  # both ranks' envs, rank 0's first
    assert levels["world_size"] == 2 and levels["levels"].shape == (8,)


def test_each_rank_resumes_its_own_curriculum_levels():
    from gennbv_warp.tasks.runner import rank_levels

    state = {"levels": torch.arange(8), "world_size": 2}
    assert rank_levels(state, 1, 2, 4)["levels"].tolist() == [4, 5, 6, 7]
    assert rank_levels(state, 0, 2, 4)["levels"].tolist() == [0, 1, 2, 3]
    assert rank_levels(state, 0, 4, 2) is state and rank_levels(state, 0, 1, 8) is state  # another layout: as saved
    single = {"levels": torch.arange(4)}  # a one-process run's: every rank draws from it
    assert rank_levels(single, 1, 2, 4) is single


def test_overrides_go_to_the_task_or_the_runner_and_bad_items_are_refused():
    from gennbv_warp.tasks import RunnerCfg, get_task_cfg
    from gennbv_warp.tasks.config import apply_overrides

    task_cfg, runner_cfg = get_task_cfg("nbv_houses"), RunnerCfg()
    apply_overrides(task_cfg, runner_cfg, ["sim.res=16", "curriculum.enabled=true", "algorithm.learning_rate=1e-4",
                                           "policy.std_max=0.3"])
    assert task_cfg.sim.res == 16 and task_cfg.curriculum.enabled
    assert runner_cfg.algorithm.learning_rate == 1e-4 and runner_cfg.policy.std_max == 0.3
    with pytest.raises(ValueError, match="KEY=VALUE"):
        apply_overrides(task_cfg, runner_cfg, ["sim.res"])
    with pytest.raises(KeyError):
        apply_overrides(task_cfg, runner_cfg, ["sim.nope=1"])
    from gennbv_warp.cli import UsageError, check_settings

    apply_overrides(task_cfg, runner_cfg, ["algorithm.schedule=adaptve"])  # rsl-rl would run it as "fixed"
    with pytest.raises(UsageError, match="algorithm.schedule='adaptve': must be one of fixed, adaptive"):
        check_settings(task_cfg, runner_cfg)


@pytest.mark.parametrize("item, named", [
    ("sim.grid_res=3", "policy.grid_kernels=[2, 2] with sim.grid_res=3"),
    ("policy.frame_kernels=[2,2]", "kernel 2 of conv layer 1 must be >= 3"),
    ("policy.grid_channels=[0,16]", "policy.grid_channels=[0, 16]"),
    ("policy.hidden_dims=[]", "policy.hidden_dims=[]"),
    ("policy.std_max=0", "policy.std_max=0"),
    ("logger=foo", "logger='foo': must be one of tensorboard, wandb"),
    ("torch_compile_mode=fast", "torch_compile_mode='fast'"),
    ("curriculum.max_init_level=-1", "curriculum.max_init_level=-1"),
    ("env.eval_views=5", "env.eval_views=5: the evaluation's view budget"),
])
def test_settings_the_network_or_torch_cannot_take_are_refused(item, named):
    """Each of these used to pass ``--set`` and end in a traceback while the network or the logger was built."""
    from gennbv_warp.cli import UsageError, check_settings
    from gennbv_warp.tasks import RunnerCfg, get_task_cfg
    from gennbv_warp.tasks.config import apply_overrides

    task_cfg, runner_cfg = get_task_cfg("nbv_houses"), RunnerCfg()
    check_settings(task_cfg, runner_cfg)  # the defaults pass
    apply_overrides(task_cfg, runner_cfg, [item])
    with pytest.raises(UsageError, match=re.escape(named)):
        check_settings(task_cfg, runner_cfg)


def test_the_conv_size_rule_is_torchs():
    """``model.conv_problem`` refuses exactly the input sizes and kernels for which the encoder's layers fail in
    torch (grids of 1-9 cells, kernels 1-5, both encoders' strides)."""
    import torch.nn as nn

    from gennbv_warp.policies.model import FrameEncoder, GridEncoder, _conv_stack, conv_problem

    for strides in (GridEncoder.strides, FrameEncoder.strides):
        for size in range(1, 10):
            for kernels in [(a, b) for a in range(1, 6) for b in range(1, 6)]:
                try:
                    _conv_stack(nn.Conv2d, 1, (2, 2), kernels, strides, "elu")(torch.zeros(1, 1, size, size))
                    builds = True
                except RuntimeError:
                    builds = False
                assert (conv_problem(size, kernels, strides) is None) == builds, (strides, size, kernels)


def test_the_rsl_rl_internals_this_package_relies_on_exist():
    """Private parts of rsl-rl read or overridden in tasks/runner.py: a renaming in a newer version fails here."""
    import inspect

    from rsl_rl.algorithms import PPO
    from rsl_rl.runners import OnPolicyRunner
    from rsl_rl.utils.logger import Logger

    assert "self._raw_critic = self.critic" in inspect.getsource(PPO.__init__)
    assert "self._configure_multi_gpu()" in inspect.getsource(OnPolicyRunner.__init__)
    assert "self._store_code_state()" in inspect.getsource(Logger)
    assert "self.git_status_repos" in inspect.getsource(Logger.__init__)
    assert {"ep_extras", "rewbuffer"} <= set(inspect.getsource(Logger.__init__).replace("self.", " ").split())


def test_learning_check_script_runs_in_the_task_frame(tmp_path):
    """scripts/learning_check.py at a tiny budget: it trains, then scores the mean action, the sampled actions and
    random actions, all in the task's own (orbit) frame, and writes its JSON; its exit code says whether PPO beat
    random. (The random and sampled policies once failed evaluate's frame check, named like box-frame planners.)"""
    import importlib.util
    import json

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location("learning_check", os.path.join(root, "scripts", "learning_check.py"))
    check = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(check)
    out = tmp_path / "check.json"
    rc = check.main(["--iterations", "1", "--num_envs", "4", "--scenes", "2", "--views", "2", "--episodes", "1",
                     "--log_dir", str(tmp_path / "run"), "--json", str(out)])
    r = json.loads(out.read_text())
    assert rc == (0 if r["ppo_beats_random"] else 1)
    for name in ("ppo", "ppo_sampled", "random"):
        assert 0.0 < r[name]["final_coverage"] <= 1.0 and len(r[name]["per_scene_final_coverage"]) == 2
