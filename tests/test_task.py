"""The NBV task: action mapping and sanitizing, observations, rewards, terminations, resets, eval mode, registry.

References are computed independently: hand-written box maps, a brute-force nearest-bin search, voxel centres from
the grid definition, and the simulator's own coverage / collision values read around each step.
"""

import copy
import dataclasses
import math
import re

import numpy as np
import pytest
import torch
import trimesh

from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.tasks import NBVTask, RunnerCfg, cfg_to_dict, get_task_cfg, make_task, set_by_path

# GenNBV's absolute box frame unless a test says otherwise (the task's default is the orbit frame)
SMALL = {"sim": {"res": 16, "obs_res": 16, "grid_res": 8}, "env": {"max_episode_length": 6}, "actions": {"mode": "box"}}
HIGH = (0.5, 0.0, 1.0, -0.5, 1.0)  # x = 4.7 m, z = 9.45 m above the boxes, 45 deg down towards -x: never collides


@pytest.fixture(scope="module")
def scenes():
    out = []
    for i, (sx, sy, sz) in enumerate([(6.0, 5.0, 4.0), (4.0, 7.0, 5.0), (8.0, 3.0, 3.0)]):
        m = trimesh.creation.box(extents=(sx, sy, sz))
        m.apply_translation((0.0, 0.0, sz / 2))
        out.append(scene_from_trimesh(m, f"box{i}", num_samples=4000))
    return out


def task(scenes, num_envs=4, eval_views=None, **overrides):
    merged = {k: dict(v) for k, v in SMALL.items()}
    for k, v in overrides.items():
        merged.setdefault(k, {}).update(v)
    return make_task("nbv_houses", num_envs=num_envs, scenes=scenes, eval_views=eval_views, **merged)


def high_actions(n):
    return torch.tensor(HIGH).repeat(n, 1)


def test_action_box_maps_ends_and_middle(scenes):
    env = task(scenes)
    s, r = env.cfg.sim, env.cfg.sim.collision_radius + env.cfg.actions.margin
    lo = np.array([s.pose_lo[0] + r, s.pose_lo[1] + r, s.pose_lo[2] + r, -math.pi / 2, -math.pi])
    hi = np.array([s.pose_hi[0] - r, s.pose_hi[1] - r, s.pose_hi[2] - r, math.pi / 2, math.pi])
    a = torch.tensor([[-1.0] * 5, [1.0] * 5, [0.0] * 5, [0.5, -0.5, 0.25, 0.0, -0.75]])
    expected = lo + (a.numpy() + 1) / 2 * (hi - lo)
    np.testing.assert_allclose(env.actions_to_poses(a).numpy(), expected, atol=1e-5)
    assert 18.5 < hi[0] - lo[0] < 20.0 and 8.5 < hi[2] - lo[2] < 10.0  # "about 20 x 20 x 10 m"
    # round trip, and yaw wraps around the circle
    np.testing.assert_allclose(env.poses_to_actions(env.actions_to_poses(a[3:])).numpy(), a[3:].numpy(), atol=1e-5)
    pose = torch.tensor([[0.0, 0.0, 5.0, 0.0, math.pi + 0.3]])
    back = env.actions_to_poses(env.poses_to_actions(pose))
    assert abs(back[0, 4].item() - (-math.pi + 0.3)) < 1e-5


def test_discrete_variant_snaps_to_nearest_bin(scenes):
    env = task(scenes, actions={"discrete": True, "bins_per_dim": (10, 10, 10, 7, 12)})
    a = torch.rand(200, 5, generator=torch.Generator().manual_seed(0)) * 2 - 1
    snapped = env.snap_actions(a).numpy()
    for d, b in enumerate((10, 10, 10, 7, 12)):
        if d < 4:
            values = np.linspace(-1, 1, b)
            ref = values[np.abs(a[:, d].numpy()[:, None] - values[None]).argmin(1)]
        else:  # circular: -1 and +1 are the same yaw
            values = -1 + 2 * np.arange(b) / b
            diff = np.abs(a[:, d].numpy()[:, None] - values[None])
            ref = values[np.minimum(diff, 2 - diff).argmin(1)]
        np.testing.assert_allclose(snapped[:, d], ref, atol=1e-6)
    pitches = env.actions_to_poses(a)[:, 3].numpy()
    np.testing.assert_allclose(np.sort(np.unique(np.round(np.degrees(pitches), 3))), np.arange(-90, 91, 30), atol=1e-3)


def test_nan_inf_and_out_of_range_actions_are_sanitized_and_counted(scenes):
    env = task(scenes)
    env.reset()
    start = env.poses_to_actions(env.sim.poses).clone()
    a = high_actions(4)
    a[0, 0] = float("nan")
    a[1, 1] = float("inf")
    a[2, 3] = -float("inf")
    a[3, 4] = 3.0
    _, _, _, extras = env.step(a)
    assert extras["log"]["Actions/nonfinite_envs"].item() == 3
    assert extras["log"]["Actions/out_of_range"].item() == pytest.approx(1 / 20)
    assert env.actions[0, 0].item() == pytest.approx(start[0, 0].item())  # NaN: the camera stays on that axis
    assert env.actions[1, 1].item() == 1.0 and env.actions[2, 3].item() == -1.0 and env.actions[3, 4].item() == 1.0
    assert torch.isfinite(env.sim.poses).all() and env.nonfinite_actions_total.item() == 3


