"""DDA cell sets against a brute-force segment-box test; log-odds sums, classes and scanned cells against a numpy
replay."""

import math

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from gennbv_warp.kernels import camera, occupancy
from gennbv_warp.kernels.grid import Grid, divide, exact_reciprocal
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.simulator import SimCfg, Simulator

LO = np.array([-10.0, -10.0, 0.0])
HI = np.array([10.0, 10.0, 10.0])
TOL = 1e-4  # metres of overlap below which a cell counts as only touched (edge, corner, start face)


def run_trace(origins, dirs, t_end, is_hit, res, lo=LO, hi=HI):
    m = len(origins)
    out_cells = wp.zeros((m, 4 * res), dtype=wp.int32)
    out_end = wp.zeros((m, 4 * res), dtype=wp.int32)
    count = wp.zeros(m, dtype=wp.int32)
    grid = Grid()
    grid.lo, grid.cell, grid.res = wp.vec3(*lo), wp.vec3(*((hi - lo) / res)), res
    wp.launch(occupancy.trace, m, [
        wp.array(np.asarray(origins, np.float32), dtype=wp.vec3), wp.array(np.asarray(dirs, np.float32), dtype=wp.vec3),
        wp.array(np.asarray(t_end, np.float32)), wp.array(np.asarray(is_hit, np.int32)),
        grid, out_cells, out_end, count])
    c, e, k = out_cells.numpy(), out_end.numpy(), count.numpy()
    return [(c[r, :k[r]], e[r, :k[r]]) for r in range(m)]


def brute_force(o, d, t1, res, lo=LO, hi=HI):
    """{cell: overlap length in metres} of the segment o + t d, t in [0, t1], with every cell box (slab test)."""
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    cs = (hi - lo) / res
    idx = np.stack(np.meshgrid(*[np.arange(res)] * 3, indexing="ij"), -1).reshape(-1, 3)  # (i, j, k)
    bmin, bmax = lo + idx * cs, lo + (idx + 1) * cs
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (bmin - o) / d, (bmax - o) / d
    t_lo = np.where(d == 0, np.where((o >= bmin) & (o <= bmax), -np.inf, np.inf), np.minimum(ta, tb))
    t_hi = np.where(d == 0, np.where((o >= bmin) & (o <= bmax), np.inf, -np.inf), np.maximum(ta, tb))
    a = np.maximum(t_lo.max(1), 0.0)
    b = np.minimum(t_hi.min(1), t1)
    length = (b - a) * np.linalg.norm(d)
    lin = idx[:, 0] + res * (idx[:, 1] + res * idx[:, 2])
    return dict(zip(lin.tolist(), length.tolist()))


