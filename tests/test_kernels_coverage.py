"""Ground-truth cells, coverage ratio and surface coverage against Python set arithmetic."""

import math

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from gennbv_warp.kernels import coverage
from gennbv_warp.scenes import grid_surface_voxels, scene_from_trimesh
from gennbv_warp.simulator import SimCfg, Simulator, grid_struct


def world_points(scene, yaw, t, s):
    p = np.asarray(scene.surface_points, np.float64)
    c, sn = math.cos(yaw), math.sin(yaw)
    return np.asarray(t) + s * p @ np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]]).T


def fine_keys_of(scene, pts_scene):
    """Fine ground-truth keys hit by scene points: the voxel holding the point, else (within 1e-3 voxel of a face)
    the neighbour across each near face, then across all of them, as the cast kernel does."""
    dims = np.asarray(scene.fine_dims, np.int64)
    truth = set(np.asarray(scene.fine_voxels).tolist())
    out = set()
    for g in (pts_scene - scene.fine_origin) / scene.fine_voxel_size:
        c = np.floor(g).astype(np.int64)
        fr = g - c
        flip = np.where(fr < 1e-3, -1, np.where(fr > 1 - 1e-3, 1, 0))
        cands = [c] + [c + np.eye(3, dtype=np.int64)[a] * flip[a] for a in range(3) if flip[a]] + [c + flip]
        for q in cands:
            if np.all((q >= 0) & (q < dims)):
                k = int(q[0] + dims[0] * (q[1] + dims[1] * q[2]))
                if k in truth:
                    out.add(k)
                    break
    return out


@pytest.fixture(scope="module")
def run():
    a = trimesh.creation.box(extents=(6.0, 4.0, 3.0))
    a.apply_translation((0.0, 0.0, 1.5))
    b = trimesh.creation.icosphere(subdivisions=3, radius=2.5)
    b.apply_translation((0.0, 0.0, 2.5))
    scenes = [scene_from_trimesh(a, "box", num_samples=20000, fine_voxel_size=0.25),
              scene_from_trimesh(b, "ball", num_samples=20000, fine_voxel_size=0.25)]
    cfg = SimCfg(res=24, obs_res=24, grid_res=20, store_hits=True)
    n = 3
    yaw = np.array([0.37, -1.1, 2.0])
    scale = np.array([1.0, 1.4, 0.8])
    trans = np.array([[0.31, -0.27, 0.0], [1.13, 0.71, 0.0], [-0.58, 0.4, 0.0]])
    sim = Simulator(scenes, n, cfg)
    sim.reset(scene_ids=[0, 1, 1], yaw=yaw, scale=scale, translation=trans)
    seen = [set() for _ in range(n)]
    covs = []
    rng = np.random.default_rng(3)

    def record():
        hits = sim.hits.numpy()
        depth = sim.depth.numpy()
        for e in range(n):
            sc = scenes[int(sim.scene_ids[e])]
            p = hits[e][depth[e] < cfg.far].astype(np.float64)
            c, sn = math.cos(yaw[e]), math.sin(yaw[e])
            ps = ((p - trans[e]) @ np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]])) / scale[e]
            seen[e] |= fine_keys_of(sc, ps)
        covs.append(sim.coverage.clone())

    record()
    for _ in range(4):
        ang = rng.uniform(-math.pi, math.pi, n)
        cam = np.c_[7 * np.cos(ang), 7 * np.sin(ang), rng.uniform(1.5, 8, n)]
        pitch = -np.arctan2(cam[:, 2] - 1.5, 7.0)
        sim.step(torch.as_tensor(np.c_[cam, pitch, ang + math.pi], dtype=torch.float32))
        record()
    return sim, scenes, yaw, scale, trans, seen, covs