def test_observations_grid_frames_and_pose_history(scenes):
    env = task(scenes)
    obs = env.reset()
    r = env.cfg.sim.grid_res
    assert obs["grid"].shape == (4, 4, r, r, r) and obs["frames"].shape == (4, 2, 16, 16)
    assert obs["poses"].shape == (4, env.cfg.env.max_episode_length + 1, 6)
    # channels 1-3: voxel centre x, y, z normalised to [-1, 1], indexed [k, j, i]
    lo, hi = np.array(env.cfg.sim.grid_lo), np.array(env.cfg.sim.grid_hi)
    k, j, i = 2, 5, 7
    centre = lo + (np.array([i, j, k]) + 0.5) * (hi - lo) / r
    np.testing.assert_allclose(obs["grid"][1, 1:, k, j, i].numpy(), (centre - lo) / (hi - lo) * 2 - 1, atol=1e-6)
    for t in range(3):
        obs, _, _, _ = env.step(high_actions(4) * torch.tensor([1.0, 1.0, 1.0, 1.0, 0.3 * t]))
        torch.testing.assert_close(obs["grid"][:, 0], env.sim.occupancy_prob)
        torch.testing.assert_close(obs["frames"], env.sim.frames)
        hist = obs["poses"]
        assert hist[:, : t + 2, 5].eq(1).all() and hist[:, t + 2 :].eq(0).all()
        torch.testing.assert_close(hist[:, t + 1, :5], env.poses_to_actions(env.sim.poses))
    np.testing.assert_allclose(obs["poses"][:, 0, :5].numpy(), env.poses_to_actions(
        torch.tensor(env.cfg.sim.initial_pose).repeat(4, 1)).numpy(), atol=1e-6)


def test_returned_observation_survives_the_next_step(scenes):
    """rsl-rl keeps a reference to the previous observation while the env steps: it must not change."""
    env = task(scenes)
    obs0 = env.reset()
    copy0 = obs0.clone()
    obs1, _, _, _ = env.step(high_actions(4))
    assert not torch.equal(obs1["poses"], copy0["poses"])
    for key in copy0.keys():
        assert torch.equal(obs0[key], copy0[key])


def test_rewards_are_the_scaled_sum_of_named_terms(scenes):
    env = task(scenes)
    env.reset()
    before = env.sim.coverage.clone()
    _, rew, dones, _ = env.step(high_actions(4))
    gain = env.sim.coverage - before
    assert (gain > 0).all() and not dones.any()
    torch.testing.assert_close(rew, 10.0 * gain)
    assert env.reward_names == ["coverage", "collision", "step", "completion", "action_bound"]


def test_scanned_coverage_metric_drives_the_reward(scenes):
    """With sim.coverage_metric = "scanned" the coverage term pays the scanned CR's gain, never negative, while the
    occupancy CR is still computed beside it."""
    env = task(scenes, sim={"coverage_metric": "scanned"}, rewards={"scales": {"step": 0.0}})
    env.reset()
    rng = torch.Generator().manual_seed(0)
    for _ in range(4):
        before = env.sim.scanned_coverage.clone()
        a = high_actions(4)
        a[:, 4] = torch.rand(4, generator=rng) * 2 - 1  # other headings from the same safe height
        _, rew, dones, _ = env.step(a)
        assert not dones.any()
        torch.testing.assert_close(rew, 10.0 * (env.sim.scanned_coverage - before))
        assert (rew >= 0).all() and (env.sim.scanned_coverage >= env.sim.occupancy_coverage).all()


def test_remaining_coverage_pays_the_gain_over_what_was_uncovered(scenes):
    """scales.remaining_coverage pays (c - c_prev) / max(1 - c_prev, remaining_floor): hand-computed from the CRs
    around each step, with the floor reached once c_prev > 1 - floor."""
    env = task(scenes, sim={"coverage_metric": "scanned"},
               rewards={"remaining_floor": 0.6, "scales": {"coverage": 0.0, "step": 0.0, "remaining_coverage": 2.0}})
    env.reset()
    assert env.reward_names == ["collision", "completion", "remaining_coverage", "action_bound"]
    rng = torch.Generator().manual_seed(1)
    floored = 0
    for _ in range(4):
        before = env.sim.scanned_coverage.clone()
        a = high_actions(4)
        a[:, 4] = torch.rand(4, generator=rng) * 2 - 1
        _, rew, dones, _ = env.step(a)
        assert not dones.any()
        left = [max(1.0 - b, 0.6) for b in before.tolist()]
        want = [2.0 * (c - b) / l for c, b, l in zip(env.sim.scanned_coverage.tolist(), before.tolist(), left)]
        torch.testing.assert_close(rew, torch.tensor(want), atol=1e-5, rtol=1e-5)
        floored += sum(b > 0.4 for b in before.tolist())
    assert floored > 0  # the floor was used
    with pytest.raises(ValueError, match="remaining_floor"):
        task(scenes, rewards={"remaining_floor": 0.0})


