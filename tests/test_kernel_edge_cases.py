"""Kernel edge cases found by hand mutation testing of kernels/: each test checks a rule of the kernels' docstrings
on inputs the broader tests do not reach (rays on cell faces, values past one lane's clamp, points just outside the
grid or the fine lattice, ...) against an independent reference (brute force, numpy, set arithmetic). CPU only."""

import math

import numpy as np
import pytest
import warp as wp

from gennbv_warp.kernels import coverage, occupancy
from gennbv_warp.kernels.fine_lookup import FineLookup, fine_voxel_index
from gennbv_warp.kernels.grid import Grid

from test_kernels_occupancy import HI, LO, TOL, brute_force, run_trace

RES = 8  # cells 2.5 x 2.5 x 1.25 m over test_kernels_occupancy's grid box: every coordinate below is exact in float32


def grid_of(res=RES, lo=LO, hi=HI, **rule):
    g = Grid()
    g.lo, g.cell, g.res = wp.vec3(*lo), wp.vec3(*((hi - lo) / res)), res
    g.c_free, g.c_occ = rule.get("c_free", -1), rule.get("c_occ", 5)
    g.l_min, g.l_max, g.l_occ = rule.get("l_min", -10), rule.get("l_max", 10), rule.get("l_occ", 0)
    return g


def overlap_cells(o, d, t1, res=RES):
    """Brute force: the cells the segment o + t d, t in [0, t1], overlaps by more than ``TOL`` metres."""
    return {c for c, length in brute_force(o, d, t1, res).items() if length > TOL}


def test_a_ray_starting_on_a_cell_face_skips_the_cell_behind_it():
    """``dda_axis_cell``: a start on a cell face takes the cell the ray moves into, on every axis and either way; the
    cell behind, which the segment only touches, is not visited (the module's rule)."""
    rng = np.random.default_rng(11)
    o, d = [], []
    for a in range(3):
        for sign in (1.0, -1.0):
            for _ in range(3):
                p = rng.uniform(LO + 3, HI - 3)
                p[a] = LO[a] + 4 * (HI[a] - LO[a]) / RES  # an inner cell face
                v = rng.uniform(-1.0, 1.0, 3)
                v[a] = sign * rng.uniform(0.5, 1.0)
                o.append(p)
                d.append(v)
    o, d = np.asarray(o, np.float32), np.asarray(d, np.float32)
    for r, (cells, _) in enumerate(run_trace(o, d, np.ones(len(o)), np.zeros(len(o)), RES)):
        assert set(cells.tolist()) == overlap_cells(o[r], d[r], 1.0), f"ray {r}: o {o[r]}, d {d[r]}"
        assert len(set(cells.tolist())) == len(cells)


def test_a_ray_lying_in_the_grids_top_or_far_side_face_stays_in_the_grid():
    """A ray parallel to an axis and lying in the grid's + boundary face on it (g = res exactly, no direction
    component to pick a side) walks the last layer of cells: the cell index is clamped to res - 1."""
    o = np.array([[-9.0, -3.3, 10.0], [-9.0, 10.0, 4.1], [10.0, -9.0, 4.1], [0.3, -8.0, 10.0]], np.float32)
    d = np.array([[18.0, 2.0, 0.0], [18.0, 0.0, 1.0], [0.0, 18.0, 1.0], [0.0, 16.0, 0.0]], np.float32)
    traced = run_trace(o, d, np.ones(4), np.zeros(4), RES)
    for r, (cells, _) in enumerate(traced):
        assert len(cells) >= RES and np.all((cells >= 0) & (cells < RES**3)), (r, cells)
        assert set(cells.tolist()) == overlap_cells(o[r], d[r], 1.0), f"ray {r}"


def test_a_segment_ending_exactly_on_a_cell_face_does_not_enter_the_next_cell():
    """A segment (no hit) ending on a cell face stops before it: the cell beyond is only touched (``walk_next``
    stops at a boundary at or after t_last). Directions with power-of-two components keep every t exact."""
    o = np.array([[-9.0, -9.3, 0.3], [-9.3, -9.0, 0.3], [-9.3, -9.1, 0.25], [9.0, 9.3, 9.7]], np.float32)
    d = np.array([[2.0, 0.25, 0.125], [0.25, 2.0, 0.125], [0.25, 0.125, 2.0], [-2.0, -0.25, -0.125]], np.float32)
    # x = -7.5 / y = -7.5 / z = 1.25 / x = 7.5 are cell faces, reached at t = 0.75, 0.75, 0.5, 0.75
    t_end = np.array([0.75, 0.75, 0.5, 0.75], np.float32)
    for r, (cells, is_end) in enumerate(run_trace(o, d, t_end, np.zeros(4), RES)):
        assert set(cells.tolist()) == overlap_cells(o[r], d[r], float(t_end[r])), f"segment {r}: {cells}"
        assert not is_end.any()


