"""play.py end to end on a folder of two meshes, 3 views: the JSON schema and its consistency, the plot, the replay,
seeding, and a checkpoint policy (a 1-iteration train.py run)."""

import json
import math
import os
import re
import sys

import numpy as np
import pytest
import torch
import trimesh

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import play  # noqa: E402

MEAN_KEYS = {"auc", "final_coverage", "scan_auc", "scan_final_coverage", "surface_coverage", "accuracy_cm",
             "collisions", "nonfinite_actions"}
SCENE_KEYS = MEAN_KEYS | {"name", "coverage_curve", "scan_coverage_curve"}
SMALL = ["--views", "3", "--no_progress"]


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    a = trimesh.creation.box(extents=(6, 6, 5))
    a.apply_translation((0, 0, 2.5))
    b = trimesh.creation.cylinder(radius=3.0, height=6.0, sections=24)
    b.apply_translation((0, 0, 3.0))
    a.export(d / "block.obj")
    b.export(d / "tower.obj")
    return str(d)


pytestmark = pytest.mark.usefixtures("shared_scene_cache")


def check_schema(d, policy, views, num_scenes):
    assert set(d) == {"policy", "checkpoint", "views", "ms_per_step", "scenes", "mean"}
    assert d["ms_per_step"] > 0
    assert d["policy"] == policy and d["views"] == views and len(d["scenes"]) == num_scenes
    for s in d["scenes"]:
        assert set(s) == SCENE_KEYS
        curve = np.array(s["coverage_curve"])
        assert curve.shape == (views,) and ((curve >= 0) & (curve <= 1)).all()
        assert s["auc"] == pytest.approx(curve.mean()) and s["final_coverage"] == pytest.approx(curve[-1])
        scan = np.array(s["scan_coverage_curve"])
        assert scan.shape == (views,) and np.all(scan >= curve) and np.all(np.diff(scan) >= 0) and scan[-1] <= 1
        assert s["scan_auc"] == pytest.approx(scan.mean()) and s["scan_final_coverage"] == pytest.approx(scan[-1])
        assert 0 <= s["surface_coverage"] <= 1 and s["collisions"] >= 0
        assert s["accuracy_cm"] is None or s["accuracy_cm"] > 0
    assert set(d["mean"]) == MEAN_KEYS
    for k in ("auc", "final_coverage", "scan_auc", "scan_final_coverage", "surface_coverage", "collisions"):
        assert d["mean"][k] == pytest.approx(np.mean([s[k] for s in d["scenes"]]))


def test_baseline_end_to_end(mesh_dir, tmp_path, capsys):
    js, png, rrd = tmp_path / "r.json", tmp_path / "c.png", tmp_path / "r.rrd"
    out = play.main(["--policy", "uniform_hemisphere", "--scenes", mesh_dir, *SMALL, "--json", str(js),
                     "--plot", str(png), "--rrd", str(rrd), "--record_envs", "1"])
    text = capsys.readouterr().out
    assert "Mean AUC" in text and "FCR" in text and "mean" in text and "block" in text and "tower" in text
    with open(js) as f:
        d = json.load(f)
    assert d == json.loads(json.dumps(out))
    check_schema(d, "uniform_hemisphere", 3, 2)
    assert d["checkpoint"] is None
    assert all(s["accuracy_cm"] is not None for s in d["scenes"])  # both buildings are seen
    assert png.stat().st_size > 1000 and rrd.stat().st_size > 1000

    # two episodes per scene, the random baseline: reproducible with --seed, different with another seed
    runs = [play.main(["--policy", "random", "--scenes", mesh_dir, *SMALL, "--episodes", "2", "--seed", str(s)])
            for s in (1, 1, 2)]
    for r in runs:
        check_schema(r, "random", 3, 2)
        r.pop("ms_per_step")  # a wall time
    assert runs[0] == runs[1]
    assert runs[0]["scenes"][0]["coverage_curve"] != runs[2]["scenes"][0]["coverage_curve"]
    # --compare adds earlier runs to the plot
    play.main(["--policy", "random_hemisphere", "--scenes", mesh_dir, *SMALL, "--plot", str(tmp_path / "2.png"),
               "--compare", str(js)])
    assert (tmp_path / "2.png").stat().st_size > 1000