def test_action_bound_penalizes_the_raw_actions_squared_excess(scenes):
    env = task(scenes, rewards={"scales": {"coverage": 0.0, "action_bound": -0.5}})
    env.reset()
    a = high_actions(4)
    a[1, 0], a[1, 3] = 2.0, -2.5  # excess 1 and 1.5: 1 + 2.25
    a[2, 1], a[2, 4] = float("nan"), float("inf")  # non-finite entries count 0
    a[3, 2] = 1.0  # on the bound: 0
    _, rew, _, _ = env.step(a)
    torch.testing.assert_close(rew, torch.tensor([0.0, -0.5 * 3.25, 0.0, 0.0]))
    torch.testing.assert_close(env.actions[1], torch.tensor([1.0, 0.0, 1.0, -1.0, 1.0]))  # the move is clamped


def test_collision_penalty_ends_the_episode_and_resets(scenes):
    env = task(scenes)
    env.reset()
    a = high_actions(4)
    a[1] = torch.tensor([0.0, 0.0, -0.5, 0.0, 0.0])  # into the box at the centre
    _, rew, dones, extras = env.step(a)
    assert dones.tolist() == [False, True, False, False] and not extras["time_outs"].any()
    assert extras["log"]["Episode/collisions"].tolist() == [1.0]
    assert rew[1].item() == pytest.approx(-5.0 + extras["log"]["Episode_Reward/coverage"].item())
    assert env.episode_length_buf[1].item() == 0 and env.pose_history[1, 1:].eq(0).all()
    torch.testing.assert_close(env.sim.poses[1], torch.tensor(env.cfg.sim.initial_pose, dtype=torch.float32))


def test_a_step_with_resets_waits_on_the_device_once(scenes, monkeypatch):
    """On CUDA a tensor made from host values (``aten::lift_fresh``: ``x[ids] = 0``, ``torch.tensor([...])``) or read
    back to it (``aten::item``) makes the host wait for the device; a training step may do so once, in the
    ``nonzero`` that finds the finished envs. Counted on the CPU, where the profiler sees the same calls. The env id
    and scene checks of ``Simulator.reset`` go through ``torch._assert_async`` (no wait on CUDA); here a recorder
    stands in for it, as the CPU's own reads the value back."""
    from torch.profiler import ProfilerActivity, profile

    asserts = []
    monkeypatch.setattr(torch, "_assert_async", lambda cond, msg="": asserts.append(cond))
    env = task(scenes, num_envs=8, env={"max_episode_length": 3})
    env.reset()
    env.episode_length_buf[:] = torch.arange(8) % 3  # some envs finish at every step
    steps, actions = 6, high_actions(8)
    asserts.clear()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            env.step(actions)
    counts = {e.key: e.count for e in prof.key_averages()}
    assert counts.get("aten::nonzero", 0) == steps
    for waits in ("aten::lift_fresh", "aten::item", "aten::_local_scalar_dense", "aten::_unique2"):
        assert counts.get(waits, 0) == 0, waits
    assert len(asserts) == 2 * steps and all(bool(c) for c in asserts)  # ids and scenes, per reset, each passed


def test_reset_idx_takes_a_bool_mask_or_ids_and_refuses_anything_else(scenes):
    env = task(scenes, num_envs=3)
    env.reset()
    for _ in range(2):
        env.step(high_actions(3))
    env.reset_idx(torch.tensor([False, False, True]))  # a mask (the dones): env 2, not the indices 0 / 1
    assert env.episode_steps.tolist() == [2, 2, 0]
    env.reset_idx([0])
    env.reset_idx(range(1, 2))
    env.reset_idx([])
    assert env.episode_steps.tolist() == [0, 0, 0]
    env.step(high_actions(3))
    env.reset_idx(np.array([True, False, True]))
    env.reset_idx(np.array([1], dtype=np.int32))
    assert env.episode_steps.tolist() == [0, 0, 0]
    env.step(high_actions(3))
    for bad, why in [(torch.tensor([True, False]), r"as a bool mask must have 3 entries \(one per env\), got \[2\]"),
                     (torch.tensor([1.0]), "must be integer env indices or a bool mask, got dtype torch.float32"),
                     ([3], r"must be in \[0, 3\), got 3\.\.3"),
                     ([-1, 0], r"must be in \[0, 3\), got -1\.\.0"),
                     (torch.tensor([[0, 1]]), r"must be 1-D .*got shape \[1, 2\]"),
                     (1, r"must be 1-D .*got shape \[\]"),
                     ([1, 1], "must not repeat an env, got 2 ids of 1 envs")]:
        with pytest.raises(ValueError, match="^env_ids " + why):
            env.reset_idx(bad)
    assert env.episode_steps.tolist() == [1, 1, 1]  # nothing was reset by a refused call


def test_step_detaches_actions_that_require_grad(scenes):
    env = task(scenes)
    env.reset()
    a = high_actions(4).requires_grad_()
    _, rew, _, _ = env.step(a * 1.0)
    assert not rew.requires_grad and not env.actions.requires_grad
    torch.testing.assert_close(env.actions, a.detach())


