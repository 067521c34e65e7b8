"""Edge cases of the planner kernels that the broader tests leave open (found by mutation testing): the information
gain stops a ray at its first occupied cell and gives a ray that misses the grid the prior's entropy, the info-gain
policy subtracts (never adds) the travel cost, and the outer-surface test starts a ray on the side of the face the
ray points to (so faces whose normals point inward still see out)."""

import math
import types

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from gennbv_warp.policies import make_policy
from gennbv_warp.policies.info_gain import ViewGainScorer
from gennbv_warp.simulator import SimCfg

H_HALF = math.log(2.0)  # entropy of p = 0.5, nats


def scorer_on(grid: np.ndarray, kind: str, rays: int = 1, res: int = 6, size: float = 6.0):
    """A ``ViewGainScorer`` over the hand-built log-odds ``grid`` [N, R, R, R] (index [k, j, i]) on the CPU."""
    wp.init()
    cfg = SimCfg(grid_res=res, grid_lo=(0.0, 0.0, 0.0), grid_hi=(size, size, size), logodds_unit=0.05)
    n = grid.shape[0]
    sim = types.SimpleNamespace(cfg=cfg, log_odds=torch.from_numpy(grid.astype(np.int32)), num_envs=n,
                                poses=torch.zeros(n, 5), device="cpu")
    return ViewGainScorer(sim, kind, rays=rays)


@pytest.mark.parametrize("kind", ["unobserved", "rear_side"])
def test_a_ray_stops_at_its_first_occupied_cell(kind):
    """One ray along +x through row (j, k) = (2, 2) of 1 m cells: free, unknown, occupied (i = 2), then unknown cells
    and a second occupied cell behind an unknown one. Only the cells up to the first occupied one count."""
    grid = np.full((1, 6, 6, 6), -40, np.int32)
    row = grid[0, 2, 2]
    row[:] = [-40, 0, 20, 0, 0, 20]
    cand = torch.tensor([[[0.5, 2.5, 2.5, 0.0, 0.0]]])  # cell (0, 2, 2), looking along +x
    got = float(scorer_on(grid, kind)(cand)[0, 0])
    # by hand: unobserved counts cell 1 only (not 3, 4 behind the wall); rear-side: cell 2 lies right behind unknown
    # cell 1 -> 1 (cell 5, also behind unknown cells, lies past the first occupied cell)
    assert got == pytest.approx(1.0)
    row[1] = -40  # now the first occupied cell follows a free one
    got = float(scorer_on(grid, kind)(cand)[0, 0])
    assert got == pytest.approx(0.0)  # unobserved: no unknown before the wall; rear-side: nothing unknown before it


def test_a_ray_that_misses_the_grid_adds_the_prior_entropy():
    """Occlusion-aware gain of views from outside the grid: pointing away, each of the rays^2 rays misses the grid
    and adds H(0.5) (the unmapped space); pointing in at an all-unknown grid, the same holds through the grid."""
    grid = np.full((1, 6, 6, 6), -40, np.int32)
    rays = 3
    scorer = scorer_on(grid, "occlusion_aware", rays=rays)
    away = torch.tensor([[[-2.0, 3.0, 3.0, 0.0, math.pi]]])  # 2 m off the -x face, looking along -x
    assert float(scorer(away)[0, 0]) == pytest.approx(rays * rays * H_HALF, rel=1e-5)
    # the reference for the inward view: every cell free at L = -40 (p = sigmoid(-2)), by a numpy march of the centre
    # ray (rays = 1): 6 cells along +x, then H(0.5) weighted by the remaining visibility
    one = scorer_on(grid, "occlusion_aware", rays=1)
    inward = torch.tensor([[[-2.0, 3.5, 3.5, 0.0, 0.0]]])
    p = 1.0 / (1.0 + math.exp(2.0))
    h = -p * math.log(p) - (1 - p) * math.log(1 - p)
    want = sum((1 - p) ** i * h for i in range(6)) + (1 - p) ** 6 * H_HALF
    assert float(one(inward)[0, 0]) == pytest.approx(want, rel=1e-5)


def test_info_gain_subtracts_the_travel_cost():
    """Equal gains and free moves: the candidate nearest the current pose wins (the travel cost is a cost)."""
    pol = make_policy("info_gain", candidates=3, gain="unobserved", travel_cost=1.0, seed=0)
    cand = torch.tensor([[[5.0, 0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 1.0, 0.0, 0.0], [9.0, 0.0, 1.0, 0.0, 0.0]]])
    pol.sample = lambda: cand.clone()
    pol.scorer = lambda c: torch.full(c.shape[:2], 10.0)
    pol.query = lambda start, end, env_ids: torch.zeros(len(end), dtype=torch.bool)  # nothing collides
    pol._env_ids = torch.zeros(3, dtype=torch.long)
    sim = types.SimpleNamespace(num_envs=1, poses=torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0]]))
    got = pol.act(types.SimpleNamespace(sim=sim), None)
    torch.testing.assert_close(got, cand[:, 1])
    # a larger gain still beats a shorter move once it outweighs the cost: 19 - 9 > 10 - 1
    pol.scorer = lambda c: torch.tensor([[10.0, 10.0, 19.0]])
    torch.testing.assert_close(pol.act(types.SimpleNamespace(sim=sim), None), cand[:, 2])


def test_faces_with_inward_normals_still_reach_outside():
    """A box whose faces' normals point inward (an inverted mesh): a sample on its top or sides must start its rays on
    the outer side for the outward directions (p + n sign(d . n) offset), so every sample reaches outside, as trimesh
    rays from just outside the box confirm."""
    from gennbv_warp.scenes.outer_surface import OUTER_OFFSET, OuterSurface

    box = trimesh.creation.box((2, 2, 2))
    mesh = trimesh.Trimesh(box.vertices + [0, 0, 1], box.faces[:, ::-1], process=False)
    assert (mesh.face_normals @ [0, 0, 1])[mesh.triangles_center[:, 2] > 1.99].max() < -0.99  # top faces point down
    fi = np.nonzero(mesh.triangles_center[:, 2] > 0.01)[0]  # all but the base
    pts = mesh.triangles_center[fi]
    # the independent reference: straight out of each face (against its normal), from just outside, nothing is hit
    out_dir = -mesh.face_normals[fi]
    assert not mesh.ray.intersects_any(pts + out_dir * OUTER_OFFSET, out_dir).any()
    assert OuterSurface(mesh).reaches_outside(pts.astype(np.float32), fi).all()


def test_a_ray_through_cell_corners_steps_x_first():
    """A ray from a cell centre at yaw 45 degrees crosses the grid lines exactly at cell corners: ties step along x
    first (as ``occupancy.walk``), so it passes the cells (i + 1, i) below the diagonal, never those above it."""
    ys, xs = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
    grid = np.full((1, 6, 6, 6), -40, np.int32)
    grid[0, 2][xs > ys] = 0  # layer k = 2: unknown below the diagonal (i > j), free elsewhere
    d = np.float32(math.pi / 4)
    if np.cos(d) != np.sin(d):
        pytest.skip("float32 cos and sin of pi/4 differ here: no exact tie")
    cand = torch.tensor([[[0.5, 0.5, 2.5, 0.0, math.pi / 4]]])
    got = float(scorer_on(grid, "unobserved")(cand)[0, 0])
    assert got == pytest.approx(5.0)  # (1, 0), (2, 1), (3, 2), (4, 3), (5, 4)