def test_checkpoint_end_to_end(mesh_dir, tmp_path):
    import train

    run = train.main(["--num_envs", "2", "--max_iterations", "1", "--num_scenes", "1", "--device", "cpu",
                      "--log_root", str(tmp_path / "logs"), "--set", "sim.res=16", "--set", "sim.obs_res=16",
                      "--set", "sim.grid_res=8", "--set", "num_steps_per_env=2", "--set", "env.max_episode_length=4",
                      "--set", "policy.hidden_dims=[32, 32]", "--set", "policy.embed_dim=32",
                      "--set", "algorithm.num_mini_batches=1", "--set", "algorithm.num_learning_epochs=1"])
    ckpt = os.path.join(run, "model_1.pt")
    js = tmp_path / "c.json"
    out = play.main(["--checkpoint", ckpt, "--scenes", mesh_dir, *SMALL, "--json", str(js)])
    check_schema(out, "learned", 3, 2)
    assert out["checkpoint"] == ckpt
    # the mean action is deterministic: the same run twice gives the same curves
    again = play.main(["--checkpoint", ckpt, "--scenes", mesh_dir, *SMALL, "--seed", "5"])
    assert [s["coverage_curve"] for s in again["scenes"]] == [s["coverage_curve"] for s in out["scenes"]]
    assert not math.isnan(out["mean"]["auc"]) and out["mean"]["nonfinite_actions"] == 0
    # a run folder stands for its newest model
    assert play.main(["--checkpoint", run, "--scenes", mesh_dir, *SMALL])["checkpoint"] == ckpt
    # --res: the checkpoint's own camera is accepted, another one refused in one line
    same = play.main(["--checkpoint", ckpt, "--scenes", mesh_dir, *SMALL, "--res", "16"])
    assert [s["coverage_curve"] for s in same["scenes"]] == [s["coverage_curve"] for s in out["scenes"]]
    from gennbv_warp.cli import UsageError

    with pytest.raises(UsageError, match="--res 32: this checkpoint was trained with a 16"):
        play.main(["--checkpoint", ckpt, "--scenes", mesh_dir, *SMALL, "--res", "32"])
    from gennbv_warp import evaluate

    with pytest.raises(UsageError, match="--res 32: this checkpoint"):  # baselines at 32, the checkpoint at 16
        evaluate.main(["--policies", "orbit", "--checkpoint", ckpt, "--scenes", mesh_dir, "--views", "3", "--res",
                       "32", "--out", str(tmp_path / "ev")])


def test_res_gives_the_baselines_that_camera(mesh_dir):
    """--res N renders the baselines' views at N x N: the curves are those of the same policy on a task built with
    sim.res = N, and differ from the default camera's."""
    from gennbv_warp.evaluate import evaluate
    from gennbv_warp.policies import make_policy
    from gennbv_warp.scenes import load_scenes
    from gennbv_warp.tasks import make_task

    out = play.main(["--policy", "uniform_hemisphere", "--scenes", mesh_dir, *SMALL, "--res", "12"])
    scenes = load_scenes(mesh_dir)
    env = make_task("nbv_houses", actions={"mode": "box"}, scenes=scenes, eval_views=3, sim={"res": 12})
    assert env.sim.depth.shape[-1] == 12
    ref = evaluate(env, make_policy("uniform_hemisphere", views=3), 3, progress=False)
    np.testing.assert_allclose([s["coverage_curve"] for s in out["scenes"]], ref.curves, atol=1e-6)
    default = play.main(["--policy", "uniform_hemisphere", "--scenes", mesh_dir, *SMALL])
    assert [s["coverage_curve"] for s in default["scenes"]] != [s["coverage_curve"] for s in out["scenes"]]


