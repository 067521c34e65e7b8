"""Edge cases of the walks' launch, the reciprocal divisions and the step's camera placement, found by hand mutation
testing of the row-address, walk and ``apply_moves`` changes: each test checks a rule the broader tests do not reach
(a cell size that is not a power of two, the step's launch list, the bench's own launches) against an independent
reference (float32 division in numpy, the documented launch order, the pose's camera frame by hand). CPU only."""

import math

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from gennbv_warp.kernels.fine_lookup import FineLookup
from gennbv_warp.kernels.grid import Grid, divide
from gennbv_warp.pool import ScenePool
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.simulator import SimCfg, Simulator, grid_struct


def _scenes(fine_sizes=(0.25,)):
    box = trimesh.creation.box(extents=(4.0, 3.0, 2.0)).apply_translation((0.0, 0.0, 1.0))
    return [scene_from_trimesh(box, f"box{i}", num_samples=500, fine_voxel_size=f) for i, f in enumerate(fine_sizes)]


def _camera_frames(poses: np.ndarray) -> tuple:
    """The world camera origin and forward of each pose (x, y, z, pitch, yaw), by hand (``camera`` module doc)."""
    p, y = poses[:, 3].astype(np.float64), poses[:, 4].astype(np.float64)
    return poses[:, :3], np.c_[np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), np.sin(p)]


@wp.kernel
def _grid_divided(x: wp.array(dtype=wp.float32), grid: Grid, out: wp.array3d(dtype=wp.float32)):
    t = wp.tid()
    for a in range(3):
        out[a, t, 0] = x[t] / grid.cell[a]
        out[a, t, 1] = divide(x[t], grid.cell[a], grid.inv_cell[a])


@wp.kernel
def _fine_divided(x: wp.array(dtype=wp.float32), fl: FineLookup, out: wp.array3d(dtype=wp.float32)):
    t, s = wp.tid()
    out[s, t, 0] = x[t] / fl.size[s]
    out[s, t, 1] = divide(x[t], fl.size[s], fl.inv_size[s])


def test_the_grids_and_fine_lookups_reciprocals_divide_with_the_bits_of_a_division():
    """``grid_struct`` and ``ScenePool`` store ``exact_reciprocal`` of the cell and fine voxel sizes: 0 (divide) on a
    size that is not a power of two, whose plain reciprocal would round some x * (1 / d) off x / d and move points
    across cell faces; the power-of-two sizes get their reciprocal (the multiply of docs/performance.md, row 33)."""
    cfg = SimCfg(grid_res=12, grid_lo=(-8.0, -8.0, 0.0), grid_hi=(8.0, 8.0, 6.0))  # cells 4/3, 4/3, 0.5 m
    grid = grid_struct(cfg)
    np.testing.assert_array_equal(np.array(grid.inv_cell), [0.0, 0.0, 2.0])
    pool = ScenePool(_scenes((0.3, 0.25)), device="cpu")
    np.testing.assert_array_equal(pool.fine_lookup.inv_size.numpy(), [0.0, 4.0])
    x = np.random.default_rng(4).uniform(-20.0, 20.0, 4000).astype(np.float32)
    xs = wp.array(x, device="cpu")
    out = wp.zeros((3, len(x), 2), dtype=wp.float32, device="cpu")
    wp.launch(_grid_divided, len(x), [xs, grid, out], device="cpu")
    got = out.numpy()
    want = x[None, :] / np.array(grid.cell, np.float32)[:, None]  # numpy's float32 division, per axis
    np.testing.assert_array_equal(got[..., 0].view(np.uint32), want.view(np.uint32))
    np.testing.assert_array_equal(got[..., 1].view(np.uint32), want.view(np.uint32))
    out = wp.zeros((2, len(x), 2), dtype=wp.float32, device="cpu")
    wp.launch(_fine_divided, (len(x), 2), [xs, pool.fine_lookup, out], device="cpu")
    got = out.numpy()
    want = x[None, :] / np.array([0.3, 0.25], np.float32)[:, None]
    np.testing.assert_array_equal(got[..., 1].view(np.uint32), want.view(np.uint32))