def _box(extents, centre):
    import trimesh

    b = trimesh.creation.box(extents=extents)
    b.apply_translation(centre)
    return b


def _sim(meshes, n, **cfg):
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.simulator import SimCfg, Simulator

    scenes = [scene_from_trimesh(m, f"m{i}", num_samples=2000) for i, m in enumerate(meshes)]
    return Simulator(scenes, n, SimCfg(**{"res": 16, "obs_res": 16, **cfg}), device="cpu")


@pytest.mark.parametrize("fused, integrate_res", [(True, None), (False, None), (True, 4), (False, 4)])
def test_hits_and_surface_points_just_past_the_grids_faces_mark_no_cell(fused, integrate_res):
    """``end_cell`` and ``mark_gt``: a hit or a surface point whose cell index is R, or -1, on an axis (within one
    cell past the grid's + or - face) lies outside the grid: no scanned cell, no c_occ, no ground-truth cell (an
    index of R or -1 would alias a cell of the next or previous row)."""
    import torch

    beyond_x = _box((1.0, 12.0, 12.0), (11.0, 0.0, 3.0))  # x in [10.5, 11.5]: cell index 20 of 20
    beyond_z = _box((12.0, 12.0, 1.0), (0.0, 0.0, 11.0))  # z in [10.5, 11.5]
    sim = _sim([beyond_x, beyond_z], 4, fuse_hit_marking=fused, integrate_res=integrate_res, fov_deg=60.0)
    # looking +x at the first box, +y at it turned by 90 degrees, -x at it turned by 180, straight up at the second
    poses = torch.tensor([[5.0, 0.0, 3.0, 0.0, 0.0], [0.0, 5.0, 3.0, 0.0, math.pi / 2],
                          [-5.0, 0.0, 3.0, 0.0, math.pi], [0.0, 0.0, 5.0, math.pi / 2, 0.0]])
    sim.reset(scene_ids=[0, 0, 0, 1], yaw=[0.0, math.pi / 2, math.pi, 0.0], poses=poses)
    depth = sim.depth.numpy()
    assert np.all(depth < sim.cfg.far), "every pixel should hit a box past the grid"
    assert int(sim.log_odds.max()) <= 0 and int(sim.log_odds.min()) < 0  # only free space carved
    assert not sim._scan_bits.numpy().any()
    assert not sim.gt_mask.numpy().any() and not sim.gt_count.numpy().any()