def test_step_refuses_a_wrong_action_shape_before_touching_anything(scenes):
    env = task(scenes, rewards={"scales": {"action_bound": -0.1}})
    env.reset()
    env.step(high_actions(4))
    log, poses, length = env.extras["log"], env.sim.poses.clone(), env.episode_length_buf.clone()
    for shape in [(1, 5), (4, 4), (4, 6), (3, 5), (5,), (4, 5, 1)]:
        with pytest.raises(ValueError, match=rf"^actions must be \[N, num_actions\] = \[4, 5\], got "
                                             rf"{re.escape(str(list(shape)))}$"):
            env.step(torch.zeros(shape))
    assert env.extras["log"] is log and env.action_excess.shape == (4,)  # [1, 5] used to resize it to [1]
    assert torch.equal(env.sim.poses, poses) and torch.equal(env.episode_length_buf, length)
    _, rew, _, _ = env.step(high_actions(4).double().numpy())  # an array is taken as torch.as_tensor takes it
    assert rew.shape == (4,) and torch.equal(env.actions, high_actions(4))


def test_a_task_leaves_the_callers_cfg_as_it_was(scenes):
    cfg = get_task_cfg("nbv_houses", **SMALL)
    cfg.env.num_envs, cfg.env.eval_views = 3, 3
    given = copy.deepcopy(cfg)
    evaluation = NBVTask(cfg, scenes)
    assert cfg == given and evaluation.cfg is not cfg
    assert evaluation.cfg.sim.reject_colliding and evaluation.cfg.sim.store_hits  # the task's own copy has them
    assert cfg_to_dict(evaluation.cfg)["domain_rand"]["randomize_scene"] is False  # what a checkpoint records
    cfg.env.eval_views = None
    training = NBVTask(cfg, scenes)  # the same cfg object: none of evaluation mode's settings carried over
    assert not training.eval_mode and not training.sim.cfg.reject_colliding and not training.cfg.sim.store_hits
    assert training.cfg.rewards.terminate_on_collision and training.cfg.domain_rand.randomize_scene


def test_make_task_takes_a_torch_device_and_a_scene_spec(scenes):
    env = make_task("nbv_houses", num_envs=2, scenes=scenes, device=torch.device("cpu"), **SMALL)
    assert env.device == "cpu" and env.sim.poses.device == torch.device("cpu")
    assert env.step(high_actions(2))[1].shape == (2,)
    env = make_task("nbv_houses", num_envs=2, scenes="houses-test", cfg={"scenes": {"count": 1}}, **SMALL)
    assert len(env.scenes) == 1 and env.cfg.scenes.spec == "houses-test"  # loaded as cfg.scenes.spec is
    with pytest.raises(TypeError, match="^scenes must be a list of Scene or a SceneMixture, got the spec 'x'"):
        NBVTask(env.cfg, "x")
    with pytest.raises(TypeError, match=r"got a dict; scene settings go in cfg=\{'scenes': \{'spec': 'd'\}\}"):
        make_task("nbv_mesh_folder", num_envs=1, scenes={"spec": "d"})
    with pytest.raises(ValueError, match=r"needs scenes: pass scenes=\[...\] \(Scene objects\) or scenes=SPEC"):
        make_task("nbv_mesh_folder", num_envs=1)


def test_simulator_reset_checks_scene_ids_in_one_line(scenes):
    env = task(scenes)
    with pytest.raises(ValueError, match=r"scene_ids must be in \[0, 3\)"):
        env.sim.reset([0], scene_ids=[3])
    with pytest.raises(RuntimeError, match="scene_ids out of range"):  # a tensor on the simulator's device
        env.sim.reset(torch.tensor([0]), scene_ids=torch.tensor([-1], dtype=torch.int32))


def test_time_out_logs_final_coverage_and_auc(scenes):
    env = task(scenes, env={"max_episode_length": 3, "send_timeouts": True})
    env.reset()
    c0 = env.sim.coverage.clone()
    curve = []
    yaws = [0.0, 0.5, -0.5]
    for t in range(3):
        _, _, dones, extras = env.step(high_actions(4) * torch.tensor([1, 1, 1, 0.5, yaws[t]]))
        curve.append(env.sim.coverage.clone())
    assert dones.all() and extras["time_outs"].all()
    log = extras["log"]
    final = 3 * log["Episode/auc"] - curve[0] - curve[1]  # the coverage just before the reset
    torch.testing.assert_close(log["Episode/coverage"], final, atol=1e-5, rtol=0)
    torch.testing.assert_close(log["Episode_Reward/coverage"], 10 * (final - c0), atol=1e-4, rtol=0)
    assert log["Episode/length"].tolist() == [3.0] * 4
    # the new episodes start their per-term sums from zero
    assert all(not env.episode_sums[name].any() for name in env.reward_names)


def test_step_penalty_completion_and_zero_scales(scenes):
    env = task(scenes, rewards={"step_penalty_after": 1, "completion_coverage": 2.0})
    env.reset()
    for t in range(3):
        before = env.sim.coverage.clone()
        _, rew, _, _ = env.step(high_actions(4) * torch.tensor([1, 1, 1, 1, 0.5 * t]))
        torch.testing.assert_close(rew, 10.0 * (env.sim.coverage - before) - (0.05 if t >= 1 else 0.0))
    env = task(scenes, rewards={"completion_coverage": 0.0, "scales": {"coverage": 0.0}})
    env.reset()
    _, rew, dones, extras = env.step(high_actions(4))
    assert dones.all() and not extras["time_outs"].any() and torch.allclose(rew, torch.full((4,), 5.0))
    assert "coverage" not in env.reward_names
    cfg = get_task_cfg("nbv_houses", **SMALL)
    cfg.env.num_envs = 2
    cfg.rewards.scales = dataclasses.make_dataclass("Scales", [("curiosity", float, 1.0)])()
    with pytest.raises(AttributeError, match="_reward_curiosity"):
        NBVTask(cfg, scenes)