@pytest.mark.parametrize("pieces", [8, 1])
def test_each_step_and_reset_place_the_cameras_once_before_the_cast(pieces):
    """The step's launches are the simulator module's list: collide_pieces -> apply_moves (which places the cameras)
    or collide -> place_cameras, then cast and the integration; no second placement (a launch of the step's graph for
    nothing). The reset places the cameras of its poses once, before its cast; after either, each env's camera is its
    pose's (origin and forward by hand)."""
    sim = Simulator(_scenes(), 2, SimCfg(res=8, obs_res=8, grid_res=8, collision_pieces=pieces))
    moves = ["collide_pieces", "apply_moves"] if pieces > 1 else ["collide", "place_cameras"]
    assert [k for k, _ in sim._step_cmds] == moves + ["cast", "integrate_walks", "update_cells", "update_envs"]
    reset = [k for k, _ in sim._reset_cmds_of[sim._ring.newest]]
    assert reset.count("place_cameras") == 1 and reset.index("place_cameras") + 1 == reset.index("cast")
    poses = torch.tensor([[6.0, 1.0, 3.0, -0.4, math.pi], [-1.0, -6.0, 2.5, -0.3, math.pi / 2]])
    for act in (lambda: sim.reset(poses=poses), lambda: sim.step(poses + torch.tensor([0.5, -0.5, 0.5, 0.1, 0.2]))):
        act()
        cams, o_f = sim._cams.numpy(), _camera_frames(sim.poses.numpy())
        np.testing.assert_allclose(cams[:, 0], o_f[0], atol=1e-6)
        np.testing.assert_allclose(cams[:, 1], o_f[1], atol=1e-6)


def test_bench_walks_every_ray_and_times_the_kernels_at_their_poses(monkeypatch):
    """``bench`` launches ``integrate_walks`` (the step's and its bare per-ray DDA) over N x rays_res^2 threads, one a
    ray of its ``RayBlocks`` table (the bare DDA: every pixel); and it times the step's kernels one by one after
    restoring pose set a and placing its cameras again (``apply_moves`` left them at the moves' ends): the cast and
    walks it times then see each env's camera at its pose. ``timed`` is replaced by one call of each fn (no timing)."""
    from gennbv_warp import bench

    walks, sims, checked = [], [], []
    launch = wp.launch

    def recording_launch(kernel, dim=None, inputs=None, *args, **kwargs):
        if getattr(getattr(kernel, "func", None), "__name__", "") == "integrate_walks":
            walks.append((int(np.prod(dim)), len(inputs[0]), inputs[3].rays_res, inputs[3].rays.shape[0]))
        return launch(kernel, dim, inputs, *args, **kwargs)

    class Recorded(Simulator):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            sims.append(self)

    def one_call_each(fns, device, iters, rounds=3):
        if "cast" in fns and "integrate_walks" in fns:  # the step's kernels, timed one by one
            cams, o_f = sims[0]._cams.numpy(), _camera_frames(sims[0]._poses.numpy())
            checked.append(np.allclose(cams[:, 0], o_f[0], atol=1e-5) and np.allclose(cams[:, 1], o_f[1], atol=1e-5))
        for fn in fns.values():
            fn()
        return {k: 1.0 for k in fns}

    monkeypatch.setattr(wp, "launch", recording_launch)
    monkeypatch.setattr(bench, "Simulator", Recorded)
    monkeypatch.setattr(bench, "timed", one_call_each)
    assert bench.main(["--device", "cpu", "--num_envs", "4", "--res", "8", "--integrate_res", "4", "--iters", "1",
                       "--scenes", "1", "--primitives", "--no-per_ray_reference", "--no-obs_grid"]) == 0
    assert checked == [True]
    assert {w[2] for w in walks} == {4, 8}  # the step's 4^2 blocks and the bare DDA's every pixel
    for threads, envs, rays_res, table in walks:
        assert table == rays_res**2 and threads == envs * table