def test_block_end_cells_sum_every_hit_past_the_register_slots():
    """``integrate_hits`` with 8 x 8 px blocks holding more distinct end cells than its END_SLOTS registers (flushed
    mid-block): with c_free = 0 the grid sums c_occ once per hit pixel, each in its end cell (numpy, float64)."""
    import torch

    box = _box((7.6, 7.6, 4.3), (0.0, 0.0, 2.15))  # no face on a cell face
    sim = _sim([box], 1, fuse_hit_marking=False, integrate_res=2, integrate_max_block=None, c_free=0, c_occ=3,
               l_max=100_000, fov_deg=60.0)
    pose = np.array([3.0, -3.0, 9.0, -1.0, 2.356])
    sim.reset(poses=torch.tensor(pose[None], dtype=torch.float32))
    cfg = sim.cfg
    depth = sim.depth.numpy()[0].astype(np.float64)
    hit = depth < cfg.far
    assert hit.mean() > 0.8
    p, y = pose[3], pose[4]
    f = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    r = np.array([math.sin(y), -math.cos(y), 0.0])
    u = np.cross(r, f)
    th = math.tan(math.radians(cfg.fov_deg) / 2)
    ii, jj = np.meshgrid(np.arange(cfg.res), np.arange(cfg.res), indexing="ij")
    a = ((jj + 0.5) / cfg.res * 2 - 1) * th
    b = (1 - (ii + 0.5) / cfg.res * 2) * th
    pts = pose[:3] + depth[..., None] * (f + a[..., None] * r + b[..., None] * u)
    lo, hi = np.asarray(cfg.grid_lo), np.asarray(cfg.grid_hi)
    g = (pts - lo) / ((hi - lo) / cfg.grid_res) + occupancy.END_BIAS
    cell = np.floor(g).astype(int)
    lin = cell[..., 0] + cfg.grid_res * (cell[..., 1] + cfg.grid_res * cell[..., 2])
    near_face = np.any(np.abs(g - np.round(g)) < 1e-3, -1)
    blocks = (ii // 8) * 2 + jj // 8
    assert max(len(set(lin[hit & (blocks == k)].tolist())) for k in range(4)) > occupancy.END_SLOTS
    got = sim.log_odds.numpy().reshape(-1)
    assert int(got.sum()) == cfg.c_occ * int(hit.sum())  # no hit lost, none counted twice
    want = np.bincount(lin[hit], minlength=cfg.grid_res**3) * cfg.c_occ
    sure = np.ones(cfg.grid_res**3, bool)
    sure[lin[hit & near_face]] = False  # a point on a cell face may land on either side in float32
    np.testing.assert_array_equal(got[sure], want[sure])


def test_surface_points_just_below_the_grids_lo_faces_are_no_ground_truth():
    """``mark_gt``: a placed surface point less than one cell below the grid's lo face on an axis (grid coordinate in
    (-1, 0)) lies outside the grid (the cell index is the floor, not the truncation); the ground-truth cells and
    their count against numpy."""
    import torch

    box = _box((0.6, 4.6, 4.0), (-10.5, 0.0, 2.3))  # x in [-10.8, -10.2]: within a cell below the grid's -x face
    sim = _sim([box], 3)
    yaw, trans = [0.0, math.pi / 2, 0.0], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [10.0, 0.0, -1.0]]
    sim.reset(yaw=yaw, translation=trans)  # below -x, -y (turned by 90 degrees); straddling z = 0 (moved down)
    cfg = sim.cfg
    lo, cs = np.asarray(cfg.grid_lo), (np.asarray(cfg.grid_hi) - np.asarray(cfg.grid_lo)) / cfg.grid_res
    pts = np.asarray(sim.pool.scenes[0].surface_points, np.float64)
    gt = sim.gt_mask.numpy().reshape(3, -1)
    for e in range(3):
        c, s = math.cos(yaw[e]), math.sin(yaw[e])
        g = (np.asarray(trans[e]) + pts @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T - lo) / cs

        def cells(gg):
            k = np.floor(gg).astype(int)
            k = k[np.all((k >= 0) & (k < cfg.grid_res), 1)]
            return set((k[:, 0] + cfg.grid_res * (k[:, 1] + cfg.grid_res * k[:, 2])).tolist())

        near = np.any(np.abs(g - np.round(g)) < 1e-4, 1)
        strict, loose = cells(g[~near]), cells(g) | cells(g[near] - 2e-4) | cells(g[near] + 2e-4)
        assert np.any(g[:, e if e < 2 else 2] < 0), "some points should lie below the lo face"
        got = set(np.nonzero(gt[e])[0].tolist())
        assert strict <= got <= loose, f"env {e}: extra {sorted(got - loose)[:5]}, missing {sorted(strict - got)[:5]}"
        assert int(sim.gt_count[e]) == len(got)


@wp.kernel
def _fine_lookup_kernel(points: wp.array(dtype=wp.vec3), scene: int, fl: FineLookup, out: wp.array(dtype=wp.int32)):
    t = wp.tid()
    out[t] = fine_voxel_index(points[t], scene, fl)


