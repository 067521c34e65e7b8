"""``integrate_walks_shared`` (kernels/occupancy_shared.py) against the step's ``integrate_walks``: the grid after
``update_cells`` equal bit for bit, as one CPU lane per block and as CPU fibers (``wp.config.enable_cpu_blocks``)."""

import math

import numpy as np
import pytest
import torch
import warp as wp

from gennbv_warp.kernels import occupancy_shared
from gennbv_warp.simulator import SimCfg, Simulator

from test_kernels_occupancy import scenes


def stepped_sim(integrate_res, integrate_misses, weight, c_free, steps=3):
    """A 2-env simulator after a reset and ``steps`` random views of the test scenes (the grid clamps both ways)."""
    cfg = SimCfg(res=16, obs_res=16, grid_res=12, integrate_res=integrate_res, integrate_misses=integrate_misses,
                 integrate_weight_free=weight, c_free=c_free, c_occ=20, l_min=-30, l_max=45,
                 grid_lo=(-8.0, -8.0, 0.0), grid_hi=(8.0, 8.0, 9.0))
    sim = Simulator(scenes(), 2, cfg)
    poses0 = torch.tensor([[6.0, 1.0, 5.0, -0.6, math.pi], [-1.0, -6.5, 4.0, -0.4, math.pi / 2]])
    sim.reset(yaw=[0.3, -1.0], scale=[1.0, 1.3], poses=poses0)
    rng = np.random.default_rng(3)
    for _ in range(steps):
        ang = rng.uniform(-math.pi, math.pi, 2)
        cam = np.c_[6.5 * np.cos(ang), 6.5 * np.sin(ang), rng.uniform(2, 8, 2)]
        poses = np.c_[cam, -np.arctan2(cam[:, 2] - 1.5, 6.5) + rng.uniform(-0.2, 0.2, 2), ang + math.pi]
        sim.step(torch.as_tensor(poses, dtype=torch.float32))
    return sim


def walks_then_update(sim, walks, start):
    """The grid and occupied counts after ``walks`` (a callable) and the step's update_cells, from grid ``start``."""
    cmds = dict(sim._step_cmds)
    sim._log_odds_2d.assign(start)
    sim._occ_count.zero_()
    walks()
    cmds["update_cells"].launch()
    return sim._log_odds_2d.numpy().copy(), sim._occ_count.numpy().copy()


def shared_walks(sim, block_dim):
    kernel = occupancy_shared.integrate_walks_shared(sim.cfg.grid_res, block_dim)
    return lambda: wp.launch_tiled(kernel, dim=[sim.num_envs], inputs=[
        sim._ones, sim._cams, sim._depth, sim._ray_blocks, sim._grid, sim._log_odds_2d], block_dim=block_dim,
        device=sim.device)


@pytest.mark.parametrize("integrate_res,integrate_misses,weight,c_free", [
    (None, True, True, -1), (16, False, True, -1), (6, True, True, -1), (5, False, False, -8), (4, True, True, -1)])
@pytest.mark.parametrize("cpu_blocks,block_dim", [(False, 256), (True, 64)])
def test_shared_walks_give_the_steps_grid(integrate_res, integrate_misses, weight, c_free, cpu_blocks, block_dim,
                                         monkeypatch):
    """Blocks (integrate_res < res) and every pixel, with and without misses: the shared-tile walks then
    update_cells give the step's grid and occupied counts, bit for bit."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", cpu_blocks)
    sim = stepped_sim(integrate_res, integrate_misses, weight, c_free)
    assert sim._rays_res == (integrate_res or sim.cfg.res)
    dict(sim._step_cmds)["integrate_hits"].launch()  # the view's hits again (the marks are already set)
    after_hits = sim._log_odds_2d.numpy().copy()
    # from the stepped grid plus the view's hits (the clamp exercised both ways), a cleared grid (no cell at l_min
    # yet: every free-space add counts) and one all at l_min (the floor rule on every cell; positive sums counted)
    for start in (after_hits, np.zeros_like(after_hits), np.full_like(after_hits, sim.cfg.l_min)):
        want, want_occ = walks_then_update(sim, dict(sim._step_cmds)["integrate_walks"].launch, start)
        got, got_occ = walks_then_update(sim, shared_walks(sim, block_dim), start)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got_occ, want_occ)
        if start is after_hits:
            assert (want == sim.cfg.l_min).any() and (want == sim.cfg.l_max).any(), "the clamp should be exercised"
        elif start[0, 0] == 0:
            assert (want < 0).sum() > 10, "the walks should carve free space"
        else:
            assert (want > sim.cfg.l_min).any() == (sim._rays_res == sim.cfg.res), "only every pixel adds c_occ"