def test_bad_arguments():
    from gennbv_warp.cli import UsageError

    with pytest.raises(SystemExit):
        play.main(["--policy", "nope"])
    with pytest.raises(SystemExit):
        play.main(["--policy", "random", "--checkpoint", "x.pt"])  # one or the other
    with pytest.raises(UsageError, match="no such file"):
        play.main(["--checkpoint", "/no/such/model.pt"])
    # each refused before any scene is loaded or episode run (a wrong one would need it: no such split)
    for extra, reason in [(["--task", "nope"], "--task nope: no such task; registered: nbv_houses"),
                          (["--serve", "--spawn"], "--serve and --spawn exclude each other"),
                          (["--compare", "/no/such.json"], "--compare /no/such.json: no such file"),
                          (["--device", "tpu"], "--device tpu: expected cuda, cuda:<i> or cpu")]:
        with pytest.raises(UsageError, match=re.escape(reason)):
            play.main(["--policy", "random", "--scenes", "no-such-split", *extra])
    if not torch.cuda.is_available():
        with pytest.raises(UsageError, match="--device cuda: CUDA is not available here"):
            play.main(["--policy", "random", "--scenes", "no-such-split", "--device", "cuda"])


def test_output_files_are_checked_before_any_scene_is_loaded(tmp_path, capsys):
    """--json, --plot (and the file it writes: .png added to a name without a suffix) and --rrd that name a folder or
    lie under a file, a --plot suffix matplotlib cannot write, and --record_envs with nothing recording are refused
    in one line before a scene is loaded (no such split here), not after the evaluation."""
    from gennbv_warp.cli import UsageError, run_cli

    (tmp_path / "file").write_text("x")
    (tmp_path / "c.png").mkdir()
    d, f = str(tmp_path), str(tmp_path / "file")
    for extra, reason in [(["--json", d], f"--json {d}: names a folder, not a file to write"),
                          (["--json", f"{d}/new/"], f"--json {d}/new/: names a folder"),
                          (["--json", f"{f}/r.json"], f"--json {f}/r.json: {f} is a file, not a folder"),
                          (["--plot", d], f"--plot {d}: names a folder"),
                          (["--plot", f"{d}/c"], f"--plot {d}/c.png: names a folder"),
                          (["--plot", f"{d}/c.v1"], f"--plot {d}/c.v1: '.v1' is not an image format matplotlib"),
                          (["--rrd", d], f"--rrd {d}: names a folder"),
                          (["--rrd", f"{f}/a/r.rrd"], f"--rrd {f}/a/r.rrd: {f} is a file, not a folder"),
                          (["--record_envs", "1"], "--record_envs goes with --rrd, --spawn or --serve")]:
        with pytest.raises(UsageError, match="^" + re.escape(reason)):
            play.main(["--policy", "random", "--scenes", "no-such-split", *extra])
    capsys.readouterr()
    assert run_cli(play.main, "play.py", ["--policy", "random", "--scenes", "no-such-split", "--json", d]) == 2
    assert capsys.readouterr().err == f"play.py: error: --json {d}: names a folder, not a file to write\n"


def test_outputs_go_into_new_folders_and_the_plot_line_names_the_file_written(mesh_dir, tmp_path, capsys):
    """--json, --plot and --rrd into folders that do not exist yet create them; --plot without a suffix writes (and
    says it wrote) NAME.png."""
    new = tmp_path / "new" / "deep"
    play.main(["--policy", "random", "--scenes", mesh_dir, "--num_scenes", "1", *SMALL, "--json", str(new / "r.json"),
               "--plot", str(new / "curves"), "--rrd", str(new / "rec" / "r.rrd")])
    lines = capsys.readouterr().out.splitlines()
    assert f"wrote {new / 'curves.png'}" in lines and (new / "curves.png").stat().st_size > 1000
    assert not (new / "curves").exists() and (new / "r.json").is_file()
    assert (new / "rec" / "r.rrd").stat().st_size > 1000


