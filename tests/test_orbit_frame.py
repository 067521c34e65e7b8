"""``observations.orbit_frame``: the grid and the pose history in the orbit frame of the current view, against a
scipy resampling of the world grid and a numpy rotation of the visited poses."""

import math

import numpy as np
import pytest
import torch
from scipy.ndimage import map_coordinates

from gennbv_warp.checkpoint import CheckpointMismatchError
from gennbv_warp.policies.learned import LearnedPolicy
from gennbv_warp.tasks import make_task

from test_train import TINY, train  # noqa: F401  (the module's tiny run settings)

N = 3


def _task(orbit_frame: bool, **observations):
    cfg = {"observations": {"orbit_frame": orbit_frame, **observations}, "sim": {"res": 24, "obs_res": 24},
           "scenes": {"count": 3}, "env": {"seed": 5}}
    return make_task("nbv_houses", scenes="houses-train", num_envs=N, device="cpu", cfg=cfg)


def _fly(*tasks, steps: int = 4):
    torch.manual_seed(0)
    for _ in range(steps):
        actions = torch.rand(N, 5) * 2.0 - 1.0
        out = [t.step(actions)[0] for t in tasks]
    return out


def _reference_coords(task):
    """Per env: world grid coordinates (x, y in cell units, centres at integers) [R, R] of every orbit-frame cell,
    computed in float64 from the camera's azimuth about the aim point."""
    cfg = task.sim.cfg
    r = cfg.grid_res
    lo, hi = np.asarray(cfg.grid_lo, np.float64), np.asarray(cfg.grid_hi, np.float64)
    cell = (hi - lo) / r
    cam, aim = task.sim.poses.double().numpy(), task.aim_points.double().numpy()
    u = (np.arange(r) + 0.5 - r / 2) * cell[0]
    v = (np.arange(r) + 0.5 - r / 2) * cell[1]
    vv, uu = np.meshgrid(v, u, indexing="ij")  # [j, i]
    coords = []
    for n in range(N):
        az = math.atan2(cam[n, 1] - aim[n, 1], cam[n, 0] - aim[n, 0])
        x = aim[n, 0] + math.cos(az) * uu - math.sin(az) * vv
        y = aim[n, 1] + math.sin(az) * uu + math.cos(az) * vv
        coords.append(((x - lo[0]) / cell[0] - 0.5, (y - lo[1]) / cell[1] - 0.5))
    return coords


def test_the_grid_is_the_world_grid_resampled_about_the_aim_point_towards_the_camera():
    world_task, task = _task(False), _task(True, grid_states=True)
    world_obs, obs = _fly(world_task, task)
    grid, world = obs["grid"].numpy(), world_obs["grid"].numpy()
    assert grid.shape == (N, 7, 20, 20, 20)
    assert np.array_equal(grid[:, 1:4], world[:, 1:4])  # the constant cell centres
    cls = task.sim.voxel_class.numpy()
    assert np.array_equal(cls, world_task.sim.voxel_class.numpy())  # the same flight: the same world map
    r = cls.shape[-1]
    for n, (gx, gy) in enumerate(_reference_coords(task)):
        for k in range(r):
            ref = map_coordinates(world[n, 0, k].astype(np.float64), [gy, gx], order=1, mode="grid-constant", cval=0.0)
            np.testing.assert_allclose(grid[n, 0, k], ref, atol=2e-5)
        ix, iy = np.floor(gx + 0.5).astype(int), np.floor(gy + 0.5).astype(int)
        inside = (ix >= 0) & (iy >= 0) & (ix < r) & (iy < r)
        # a cell centre within 1e-4 cells of a rounding edge may round either way in float32
        clear = (np.abs(gx + 0.5 - np.round(gx + 0.5)) > 1e-4) & (np.abs(gy + 0.5 - np.round(gy + 0.5)) > 1e-4)
        states = grid[n, 4:]
        assert not states[:, :, ~inside].any()  # beyond the world grid: no state
        src = cls[n][:, iy.clip(0, r - 1), ix.clip(0, r - 1)]  # [k, j, i]
        for s in range(3):
            np.testing.assert_array_equal(states[s][:, inside & clear], (src == s)[:, inside & clear])
        assert inside.sum() < r * r  # the rotated square reaches past the world's corners
    assert all(int((cls == s).sum()) > 0 for s in range(3))