def test_domain_randomization_per_reset(scenes):
    env = task(scenes, num_envs=64, env={"send_timeouts": True})
    env.reset()
    yaw, scale, sid = env.sim.env_yaw, env.sim.env_scale, env.sim.scene_ids
    assert yaw.min() >= -math.pi and yaw.max() <= math.pi and yaw.std() > 1.0
    assert scale.min() >= 0.9 and scale.max() <= 1.0 and scale.std() > 0.01
    assert set(sid.tolist()) == {0, 1, 2}
    # a replaced episode_length_buf (as rsl-rl's init_at_random_ep_len does) is the one used
    env.episode_length_buf = torch.full((64,), env.max_episode_length - 1, dtype=torch.long)
    before = sid.clone()
    _, _, dones, extras = env.step(high_actions(64))
    assert dones.all() and extras["time_outs"].all()
    assert (env.sim.scene_ids != before).any()
    env = task(scenes, num_envs=4)  # by default a time-out is a true end (the pose history shows the step count)
    env.reset()
    env.episode_length_buf = torch.full((4,), env.max_episode_length - 1, dtype=torch.long)
    _, _, dones, extras = env.step(high_actions(4))
    assert dones.all() and not extras["time_outs"].any()


def test_eval_mode_rejects_collisions_and_does_not_reset(scenes):
    env = task(scenes, num_envs=5, eval_views=3)
    obs = env.reset()
    assert env.sim.env_yaw.abs().max() == 0 and env.sim.env_scale.eq(1).all()
    assert env.sim.scene_ids.tolist() == [0, 1, 2, 0, 1]
    start = env.sim.poses.clone()
    a = high_actions(5)
    a[2] = torch.tensor([0.0, 0.0, -0.5, 0.0, 0.0])
    for t in range(3):
        obs, _, dones, extras = env.step(a)
        assert not extras["time_outs"].any()
        assert dones.all().item() if t == 2 else not dones.any().item()
    torch.testing.assert_close(env.sim.poses[2], start[2])  # the camera stayed
    assert env.collision_count.tolist() == [0, 0, 3, 0, 0] and env.episode_length_buf.eq(3).all()
    assert env.sim.collided[2].item() == 1


def test_ablation_switches_drop_groups(scenes):
    env = task(scenes, observations={"use_frames": False, "use_poses": False})
    assert list(env.reset().keys()) == ["grid"] and env.obs_groups == ["grid"]
    env = task(scenes, observations={"use_grid": False, "grid_dtype": "float16", "pose_history": 4})
    obs = env.reset()
    assert sorted(obs.keys()) == ["frames", "poses"] and obs["poses"].shape[1] == 4
    env = task(scenes, observations={"grid_dtype": "bfloat16"})
    assert env.reset()["grid"].dtype == torch.bfloat16


def test_registry_and_overrides(scenes):
    with pytest.raises(KeyError, match="nbv_houses"):
        make_task("nope", scenes=scenes)
    with pytest.raises(ValueError, match="--scenes"):
        make_task("nbv_mesh_folder")
    with pytest.raises(KeyError, match="sim.resolution"):
        make_task("nbv_houses", scenes=scenes, sim={"resolution": 3})
    env = make_task("nbv_mesh_folder", scenes=scenes, eval_views=2, cfg={"sim": {"res": 16, "grid_res": 8}})
    assert env.num_envs == 3 and env.cfg.sim.res == 16 and env.max_episode_length == 2
    cfg = get_task_cfg("nbv_houses")
    set_by_path(cfg, "rewards.scales.collision", "-4")
    set_by_path(cfg, "actions.bins_per_dim", "[4, 4, 4, 3, 8]")
    assert cfg.rewards.scales.collision == -4.0 and cfg.actions.bins_per_dim == (4, 4, 4, 3, 8)
    with pytest.raises(TypeError, match="env.num_envs"):
        set_by_path(cfg, "env.num_envs", "many")
    set_by_path(cfg, "rewards.scales.coverage", "1e1")  # YAML 1.1 leaves "1e1" a string: still a number here
    set_by_path(cfg, "env.num_envs", "2e3")
    assert cfg.rewards.scales.coverage == 10.0 and cfg.env.num_envs == 2000
    with pytest.raises(TypeError, match="expects an integer"):
        set_by_path(cfg, "env.num_envs", "2.5")
    # fixed-length lists keep their length; null only where the field may be None; a None default's type still holds
    for key, value, reason in [("actions.pitch_range", "[1]", "expects a list of 2 values"),
                               ("sim.pose_lo", "[1, 2]", "expects a list of 3 values"),
                               ("actions.pos_lo", "[1, 2]", "expects a list of 3 values"),
                               ("actions.pos_lo", "5", "expects a list"),
                               ("observations.pose_history", "abc", "expects a number"),
                               ("sim.res", "null", "cannot be null")]:
        with pytest.raises(TypeError, match=f"'{key}' {reason}"):
            set_by_path(cfg, key, value)
    for key, value, want in [("actions.pos_lo", "[-5, -5, 1]", (-5, -5, 1)), ("sim.integrate_res", "null", None),
                             ("scenes.spec", "null", None), ("observations.pose_history", "31", 31)]:
        set_by_path(cfg, key, value)
        section, name = key.split(".")
        assert getattr(getattr(cfg, section), name) == want
    runner = RunnerCfg()
    set_by_path(runner, "policy.hidden_dims", "[64, 64, 64]")  # tuple[int, ...]: any length
    set_by_path(runner, "torch_compile_mode", "null")
    assert runner.policy.hidden_dims == (64, 64, 64) and runner.torch_compile_mode is None