def test_dda_cells_match_brute_force():
    rng = np.random.default_rng(1)
    m, res = 400, 8
    origins = rng.uniform(LO - 4, HI + 4, (m, 3))
    ends = rng.uniform(LO - 4, HI + 4, (m, 3))
    # some rays start inside, some end inside, a few axis-parallel ones
    origins[:150] = rng.uniform(LO, HI, (150, 3))
    ends[100:250] = rng.uniform(LO, HI, (150, 3))
    ends[250:270, 1:] = origins[250:270, 1:]
    is_hit = rng.integers(0, 2, m)
    origins, ends = origins.astype(np.float32), ends.astype(np.float32)
    dirs = ends - origins
    traced = run_trace(origins, dirs, np.ones(m), is_hit, res)
    nonempty = 0
    for r in range(m):
        cells, is_end = traced[r]
        ref = brute_force(origins[r], dirs[r], 1.0, res)
        strict = {c for c, v in ref.items() if v > TOL}
        loose = {c for c, v in ref.items() if v > -TOL}
        got = set(cells.tolist())
        end_inside = bool(np.all(ends[r] >= LO) and np.all(ends[r] <= HI))
        g = (ends[r].astype(np.float64) - LO) / ((HI - LO) / res) + occupancy.END_BIAS
        e = np.floor(g).astype(int)
        if is_hit[r] and end_inside and np.all(e < res):  # the end cell: the end point nudged towards +x, +y, +z
            loose.add(int(e[0] + res * (e[1] + res * e[2])))
        assert len(got) == len(cells), f"ray {r}: a cell visited twice"
        assert strict <= got <= loose, f"ray {r}: missing {strict - got}, extra {got - loose}"
        # consecutive cells share a face
        ijk = np.stack([cells % res, (cells // res) % res, cells // res**2], 1)
        assert np.all(np.abs(np.diff(ijk, axis=0)).sum(1) == 1)
        n_end = int(is_end.sum())
        if np.all(np.abs(g - np.round(g)) > 1e-4):  # not near a cell face: the end cell is unambiguous
            assert n_end == (1 if is_hit[r] and end_inside and np.all(e < res) and len(cells) else 0)
            if n_end:
                assert is_end[-1] == 1 and cells[-1] == e[0] + res * (e[1] + res * e[2])
        nonempty += len(cells) > 0
    assert nonempty > m // 2


def scenes():
    a = trimesh.creation.box(extents=(6.0, 4.0, 3.0))
    a.apply_translation((0.0, 0.0, 1.5))
    b = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    b.apply_translation((0.5, 0.0, 2.0))
    return [scene_from_trimesh(a, "box", num_samples=3000), scene_from_trimesh(b, "ball", num_samples=3000)]


@wp.kernel
def pixel_segments(
    cams: wp.array2d(dtype=wp.vec3),
    depth: wp.array3d(dtype=wp.float32),
    rays_res: int,
    origins: wp.array3d(dtype=wp.vec3),
    dirs: wp.array3d(dtype=wp.vec3),
    t_end: wp.array3d(dtype=wp.float32),
):
    """The integrate kernel's segments (same pixel subset and ray math), for the replay."""
    n, a, b = wp.tid()
    h = depth.shape[1]
    i = ((2 * a + 1) * h) // (2 * rays_res)
    j = ((2 * b + 1) * depth.shape[2]) // (2 * rays_res)
    origins[n, a, b] = cams[n, 0]
    dirs[n, a, b] = camera.cam_ray(cams, n, 0, i, j, h, depth.shape[2])
    t_end[n, a, b] = depth[n, i, j]


def segments(sim, rr):
    cfg, n = sim.cfg, sim.num_envs
    o = wp.zeros((n, rr, rr), dtype=wp.vec3)
    d = wp.zeros((n, rr, rr), dtype=wp.vec3)
    t = wp.zeros((n, rr, rr), dtype=wp.float32)
    wp.launch(pixel_segments, (n, rr, rr), [sim._cams, wp.from_torch(sim.depth), rr, o, d, t])
    return o.numpy().reshape(n, -1, 3), d.numpy().reshape(n, -1, 3), t.numpy().reshape(n, -1)


def replay(sim, grid, rr):
    """One step of the numpy reference over the traced cell lists, then clamp. Every pixel's ray (rr == res): c_free
    on each cell, c_occ on the end cell. A strided rr^2 subset (rr < res): every hit pixel adds c_occ to its end
    cell; the subset's rays add c_free times the pixel block they stand for to the other cells."""
    cfg, n, res = sim.cfg, sim.num_envs, sim.cfg.res
    lo, hi = np.asarray(cfg.grid_lo, np.float64), np.asarray(cfg.grid_hi, np.float64)
    split = rr < res
    o, d, t = segments(sim, rr)
    edges = (np.arange(rr + 1) * res) // rr
    block = np.outer(np.diff(edges), np.diff(edges)).reshape(-1)
    for e in range(n):
        hit = t[e] < cfg.far
        keep = hit | cfg.integrate_misses
        weight = block[keep] if split and cfg.integrate_weight_free else np.ones(keep.sum(), np.int64)
        traced = run_trace(o[e][keep], d[e][keep], t[e][keep], hit[keep], cfg.grid_res, lo, hi)
        for (cells, is_end), wgt in zip(traced, weight):
            for c, end in zip(cells, is_end):
                if not end:
                    grid[e, c] += cfg.c_free * wgt
                elif not split:
                    grid[e, c] += cfg.c_occ
    if split:
        o, d, t = segments(sim, res)
        for e in range(n):
            hit = t[e] < cfg.far
            for cells, is_end in run_trace(o[e][hit], d[e][hit], t[e][hit], np.ones(hit.sum()), cfg.grid_res, lo, hi):
                if len(cells) and is_end[-1]:
                    grid[e, cells[-1]] += cfg.c_occ
    np.clip(grid, cfg.l_min, cfg.l_max, out=grid)


def end_cells(sim):
    """Per env, the set of end cells (traced) of every hit pixel of the current view."""
    cfg = sim.cfg
    lo, hi = np.asarray(cfg.grid_lo, np.float64), np.asarray(cfg.grid_hi, np.float64)
    o, d, t = segments(sim, cfg.res)
    out = []
    for e in range(sim.num_envs):
        hit = t[e] < cfg.far
        traced = run_trace(o[e][hit], d[e][hit], t[e][hit], np.ones(hit.sum()), cfg.grid_res, lo, hi)
        out.append({int(c[-1]) for c, end in traced if len(c) and end[-1]})
    return out


def max_end_cells_per_block(sim, rr):
    """Most distinct end cells among the hit pixels of one rr x rr pixel block (numpy, float64)."""
    cfg, res = sim.cfg, sim.cfg.res
    o, d, t = segments(sim, res)
    lo, cs = np.asarray(cfg.grid_lo), (np.asarray(cfg.grid_hi) - np.asarray(cfg.grid_lo)) / cfg.grid_res
    cell = np.floor((o + t[..., None] * d - lo) / cs + occupancy.END_BIAS).astype(int)
    lin = cell[..., 0] + cfg.grid_res * (cell[..., 1] + cfg.grid_res * cell[..., 2])
    inside = (t < cfg.far) & np.all((cell >= 0) & (cell < cfg.grid_res), -1)
    rows = (np.arange(res) * rr) // res
    block = (rows[:, None] * rr + rows[None, :]).reshape(-1)
    return max(len(set(lin[e][inside[e] & (block == k)].tolist())) for e in range(len(t)) for k in range(rr * rr))


def classes(grid, cfg):
    lp = np.log(cfg.occ_threshold / (1 - cfg.occ_threshold))
    occ = grid * cfg.logodds_unit > lp + 1e-12
    return np.where(occ, 2, np.where(grid != 0, 1, 0))


# (integrate_res 2, no block limit: 8 x 8 px blocks with more distinct end cells than the END_SLOTS registers)
@pytest.mark.parametrize("integrate_res,integrate_misses,grid_res,c_free,weight,max_block", [
    (None, True, 12, -1, True, 8), (6, False, 10, -3, True, 8), (8, True, 12, -1, False, 8),
    (2, True, 12, -1, True, None), (5, True, 12, -1, True, 8)])
def test_log_odds_match_numpy_replay(integrate_res, integrate_misses, grid_res, c_free, weight, max_block):
    cfg = SimCfg(res=16, obs_res=16, grid_res=grid_res, integrate_res=integrate_res, integrate_misses=integrate_misses,
                 integrate_weight_free=weight, c_free=c_free, c_occ=20, l_min=-30, l_max=45,
                 grid_lo=(-8.0, -8.0, 0.0), grid_hi=(8.0, 8.0, 9.0), integrate_max_block=max_block,
                 store_occupancy_prob=True)
    sim = Simulator(scenes(), 2, cfg)
    rr = cfg.rays_res()
    assert rr == (integrate_res or cfg.res)
    rng = np.random.default_rng(2)
    grid = np.zeros((2, grid_res**3), np.int64)
    poses0 = torch.tensor([[6.0, 1.0, 5.0, -0.6, math.pi], [-1.0, -6.5, 4.0, -0.4, math.pi / 2]])
    sim.reset(yaw=[0.3, -1.0], scale=[1.0, 1.3], poses=poses0)
    replay(sim, grid, rr)
    scanned = end_cells(sim)
    for _ in range(4):
        ang = rng.uniform(-math.pi, math.pi, 2)
        cam = np.c_[6.5 * np.cos(ang), 6.5 * np.sin(ang), rng.uniform(2, 8, 2)]
        poses = np.c_[cam, -np.arctan2(cam[:, 2] - 1.5, 6.5) + rng.uniform(-0.2, 0.2, 2), ang + math.pi]
        sim.step(torch.as_tensor(poses, dtype=torch.float32))
        replay(sim, grid, rr)
        scanned = [a | b for a, b in zip(scanned, end_cells(sim))]
    if max_block is None:  # the register slots overflowed (flushed mid-block) in some block of the last view
        assert max_end_cells_per_block(sim, rr) > occupancy.END_SLOTS
    got = sim.log_odds.numpy().reshape(2, -1)
    # the replay indexes cells i + R (j + R k); the view is [n, k, j, i] of the same linear order
    np.testing.assert_array_equal(got, grid)
    np.testing.assert_array_equal(sim.voxel_class.numpy().reshape(2, -1), classes(grid, cfg))
    prob = 1 / (1 + np.exp(-grid * cfg.logodds_unit))
    np.testing.assert_allclose(sim.occupancy_prob.numpy().reshape(2, -1), prob, rtol=1e-5)
    assert (grid == cfg.l_min).any() and (grid == cfg.l_max).any(), "the clamp should be exercised"
    # the indexing convention: linear cell i + R (j + R k) is view element [n, k, j, i]
    i, j, k = 3, 5, 7
    assert sim.log_odds[0, k, j, i] == grid[0, i + grid_res * (j + grid_res * k)]
    # scanned coverage: ground-truth cells holding the end of some hit ray since the reset, over ground-truth cells
    gt = sim.gt_mask.numpy().reshape(2, -1)
    for e in range(2):
        truth = set(np.nonzero(gt[e])[0].tolist())
        occupied = set(np.nonzero(grid[e] > 0)[0].tolist()) & truth
        assert occupied <= scanned[e]
        assert float(sim.scanned_coverage[e]) == pytest.approx(len(scanned[e] & truth) / len(truth), abs=1e-7)
        assert float(sim.occupancy_coverage[e]) == pytest.approx(len(occupied) / len(truth), abs=1e-7)


def test_end_on_a_cell_face_lands_on_its_plus_side():
    """A hit exactly on a cell face ends in the cell above it, from either side (as a surface point on the face)."""
    res = 8  # cells 2.5 x 2.5 x 1.25 m: z = 2.5 is a face between k = 1 and k = 2
    o = np.array([[0.4, 0.3, 5.3], [0.4, 0.3, 0.3], [-3.3, 0.3, 2.0], [7.4, 0.3, 2.0]], np.float32)
    e = np.array([[0.4, 0.3, 2.5], [0.4, 0.3, 2.5], [0.0, 0.3, 2.0], [0.0, 0.3, 2.0]], np.float32)
    traced = run_trace(o, e - o, np.ones(4), np.ones(4, np.int32), res)
    want = [(4, 4, 2), (4, 4, 2), (4, 4, 1), (4, 4, 1)]  # x = 0 is the face between i = 3 and i = 4
    for (cells, is_end), (i, j, k) in zip(traced, want):
        assert is_end[-1] == 1 and cells[-1] == i + res * (j + res * k)
        assert is_end[:-1].sum() == 0


def test_ties_step_x_then_y_then_z():
    """Boundaries crossed at the same ray parameter are stepped x first, then y, then z (``walk_next``): a diagonal
    ray from a cell centre crosses all three at once; with a z step twice as long, x and y tie."""
    res = 8  # cells 2.5 x 2.5 x 1.25 m
    o = np.array([[-8.75, -8.75, 0.625], [-8.75, -8.75, 0.625]], np.float32)  # the centre of cell (0, 0, 0)
    d = np.array([[2.5, 2.5, 1.25], [2.5, 2.5, 0.625]], np.float32)  # per step: one cell on each axis / z half a cell
    (cells, _), (cells_2, _) = run_trace(o, d, np.full(2, 100.0), np.zeros(2, np.int32), res)
    ijk = np.stack([cells % res, (cells // res) % res, cells // res**2], 1)
    moves = np.argmax(np.diff(ijk, axis=0), axis=1)
    assert len(moves) >= 20 and np.all(moves == np.arange(len(moves)) % 3), moves
    ijk = np.stack([cells_2 % res, (cells_2 // res) % res, cells_2 // res**2], 1)
    moves = np.argmax(np.diff(ijk, axis=0), axis=1)
    # x and y tie at every crossing; z crosses at odd half-cells, alone, between them
    assert len(moves) >= 15 and np.array_equal(moves[:5], [0, 1, 2, 0, 1]), moves


@wp.kernel
def pixel_coords(h: int, cols: wp.array(dtype=wp.float32), rows: wp.array(dtype=wp.float32)):
    """``camera.cam_ray``'s image-plane coordinates of pixel column / row i of an h-pixel axis, as the kernels compute
    them (the ray through them is ``ray_through``'s)."""
    i = wp.tid()
    cols[i] = (float(i) + 0.5) / float(h) * 2.0 - 1.0
    rows[i] = 1.0 - (float(i) + 0.5) / float(h) * 2.0


@pytest.mark.parametrize("pixels", [1, 7, 22, 64, 100, 333, 400])
def test_block_rays_are_the_split_and_the_kernels_own_coordinates(pixels):
    """``occupancy.block_rays``: block k = a r + b of an h x w image (w = h + 3) covers rows [a h // r, (a + 1) h // r)
    and the like for columns, its ray's pixel is ((2 a + 1) h // (2 r), (2 b + 1) w // (2 r)), and that pixel's
    coordinates have the bits the kernels compute (a table that rounds differently would walk other rays than the
    cast's)."""
    h, w = pixels, pixels + 3
    cols, rows = wp.zeros(w, dtype=wp.float32), wp.zeros(w, dtype=wp.float32)
    wp.launch(pixel_coords, w, [w, cols, wp.zeros(w, dtype=wp.float32)])
    wp.launch(pixel_coords, h, [h, wp.zeros(h, dtype=wp.float32), rows])
    for rr in sorted({1, 2, 3, max(1, pixels // 8), max(1, pixels // 2), pixels}):
        k = np.arange(rr)
        r = occupancy.block_rays(h, w, rr, "cpu").numpy().reshape(rr, rr)
        np.testing.assert_array_equal(r["row"], np.repeat(((2 * k + 1) * h // (2 * rr))[:, None], rr, 1))
        np.testing.assert_array_equal(r["col"], np.repeat(((2 * k + 1) * w // (2 * rr))[None, :], rr, 0))
        np.testing.assert_array_equal(r["pixels"], np.outer(np.diff(np.arange(rr + 1) * h // rr),
                                                            np.diff(np.arange(rr + 1) * w // rr)))
        np.testing.assert_array_equal(r["up"].view(np.uint32), rows.numpy()[r["row"]].view(np.uint32))
        np.testing.assert_array_equal(r["right"].view(np.uint32), cols.numpy()[r["col"]].view(np.uint32))


@wp.kernel
def _divided(x: wp.array(dtype=wp.float32), d: float, inv: float, out: wp.array2d(dtype=wp.float32)):
    t = wp.tid()
    out[t, 0] = x[t] / d
    out[t, 1] = divide(x[t], d, inv)


@pytest.mark.parametrize("d", [0.25, 0.5, 1.0, 2.0, 1.0 / 1024.0, 0.3, 1.25, 20.0 / 7.0])
def test_divide_by_an_exact_reciprocal_has_the_bits_of_a_division(d):
    """``grid.divide`` multiplies by ``exact_reciprocal(d)`` only when d is a power of two, and then gives x / d bit
    for bit (negative, tiny and large x included); any other d divides (reciprocal 0)."""
    inv = exact_reciprocal(d)
    assert (inv != 0.0) == (math.frexp(d)[0] == 0.5)
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-30.0, 30.0, 5000), rng.normal(0.0, 1e-30, 500), [0.0, -0.0, 1e30, -3e-38]])
    x = wp.array(x.astype(np.float32))
    out = wp.zeros((len(x), 2), dtype=wp.float32)
    wp.launch(_divided, len(x), [x, float(np.float32(d)), float(inv), out])
    got = out.numpy().view(np.uint32)
    np.testing.assert_array_equal(got[:, 1], got[:, 0])


def test_walks_cross_the_largest_grid_to_its_far_face():
    """At grid_res 1024, ``Walk.left``'s 10 bits an axis hold 1023 cells to go: a ray through a row of cell centres
    along each axis, both ways, from outside to outside, passes all 1024 cells of its row and stops at the grid's
    far face (a field too narrow, or one borrowing from its neighbour, stops it early or lets it walk on)."""
    res = 1024
    lo, hi = np.zeros(3), np.full(3, float(res))  # 1 m cells: every coordinate below is exact in float32
    origins, dirs, want = [], [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            o = np.array([300.5, 700.5, 511.5])
            o[axis] = -5.0 if sign > 0 else res + 5.0
            d = np.zeros(3)
            d[axis] = sign * (res + 10.0)
            cells = np.tile(np.floor(o).astype(np.int64), (res, 1))
            cells[:, axis] = np.arange(res) if sign > 0 else np.arange(res)[::-1]
            origins.append(o), dirs.append(d), want.append(cells[:, 0] + res * (cells[:, 1] + res * cells[:, 2]))
    traced = run_trace(origins, dirs, np.ones(6), np.zeros(6), res, lo, hi)
    for (cells, is_end), w in zip(traced, want):
        np.testing.assert_array_equal(cells, w)
        assert not is_end.any()