def test_the_pose_history_is_rotated_about_the_aim_point_by_the_camera_azimuth():
    world_task, task = _task(False), _task(True)
    world_obs, obs = _fly(world_task, task, steps=5)
    poses, world = obs["poses"].numpy(), world_obs["poses"].numpy()
    assert np.array_equal(poses[..., 5], world[..., 5]) and int(world[..., 5].sum()) == N * 6
    lo, hi = task.action_lo.double().numpy(), task.action_hi.double().numpy()
    half = (hi - lo) / 2
    box = lo + (world[..., :5] + 1.0) / 2 * (hi - lo)  # the world poses back from their action units
    cam, aim = task.sim.poses.double().numpy(), task.aim_points.double().numpy()
    for n in range(N):
        az = math.atan2(cam[n, 1] - aim[n, 1], cam[n, 0] - aim[n, 0])
        seen = world[n, :, 5] > 0
        d = box[n, seen, :2] - aim[n, :2]
        u = d @ np.array([math.cos(az), math.sin(az)])
        v = d @ np.array([-math.sin(az), math.cos(az)])
        np.testing.assert_allclose(poses[n, seen, 0], u / half[0], atol=1e-4)
        np.testing.assert_allclose(poses[n, seen, 1], v / half[1], atol=1e-4)
        np.testing.assert_allclose(poses[n, seen, 2:4], world[n, seen, 2:4], atol=1e-6)
        yaw = np.remainder(box[n, seen, 4] - az - lo[4], 2 * math.pi) + lo[4]
        np.testing.assert_allclose(poses[n, seen, 4], (yaw - lo[4]) / (hi[4] - lo[4]) * 2 - 1, atol=1e-4)
        assert not poses[n, ~seen].any()
        # the newest pose is the camera's own: on the +u axis, at its distance from the aim point
        last = int(seen.sum()) - 1
        np.testing.assert_allclose(poses[n, last, :2] * half[:2], [np.hypot(*(cam[n, :2] - aim[n, :2])), 0.0],
                                   atol=1e-4)


def test_the_orbit_frame_needs_the_orbit_actions():
    with pytest.raises(ValueError, match="orbit_frame needs actions.mode 'orbit'"):
        make_task("nbv_houses", scenes="houses-train", num_envs=1, device="cpu",
                  cfg={"observations": {"orbit_frame": True}, "actions": {"mode": "box"}, "scenes": {"count": 1}})


def test_a_policy_trained_in_the_orbit_frame_acts_only_in_it(tmp_path):
    run = train.main([*TINY, "--log_root", str(tmp_path), "--set", "observations.orbit_frame=true"])
    policy = LearnedPolicy.from_checkpoint(f"{run}/model_2.pt")
    assert policy.task_cfg["observations"]["orbit_frame"] is True
    scenes = dict(scenes="houses-train", num_envs=2, device="cpu", eval_views=3)
    policy.reset(make_task(policy.task_name, cfg=policy.task_cfg, **scenes))
    world_cfg = {**policy.task_cfg, "observations": {**policy.task_cfg["observations"], "orbit_frame": False}}
    with pytest.raises(CheckpointMismatchError, match="orbit_frame"):
        policy.reset(make_task(policy.task_name, cfg=world_cfg, **scenes))


def test_a_half_precision_grid_holds_the_same_resampling():
    full, half = _fly(_task(True, grid_states=True), _task(True, grid_states=True, grid_dtype="float16"))
    assert half["grid"].dtype == torch.float16
    torch.testing.assert_close(half["grid"].float(), full["grid"], atol=1e-3, rtol=0)
    assert torch.equal(half["poses"], full["poses"])