def test_the_fixed_first_view_sits_just_above_the_action_box_at_the_collision_free_limit(scenes):
    """Documented in docs/reliability.md: the first pose (z = 9.5 m) is not a policy action. It lies on the
    collision-free limit (box top minus the camera radius), 5 cm above the action box (which keeps a further
    ``actions.margin``), and enters the pose history clamped to z = +1."""
    env = task(scenes, num_envs=2)
    s = env.cfg.sim
    z0 = float(env.sim.poses[0, 2])
    assert z0 == pytest.approx(s.initial_pose[2]) == pytest.approx(s.pose_hi[2] - s.collision_radius)
    assert z0 - float(env.action_hi[2]) == pytest.approx(env.cfg.actions.margin, abs=1e-5)
    assert not env.sim.collided.any()
    assert env.pose_history[0, 0, 2].item() == 1.0


# --- the orbit action frame (actions.mode = "orbit") -----------------------------------------------------------------

def _forward(pitch, yaw):
    return np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], -1)


def _orbit_height(height, radius, u, cfg):
    """Reference for a_2: the height at u in [0, 1] of the way from orbit_height[0] x the scene's height to
    orbit_height[1] x the larger of its height and footprint radius (before the box's clamp)."""
    h_lo, h_hi = cfg.orbit_height
    return height * h_lo + u * (np.maximum(height, radius) * h_hi - height * h_lo)


def test_orbit_frame_moves_around_the_aim_point(scenes):
    """Per-env placement (yaw, translation, scale): a constant action steps the azimuth about each env's aim point
    (its scene's footprint centre, rotated and moved, at aim_height x the scaled height), at the distance (footprint
    radius, the box's half-diagonal, plus the gap) and height (a multiple of the box's height) the action asks for,
    and with zero aim offsets the optical axis passes through the aim point."""
    env = task(scenes, num_envs=3, eval_views=4, actions={"mode": "orbit"})
    yaw = torch.tensor([0.0, 1.0, -2.0])
    trans = torch.tensor([[0.5, -0.5, 0.0], [-1.0, 0.3, 0.0], [0.0, 0.0, 0.0]])
    scale = torch.tensor([1.0, 0.9, 0.8])
    env.sim.reset(torch.arange(3), scene_ids=torch.tensor([0, 1, 2], dtype=torch.int32), yaw=yaw, scale=scale,
                  translation=trans, poses=torch.tensor([[4.0, 0.0, 3.0, 0.0, 0.0]]).repeat(3, 1))
    env._update_orbit_frame(torch.arange(3))
    cfg, s = env.cfg.actions, scale.numpy()
    heights, radii = np.array([4.0, 5.0, 3.0]) * s, np.hypot([3.0, 2.0, 4.0], [2.5, 3.5, 1.5]) * s
    aim = trans.numpy() + np.array([[0.0, 0.0, cfg.aim_height * h] for h in heights])
    np.testing.assert_allclose(env.aim_points.numpy(), aim, atol=1e-5)
    a = torch.tensor([[0.5, -0.2, 0.0, 0.0, 0.0]]).repeat(3, 1)
    start = env.sim.poses.numpy()[:, :2] - aim[:, :2]
    poses = env.actions_to_poses(a).numpy()
    rel = poses[:, :3] - aim
    g_lo, g_hi = cfg.orbit_gap
    np.testing.assert_allclose(np.hypot(rel[:, 0], rel[:, 1]), radii + g_lo + 0.4 * (g_hi - g_lo), atol=1e-4)
    step = np.arctan2(rel[:, 1], rel[:, 0]) - np.arctan2(start[:, 1], start[:, 0])
    np.testing.assert_allclose(np.remainder(step + np.pi, 2 * np.pi) - np.pi, 0.5 * cfg.orbit_step, atol=1e-5)
    lo, hi = env.action_lo.numpy(), env.action_hi.numpy()
    np.testing.assert_allclose(poses[:, 2], np.clip(_orbit_height(heights, radii, 0.5, cfg), lo[2], hi[2]), atol=1e-5)
    to_aim = -rel / np.linalg.norm(rel, axis=1, keepdims=True)
    np.testing.assert_allclose(_forward(poses[:, 3], poses[:, 4]), to_aim, atol=1e-5)
    # the aim offsets turn the axis by a_3 x aim_span[0] in pitch and a_4 x aim_span[1] in yaw
    turned = env.actions_to_poses(torch.tensor([[0.5, -0.2, 0.0, 0.4, -0.6]]).repeat(3, 1)).numpy()
    np.testing.assert_allclose(turned[:, 3] - poses[:, 3], 0.4 * cfg.aim_span[0], atol=1e-5)
    dyaw = np.remainder(turned[:, 4] - poses[:, 4] + np.pi, 2 * np.pi) - np.pi
    np.testing.assert_allclose(dyaw, -0.6 * cfg.aim_span[1], atol=1e-5)