def test_a_baselines_warning_is_one_line_naming_the_policy_chosen(mesh_dir):
    """The command line shows the project's warnings as one line ``warning: <message>`` (no file, line or source), and
    info_gain's "cannot hold a hemisphere" names info_gain, not the random_hemisphere sampler inside it; other
    packages' warnings keep Python's format."""
    import subprocess
    import warnings

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run([sys.executable, os.path.join(root, "play.py"), "--policy", "info_gain", "--scenes", mesh_dir,
                           "--views", "1", "--greedy_candidates", "4", "--no_progress"],
                          capture_output=True, text=True, timeout=300, cwd=root)
    assert proc.returncode == 0, proc.stderr
    held = [line for line in proc.stderr.splitlines() if "cannot hold" in line]
    assert len(held) == 1 and held[0].startswith("warning: info_gain: the pose box cannot hold a hemisphere"), held
    assert "UserWarning" not in proc.stderr and "_reset_hemisphere" not in proc.stderr
    args = ("m", UserWarning, "/elsewhere/x.py", 3, "src")
    assert play.warning_line(*args) == warnings.formatwarning(*args)


def test_help_gives_each_default_once(capsys):
    with pytest.raises(SystemExit):
        play.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: None)" not in text and "(default: False)" not in text
    assert "or nbv_houses) (default" not in text and "(default: houses-test)" in text
    assert "--up {auto,y,z}" in text


def test_evaluate_without_views_takes_the_tasks_budget(mesh_dir):
    """The documented default: ``evaluate(env, policy)`` runs ``env.cfg.env.eval_views`` views."""
    from gennbv_warp.evaluate import build_eval_task, evaluate
    from gennbv_warp.policies import make_policy
    from gennbv_warp.scenes import load_scenes

    env = build_eval_task(load_scenes(mesh_dir, count=1), views=2)
    result = evaluate(env, make_policy("random", seed=0), progress=False)
    assert result.views == 2 and result.curves.shape == (1, 2)