def test_gt_cells_match_grid_surface_voxels(run):
    sim, scenes, yaw, scale, trans, _, _ = run
    cfg = sim.cfg
    gt = sim.gt_mask.numpy().reshape(sim.num_envs, -1)
    for e in range(sim.num_envs):
        sc = scenes[int(sim.scene_ids[e])]
        ref = set(grid_surface_voxels(world_points(sc, yaw[e], trans[e], scale[e]), cfg.grid_lo, cfg.grid_hi,
                                      cfg.grid_res).tolist())
        got = set(np.nonzero(gt[e])[0].tolist())
        # float32 vs float64 placement may move a point lying on a cell face to the neighbour cell
        assert len(got ^ ref) <= max(1, len(ref) // 200), f"env {e}: {len(got ^ ref)} cells differ of {len(ref)}"
        assert int(sim.gt_count[e]) == len(got)


def test_coverage_is_occupied_gt_over_gt(run):
    sim, _, _, _, _, _, covs = run
    lo = sim.log_odds.numpy().reshape(sim.num_envs, -1)
    gt = sim.gt_mask.numpy().reshape(sim.num_envs, -1)
    for e in range(sim.num_envs):
        occupied = set(np.nonzero(lo[e] > 0)[0].tolist())
        truth = set(np.nonzero(gt[e])[0].tolist())
        assert float(sim.coverage[e]) == pytest.approx(len(occupied & truth) / len(truth), abs=1e-7)
    c = torch.stack(covs)
    assert torch.all(c[-1] > c[0]) and torch.all(c[-1] > 0.3), "coverage should grow over the views"


def test_surface_coverage_matches_hit_voxel_sets(run):
    sim, scenes, _, _, _, seen, _ = run
    for e in range(sim.num_envs):
        sc = scenes[int(sim.scene_ids[e])]
        got = set(sim.seen_fine_voxels(e).tolist())
        # The box's faces lie on fine voxel faces, where a hit may count either neighbour (both are ground truth):
        # every disagreement must pair with a face neighbour on the other side.
        dims = np.asarray(sc.fine_dims, np.int64)
        steps = [1, -1, dims[0], -dims[0], dims[0] * dims[1], -dims[0] * dims[1]]
        only_got, only_ref = got - seen[e], seen[e] - got
        unpaired = [k for k in only_got if not any(k + st in only_ref for st in steps)]
        unpaired += [k for k in only_ref if not any(k + st in only_got for st in steps)]
        assert len(unpaired) <= 2, f"env {e}: {len(unpaired)} of {len(seen[e])} fine voxels differ"
        assert abs(len(got) - len(seen[e])) <= 2
        assert got <= set(np.asarray(sc.fine_voxels).tolist())
        assert float(sim.surface_coverage[e]) == pytest.approx(len(got) / len(sc.fine_voxels), abs=1e-7)
        assert float(sim.surface_coverage[e]) > 0.05


def test_partial_reset_clears_only_masked_envs(run):
    sim = run[0]
    before = (sim.log_odds.clone(), sim.coverage.clone(), sim.surface_coverage.clone(), sim.frames.clone())
    sim.reset(env_ids=torch.tensor([1]), yaw=0.0, scale=1.0)
    assert torch.equal(sim.log_odds[[0, 2]], before[0][[0, 2]])
    assert torch.equal(sim.coverage[[0, 2]], before[1][[0, 2]])
    assert torch.equal(sim.frames[[0, 2]], before[3][[0, 2]])
    # env 1 holds only its first (top-down) view now
    fresh = Simulator(sim.pool, 1, sim.cfg)
    fresh.reset(scene_ids=[int(sim.scene_ids[1])])
    assert torch.equal(sim.log_odds[1], fresh.log_odds[0])
    assert float(sim.coverage[1]) == float(fresh.coverage[0])
    assert float(sim.surface_coverage[1]) == float(fresh.surface_coverage[0])
    assert torch.count_nonzero(sim.frames[1, 1:]) == 0


def test_scanned_coverage_metric(run):
    """The scanned CR never falls and bounds the occupancy CR from above; without free-space carving (c_free = 0, no
    clamp reached) the two are equal; ``coverage_metric`` picks which one ``coverage`` is."""
    sim = run[0]
    views = [(7.0, 0.0, 3.0, -0.2, math.pi), (0.0, 7.0, 6.0, -0.6, -math.pi / 2), (-6.0, -3.0, 2.0, 0.0, 0.4),
             (0.0, 0.0, 9.5, -math.pi / 2, 0.0)]
    carving = Simulator(sim.pool, 2, SimCfg(res=24, obs_res=24, grid_res=20, coverage_metric="scanned"))
    plain = Simulator(sim.pool, 2, SimCfg(res=24, obs_res=24, grid_res=20, c_free=0, l_max=10_000))
    assert carving.coverage is carving.scanned_coverage and plain.coverage is plain.occupancy_coverage
    prev = torch.zeros(2)
    for s in (carving, plain):
        s.reset(scene_ids=[0, 1], yaw=[0.2, -0.5])
    for v in views:
        poses = torch.tensor([v, v], dtype=torch.float32)
        carving.step(poses)
        plain.step(poses)
        assert torch.all(carving.scanned_coverage >= prev)
        assert torch.all(carving.scanned_coverage >= carving.occupancy_coverage)
        assert torch.equal(plain.scanned_coverage, plain.occupancy_coverage)
        assert torch.equal(plain.scanned_coverage, carving.scanned_coverage)  # carving leaves the scanned cells
        prev = carving.scanned_coverage.clone()
    assert torch.any(carving.scanned_coverage > carving.occupancy_coverage), "some scanned cells should be carved"
    with pytest.raises(ValueError, match="coverage_metric"):
        SimCfg(coverage_metric="seen").validate()


def test_update_counts_the_bits_anew_each_update():
    """``update_cells`` counts scanned cells as scanned bits that are also ground truth (the marks set bits of any
    cell), seen voxels as the seen bits, and ``update_envs`` zeroes the counts: repeated updates give the same CRs."""
    rng = np.random.default_rng(3)
    n, words, seen_words, chunks = 3, 7, 5, 4
    gt, scan, seen = (rng.integers(-2**31, 2**31, (n, w), dtype=np.int64).astype(np.int32)
                      for w in (words, words, seen_words))
    seen[2] = 0
    bits = lambda a: np.unpackbits(a.view(np.uint8), axis=1).sum(1)  # noqa: E731
    cfg = SimCfg(grid_res=6)  # 216 cells: 7 words
    arrays = {k: wp.array(v, dtype=wp.int32) for k, v in (("gt", gt), ("scan", scan), ("seen", seen))}
    counts = coverage.CoverageCounts()
    for name in ("gt", "seen", "occ", "scan"):
        setattr(counts, name, wp.zeros(n, dtype=wp.int32))
    for name in ("occupancy", "scanned", "surface"):
        setattr(counts, name, wp.zeros(n, dtype=wp.float32))
    counts.gt.assign(bits(gt).astype(np.int32))
    prob = coverage.OccupancyProb()
    prob.write, prob.lut, prob.prob = 0, wp.zeros(1, dtype=wp.float32), wp.zeros((1, 1), dtype=wp.float32)
    fine_offset = wp.array(np.array([0, 100, 150], np.int32))
    active, scene_ids = wp.ones(n, dtype=wp.int32), wp.array(np.array([0, 1, 0], np.int32))
    log_odds = wp.zeros((n, 216), dtype=wp.int32)
    for _ in range(2):
        wp.launch(coverage.update_cells, (n, chunks), [active, log_odds, arrays["gt"], arrays["scan"], arrays["seen"],
                                                       grid_struct(cfg), chunks, counts, prob])
        wp.launch(coverage.update_envs, n, [active, scene_ids, fine_offset, counts])
        np.testing.assert_allclose(counts.scanned.numpy(), bits(gt & scan) / bits(gt), rtol=1e-6)
        np.testing.assert_allclose(counts.surface.numpy(), bits(seen) / np.array([100, 50, 100]), rtol=1e-6)
        assert not counts.scan.numpy().any() and not counts.seen.numpy().any() and not counts.occ.numpy().any()