def test_orbit_frame_inverse_and_constant_action_orbit(scenes):
    """poses_to_actions inverts actions_to_poses for reachable moves (from beside the buildings), NaN actions keep
    the pose, and a constant action flown for a whole evaluation episode stays on one circle, stepping the same
    azimuth every view."""
    env = task(scenes, num_envs=3, eval_views=8, actions={"mode": "orbit"})
    env.sim.reset(torch.arange(3), poses=torch.tensor([[8.0, 1.0, 2.0, 0.0, math.pi]]).repeat(3, 1))
    g = torch.Generator().manual_seed(0)
    a = torch.rand(3, 5, generator=g) * 1.6 - 0.8
    a[:, 1] = torch.rand(3, generator=g) * 0.4 - 0.9  # gaps 1.35-2.75 m: inside the box at any azimuth
    np.testing.assert_allclose(env.poses_to_actions(env.actions_to_poses(a)).numpy(), a.numpy(), atol=1e-4)
    env.reset()
    const = torch.tensor([[0.25, -0.5, 0.2, 0.0, 0.0]]).repeat(3, 1)
    env.step(const)  # from the top view (out of the frame's reach) onto the circle
    before = env.sim.poses.clone()
    env.step(torch.full((3, 5), float("nan")))  # NaN: the action that keeps the pose
    np.testing.assert_allclose(env.sim.poses.numpy(), before.numpy(), atol=1e-4)
    azimuths = []
    for _ in range(5):
        env.step(const)
        rel = (env.sim.poses[:, :2] - env.aim_points[:, :2]).numpy()
        np.testing.assert_allclose(np.hypot(rel[:, 0], rel[:, 1]), env.scene_sizes[:, 0] + 1.0 + 0.25 * 7.0, atol=1e-4)
        azimuths.append(np.arctan2(rel[:, 1], rel[:, 0]))
    steps = np.remainder(np.diff(np.array(azimuths), axis=0) + np.pi, 2 * np.pi) - np.pi
    np.testing.assert_allclose(steps, 0.25 * math.pi / 4, atol=1e-4)
    assert float(env.collision_count.sum()) == 0.0


def _path_clearance(start, end, aim, radius, height, clearance, samples=2001):
    """Brute force: the lowest height above ``height`` [N] along each straight move where it passes within
    ``radius + clearance`` of the aim point (horizontally); +inf where it never does."""
    s = np.linspace(0.0, 1.0, samples)[None, :, None]
    path = start[:, None, :3] + s * (end[:, None, :3] - start[:, None, :3])
    near = np.hypot(path[..., 0] - aim[:, None, 0], path[..., 1] - aim[:, None, 1]) < (radius + clearance)[:, None]
    return np.where(near, path[..., 2] - height[:, None], np.inf).min(axis=1)


def test_orbit_frame_moves_off_the_roof_keep_clear_of_the_building(scenes):
    """From above a building (the top-down first view over a tower almost as tall as the box) every move the frame
    maps to keeps orbit_clearance over the footprint cylinder along its whole straight path (checked at 2,001 points
    a move), moves that start beside the building are not raised, asking to descend straight off the roof, which
    without the rule goes through it, executes without a collision, and over a hall wider than the box's circle a move
    that the box clamps onto the footprint keeps the clearance too."""
    tower = trimesh.creation.box(extents=(3.0, 3.0, 8.0))
    tower.apply_translation((0.5, -0.5, 4.0))
    env = task([scene_from_trimesh(tower, "tower", num_samples=4000)] + list(scenes[:1]), num_envs=64,
               eval_views=4, actions={"mode": "orbit"})
    cfg, n = env.cfg.actions, 64
    g = torch.Generator().manual_seed(3)
    a = torch.rand(n, 5, generator=g) * 2.0 - 1.0
    start = env.sim.poses.clone()
    poses = env.actions_to_poses(a).numpy()
    radius, height = env.scene_sizes[:, 0].numpy(), env.scene_sizes[:, 1].numpy()
    low = _path_clearance(start.numpy(), poses, env.aim_points.numpy(), radius, height, cfg.orbit_clearance)
    assert np.all(low >= cfg.orbit_clearance - 1e-3), low.min()
    # beside the building the height is the action's (clamped into the box)
    env.sim.reset(torch.arange(n), poses=torch.tensor([[9.0, 0.0, 2.0, 0.0, math.pi]]).repeat(n, 1))
    want = np.clip(_orbit_height(height, radius, (a[:, 2].numpy() + 1) / 2, cfg), *env.action_lo[2:3].numpy(),
                   *env.action_hi[2:3].numpy())
    np.testing.assert_allclose(env.actions_to_poses(a).numpy()[:, 2], want, atol=1e-5)
    # descend off the tower's roof onto the nearest, lowest circle: executed, no collision
    env.reset()
    env.step(torch.tensor([[0.0, -1.0, -1.0, 0.0, 0.0]]).repeat(n, 1))
    assert not env.sim.collided.any()
    rel = (env.sim.poses[:, :2] - env.aim_points[:, :2]).numpy()
    np.testing.assert_allclose(np.hypot(rel[:, 0], rel[:, 1]), radius + cfg.orbit_gap[0], atol=1e-4)
    # a building wider than the box's circle: a move from a corner that the box clamps onto the footprint flies over
    hall = trimesh.creation.box(extents=(14.0, 14.0, 3.0))
    hall.apply_translation((0.0, 0.0, 1.5))
    env = task([scene_from_trimesh(hall, "hall", num_samples=4000)], num_envs=n, eval_views=4,
               actions={"mode": "orbit"})
    corner = torch.tensor([[9.4, 9.4, 6.0, 0.0, 0.0]]).repeat(n, 1)
    env.sim.reset(torch.arange(n), poses=corner)
    a[:, 0] = 1.0  # azimuth 45 -> 90 degrees: the circle's point (0, > 10.9) is clamped to y = 9.45, over the hall
    poses = env.actions_to_poses(a).numpy()
    assert np.all(np.hypot(poses[:, 0], poses[:, 1]) < float(env.scene_sizes[0, 0]))
    low = _path_clearance(corner.numpy(), poses, env.aim_points.numpy(), env.scene_sizes[:, 0].numpy(),
                          env.scene_sizes[:, 1].numpy(), cfg.orbit_clearance)
    assert np.all(low >= cfg.orbit_clearance - 1e-3), low.min()