def test_shipped_checkpoint_reproduces_the_published_curve():
    """checkpoints/nbv_houses.pt plays offline on the CPU and retraces README Table 1's first houses-test episode."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    ckpt = os.path.join(root, "checkpoints", "nbv_houses.pt")
    assert os.path.getsize(ckpt) <= 10 * 2**20
    with open(os.path.join(root, "docs", "results", "houses-test_30", "nbv_houses.json")) as f:
        published = json.load(f)["scenes"][0]
    out = play.main(["--checkpoint", ckpt, "--scenes", "houses-test", "--num_scenes", "1", "--views", "6",
                     "--no_progress"])
    check_schema(out, "learned", 6, 1)
    assert out["scenes"][0]["name"] == published["name"]
    for key in ("coverage_curve", "scan_coverage_curve"):
        np.testing.assert_allclose(out["scenes"][0][key], published[key][:6], atol=0.01)


def test_a_rejected_move_is_followed_by_a_sample_of_the_policy_not_its_mean_again():
    """LearnedPolicy.act: envs whose last move was rejected (sim.collided) get torch.normal(mean, std) of the actor's
    Gaussian (the same global seed), the others its mean."""
    import torch
    from tensordict import TensorDict

    from gennbv_warp.policies.learned import LearnedPolicy

    ckpt = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "checkpoints", "nbv_houses.pt")
    policy = LearnedPolicy.from_checkpoint(ckpt)
    torch.manual_seed(1)
    obs = TensorDict({g: torch.rand(3, *shape) for g, shape in policy.obs_shapes.items()}, batch_size=[3])
    env = type("Env", (), {"sim": type("Sim", (), {"collided": torch.tensor([0, 1, 0], dtype=torch.int32)})(),
                           "device": "cpu", "actions_to_poses": staticmethod(lambda a: a)})()
    with torch.no_grad():
        mean = policy.model(obs)
        std = policy.model.distribution.log_std_param.exp()
    torch.manual_seed(7)
    acted = policy.act(env, obs)
    torch.manual_seed(7)
    sample = torch.normal(mean, std.expand_as(mean))
    torch.testing.assert_close(acted[[0, 2]], mean[[0, 2]], rtol=0, atol=0)
    torch.testing.assert_close(acted[1], sample[1])
    assert (acted[1] - mean[1]).abs().max() > 1e-3
    env.sim.collided = torch.zeros(3, dtype=torch.int32)
    torch.testing.assert_close(policy.act(env, obs), mean, rtol=0, atol=0)


def test_frame_of_moves_greedy_orbit_in_a_checkpoints_frame(mesh_dir):
    """--frame_of CHECKPOINT: greedy_orbit moves in the shipped checkpoint's frame (90° steps along 4 arc points), as
    in a task built from that checkpoint's config, and not as in the default frame (45° straight steps)."""
    from gennbv_warp.cli import UsageError
    from gennbv_warp.evaluate import build_eval_task, evaluate, load_learned
    from gennbv_warp.tasks import set_seed
    from gennbv_warp.policies import make_policy
    from gennbv_warp.scenes import load_scenes

    ckpt = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "checkpoints", "nbv_houses.pt")
    args = ["--policy", "greedy_orbit", "--scenes", mesh_dir, *SMALL, "--greedy_candidates", "4"]
    framed = play.main([*args, "--frame_of", ckpt])
    assert framed.pop("frame_of") == ckpt
    check_schema(framed, "greedy_orbit", 3, 2)
    set_seed(0)
    _, ref = load_learned(ckpt, "cpu")
    assert ref.task_cfg["actions"]["orbit_step"] == pytest.approx(math.pi / 2)
    assert ref.task_cfg["sim"]["move_waypoints"] == 4
    env = build_eval_task(load_scenes(mesh_dir), 3, 1, ref.task_name, "cpu", task_cfg=ref.task_cfg)
    direct = evaluate(env, make_policy("greedy_orbit", candidates=4, seed=0), 3, progress=False).to_json()
    own = play.main(args)
    for s, d, o in zip(framed["scenes"], direct["scenes"], own["scenes"]):
        assert s["scan_coverage_curve"] == pytest.approx(d["scan_coverage_curve"])
    assert any(s["scan_coverage_curve"] != pytest.approx(o["scan_coverage_curve"])
               for s, o in zip(framed["scenes"], own["scenes"]))
    with pytest.raises(UsageError, match="greedy places absolute poses in the box"):
        play.main(["--policy", "greedy", "--scenes", mesh_dir, *SMALL, "--frame_of", ckpt])
    with pytest.raises(UsageError, match="--frame_of goes with --policy greedy_orbit"):
        play.main(["--checkpoint", ckpt, "--scenes", mesh_dir, *SMALL, "--frame_of", ckpt])


def test_greedy_orbit_plays_in_the_orbit_frame(mesh_dir, tmp_path):
    """play.py and evaluate build greedy_orbit's task in the orbit frame (the box planners' stays the box): both run,
    with no rejected move, and evaluate's two planners land in one comparison."""
    out = play.main(["--policy", "greedy_orbit", "--scenes", mesh_dir, *SMALL, "--greedy_candidates", "4"])
    check_schema(out, "greedy_orbit", 3, 2)
    assert out["mean"]["collisions"] == 0
    from gennbv_warp import evaluate

    results = evaluate.main(["--policies", "greedy", "greedy_orbit", "--scenes", mesh_dir, "--views", "3",
                             "--greedy_candidates", "4", "--out", str(tmp_path / "ev")])
    assert [r.policy for r in results] == ["greedy", "greedy_orbit"]
    assert (tmp_path / "ev" / "greedy_orbit.json").is_file()