@pytest.mark.parametrize("by_reciprocal", [True, False])
def test_fine_voxel_lookup_matches_the_face_rule_in_python(by_reciprocal):
    """``fine_voxel_index`` on a hand-made two-scene brick map (``pool.brick_map``'s layout; the second scene's
    lattice is not a multiple of the bricks and its brick grid not a cube): points in and around the lattice, many
    within 1e-3 voxel of a face, an edge or a corner, against the rule in Python: the voxel holding the point, else
    the one across each near face, else the one across all of them; -1 outside the lattice or without a voxel. The
    voxel sizes are powers of two: the lookup multiplies by their reciprocals, or divides (``inv_size`` 0)."""
    from gennbv_warp.kernels.grid import exact_reciprocal
    from gennbv_warp.pool import brick_map

    rng = np.random.default_rng(5)
    lattices = [(np.array([0.0, 0.0, 0.0]), 0.5, np.array([4, 4, 4])),
                (np.array([-1.0, 2.0, 0.5]), 0.25, np.array([8, 11, 5]))]
    tables, masks, bases, bdims, orders, truths = [], [], [], [], [], []
    for _, _, dims in lattices:
        n = int(np.prod(dims))
        keys = np.nonzero(rng.random(n) < 0.4)[0]
        t, m, b, order, bd = brick_map(keys, dims)
        tables.append(t), masks.append(m), bases.append(b), bdims.append(bd), orders.append(order)
        truths.append(set(keys.tolist()))
    fl = FineLookup()
    cpu = "cpu"
    fl.origin = wp.array(np.stack([o for o, _, _ in lattices]).astype(np.float32), dtype=wp.vec3, device=cpu)
    fl.size = wp.array(np.array([s for _, s, _ in lattices], np.float32), device=cpu)
    fl.inv_size = wp.array(np.array([exact_reciprocal(s) if by_reciprocal else 0.0 for _, s, _ in lattices],
                                    np.float32), device=cpu)
    fl.dims = wp.array(np.stack([d for _, _, d in lattices]).astype(np.int32), dtype=wp.vec3i, device=cpu)
    fl.brick_dims = wp.array(np.stack(bdims).astype(np.int32), dtype=wp.vec3i, device=cpu)
    fl.brick_table = wp.array(np.concatenate(tables).astype(np.int32), device=cpu)
    fl.brick_table_offset = wp.array(np.array([0, len(tables[0])], np.int32), device=cpu)
    fl.brick_mask = wp.array(np.concatenate(masks), dtype=wp.uint64, device=cpu)
    fl.brick_base = wp.array(np.concatenate(bases).astype(np.int32), device=cpu)
    fl.brick_offset = wp.array(np.array([0, len(masks[0])], np.int32), device=cpu)
    kinds = {"own": 0, "face": 0, "all": 0, "none": 0}
    for s, (origin, size, dims) in enumerate(lattices):
        g = rng.uniform(-1.5, dims + 1.5, (3000, 3))
        near = rng.integers(-1, dims + 2, (3000, 3)) + rng.choice([-5e-4, 5e-4], (3000, 3))
        g = np.concatenate([g, np.where(rng.random((3000, 3)) < 0.6, near, g)])
        p = (origin + g * size).astype(np.float32)
        out = wp.zeros(len(p), dtype=wp.int32, device=cpu)
        wp.launch(_fine_lookup_kernel, len(p), [wp.array(p, dtype=wp.vec3, device=cpu), s, fl, out], device=cpu)
        got = out.numpy()
        for r, gg in enumerate((p.astype(np.float64) - origin) / size):
            c = np.floor(gg).astype(np.int64)
            fr = gg - c
            flip = np.where(fr < 1e-3, -1, np.where(fr > 1 - 1e-3, 1, 0))
            cands = [("own", c)] + [("face", c + np.eye(3, dtype=np.int64)[a] * flip[a]) for a in range(3) if flip[a]]
            cands += [("all", c + flip)] if flip.any() else []
            want, kind = -1, "none"
            for kd, q in cands:
                if np.all((q >= 0) & (q < dims)) and int(q[0] + dims[0] * (q[1] + dims[1] * q[2])) in truths[s]:
                    want, kind = int(q[0] + dims[0] * (q[1] + dims[1] * q[2])), kd
                    break
            kinds[kind] += 1
            key = -1 if got[r] < 0 else int(orders[s][got[r]])
            assert key == want, f"scene {s}, point g = {gg}: got voxel {key}, want {want} ({kind})"
    assert min(kinds.values()) >= 20, kinds  # each way of finding a voxel (and none) is exercised


def test_a_reset_clears_the_collision_flag_of_its_envs_only():
    """``clear_envs`` zeroes the collision flag of the envs it resets (the rest keep theirs)."""
    import torch

    sim = _sim([_box((1.0, 1.0, 1.0), (0.0, 0.0, 0.5))], 3)
    start = torch.tensor([[5.0, 5.0, 3.0, -0.3, 0.0]] * 3)
    sim.reset(poses=start)
    sim.step(torch.tensor([[-11.0, 5.0, 3.0, -0.3, 0.0]] * 3))  # out of the pose box: every move collides
    assert sim.collided.tolist() == [1, 1, 1]
    sim.reset(env_ids=[0, 2], poses=start[:2])
    assert sim.collided.tolist() == [0, 1, 0]


def test_frames_upsampled_past_the_image_resolution_repeat_pixels():
    """``downsample`` with obs_res > res (allowed): every frame pixel averages a footprint of at least one image
    pixel, here the one it falls in (nearest-neighbour upsampling), never an empty one (0 / 0)."""
    import torch

    sim = _sim([_box((3.0, 3.0, 3.0), (0.0, 0.0, 1.5))], 2, res=6, obs_res=16, num_frames=1)
    sim.reset(poses=torch.tensor([[6.0, 1.0, 4.0, -0.5, math.pi], [1.0, -6.0, 5.0, -0.6, math.pi / 2]]))
    gray = sim.gray.numpy()
    assert (gray > 0).any() and (gray == 0).any()
    rows = np.arange(16) * 6 // 16
    want = gray[:, rows][:, :, rows]
    frames = sim.frames.numpy()[:, 0]
    assert np.isfinite(frames).all()
    np.testing.assert_allclose(frames, want, rtol=0, atol=1e-6)