def test_orbit_frame_rejects_bad_settings(scenes):
    for actions, words in [({"mode": "polar"}, "actions.mode"), ({"mode": "orbit", "orbit_gap": (6.0, 2.0)},
                           "orbit_gap"), ({"mode": "orbit", "discrete": True}, "discrete"),
                           ({"mode": "orbit", "orbit_clearance": -1.0}, "orbit_clearance")]:
        with pytest.raises(ValueError, match=words):
            task(scenes, actions=actions)


def test_orbit_moves_with_waypoints_fly_around_the_building(scenes):
    """sim.move_waypoints in the orbit frame: a 90-degree step from the nearest circle, low around a hall, cuts across
    the footprint as a straight move (most collide) and flies around it through the waypoints (none does); the points
    lie on the move's arc: azimuth, distance and height linear in the fraction k / (K + 1)."""
    from gennbv_warp.tasks.orbit_actions import orbit_waypoints

    hall = trimesh.creation.box(extents=(8.0, 8.0, 3.0))
    hall.apply_translation((0.0, 0.0, 1.5))
    n, g = 32, torch.Generator().manual_seed(5)
    a = torch.rand(n, 5, generator=g) * 2.0 - 1.0
    a[:, 0] = torch.where(a[:, 0] >= 0, 1.0, -1.0)  # the widest steps, either way round
    a[:, 1:3] = -1.0  # the nearest circle (radius + 1 m), the lowest height (0.6 m)
    collided = {}
    for k in (0, 6):
        env = task([scene_from_trimesh(hall, "hall", num_samples=4000)], num_envs=n, eval_views=4,
                   actions={"mode": "orbit", "orbit_step": math.pi / 2}, sim={"move_waypoints": k})
        env.reset()
        r = float(env.scene_sizes[0, 0])
        env.sim.reset(torch.arange(n), poses=torch.tensor([[r + 1.0, 0.0, 1.0, 0.0, math.pi]]).repeat(n, 1))
        start = env.sim.poses.clone()
        env.step(a)
        collided[k] = env.sim.collided.clone()
    assert float(collided[0].float().mean()) > 0.5 and int(collided[6].sum()) == 0
    # the points of one move: on its arc
    target = env.sim.poses
    pts = orbit_waypoints(start, target, env.aim_points, env.action_lo, env.action_hi, 6)
    f = torch.arange(1, 7, dtype=torch.float32) / 7
    rel0, rel1, rel = start[:, :2] - env.aim_points[:, :2], target[:, :2] - env.aim_points[:, :2], \
        pts[..., :2] - env.aim_points[:, None, :2]
    d0, d1 = rel0.norm(dim=-1), rel1.norm(dim=-1)
    torch.testing.assert_close(rel.norm(dim=-1), d0[:, None] + f * (d1 - d0)[:, None], atol=1e-4, rtol=0)
    az0 = torch.atan2(rel0[:, 1], rel0[:, 0])
    step = torch.remainder(torch.atan2(rel1[:, 1], rel1[:, 0]) - az0 + math.pi, 2 * math.pi) - math.pi
    torch.testing.assert_close(torch.cos(torch.atan2(rel[..., 1], rel[..., 0]) - az0[:, None] - f * step[:, None]),
                               torch.ones(n, 6), atol=1e-4, rtol=0)
    torch.testing.assert_close(pts[..., 2], start[:, 2:3] + f * (target[:, 2:3] - start[:, 2:3]), atol=1e-4, rtol=0)


def test_orbit_frame_refuses_a_narrowed_yaw_range():
    """The orbit frame aims the camera and wraps its yaw around the circle: a narrower ``actions.yaw_range`` used to
    be ignored (yaws far outside it, the pose feature saturated); it is refused in one line."""
    from gennbv_warp.tasks.config import ActionsCfg
    from gennbv_warp.tasks.orbit_actions import check_orbit_cfg

    check_orbit_cfg(ActionsCfg(mode="orbit"))
    with pytest.raises(ValueError, match=r"actions.yaw_range \(-0.5, 0.5\): the orbit frame turns the yaw"):
        check_orbit_cfg(ActionsCfg(mode="orbit", yaw_range=(-0.5, 0.5)))