def test_compared_curves_that_share_a_label_are_drawn_apart_with_one_warning_line(mesh_dir, tmp_path, capsys,
                                                                                   monkeypatch):
    """Two earlier ``random`` runs (other seeds) and this one: three lines ``random``, ``random #2``, ``random #3``,
    and one line on stderr saying which file is which (a dict keyed by label kept one curve)."""
    from gennbv_warp import evaluate

    runs = [tmp_path / "s1.json", tmp_path / "s2.json"]
    for seed, js in enumerate(runs, 1):
        play.main(["--policy", "random", "--scenes", mesh_dir, "--num_scenes", "1", *SMALL, "--seed", str(seed),
                   "--json", str(js)])
    drawn = {}
    monkeypatch.setattr(evaluate, "plot_curves", lambda curves, path, **k: drawn.update(curves) or path)
    capsys.readouterr()
    play.main(["--policy", "random", "--scenes", mesh_dir, "--num_scenes", "1", *SMALL, "--plot",
               str(tmp_path / "c.png"), "--compare", *map(str, runs)])
    assert list(drawn) == ["random", "random #2", "random #3"]
    warned = [line for line in capsys.readouterr().err.splitlines() if "share a label" in line]
    assert warned == [f"warning: --plot: curves share a label; drawn as {runs[0]} as 'random', {runs[1]} as "
                      "'random #2', this run as 'random #3'"]


@pytest.mark.parametrize("extra, reason", [
    (["--json", "/proc/x.json"], "--json /proc/x.json: cannot write in /proc"),
    (["--json", "/sys/x.json"], "--json /sys/x.json: cannot write in /sys"),
    (["--plot", "/proc/x.png"], "--plot /proc/x.png: cannot write in /proc"),
    (["--rrd", "/proc/x.rrd"], "--rrd /proc/x.rrd: cannot write in /proc"),
    (["--json", "X.rrd", "--rrd", "X.rrd"], "--json and --rrd both write X.rrd"),
    (["--json", "same.png", "--plot", "same.png"], "--json and --plot both write same.png"),
    (["--json", "same.png", "--plot", "same"], "--json and --plot both write same.png"),  # .png added to --plot
])
def test_outputs_that_cannot_be_written_or_meet_are_refused_before_any_scene_is_loaded(extra, reason):
    """A place where no file can be made (a probe file, not the permissions: root passes those) and two outputs on one
    file are refused in one line up front (no such split here), not with a traceback after the evaluation."""
    from gennbv_warp.cli import UsageError

    with pytest.raises(UsageError, match="^" + re.escape(reason)):
        play.main(["--policy", "random", "--scenes", "no-such-split", *extra])


def test_compare_files_are_checked_before_any_scene_is_loaded(tmp_path, capsys):
    """A --compare file that is not UTF-8 JSON, a JSON without a policy, a JSON list, and --compare without --plot:
    one line naming the file (or the flags) before the evaluation, exit code 2."""
    from gennbv_warp.cli import UsageError, run_cli

    (tmp_path / "bin.json").write_bytes(b"\x89PNG\xa6\x00\x01")
    (tmp_path / "nopolicy.json").write_text(json.dumps({"scenes": [{"coverage_curve": [0.1]}]}))
    (tmp_path / "list.json").write_text("[1, 2]")
    plot = ["--plot", str(tmp_path / "c.png")]
    for name, reason in [("bin.json", "cannot read it as JSON"), ("nopolicy.json", "not a play.py --json record"),
                         ("list.json", "not a play.py --json record")]:
        path = str(tmp_path / name)
        with pytest.raises(UsageError, match="^" + re.escape(f"--compare {path}: {reason}")):
            play.main(["--policy", "random", "--scenes", "no-such-split", *plot, "--compare", path])
    capsys.readouterr()
    args = ["--policy", "random", "--scenes", "no-such-split", *plot, "--compare", str(tmp_path / "list.json")]
    assert run_cli(play.main, "play.py", args) == 2
    assert capsys.readouterr().err.count("\n") == 1
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"policy": "random", "scenes": [{"coverage_curve": [0.1, 0.2]}]}))
    with pytest.raises(UsageError, match="^--compare goes with --plot"):
        play.main(["--policy", "random", "--scenes", "no-such-split", "--compare", str(good)])
