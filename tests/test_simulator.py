"""Simulator: N envs on different scenes equal N single-env runs; load_state; graph replay; buffers and errors."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from gennbv_warp.pool import ScenePool
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.simulator import SimCfg, Simulator

N = 4
STATE = ("poses", "depth", "gray", "frames", "log_odds", "occupancy_coverage", "scanned_coverage", "surface_coverage",
         "collided", "scene_ids")


def make_scenes():
    a = trimesh.creation.box(extents=(6.0, 4.0, 3.0)).apply_translation((0.0, 0.0, 1.5))
    b = trimesh.creation.icosphere(subdivisions=2, radius=2.5).apply_translation((0.0, 0.0, 2.5))
    c1 = trimesh.creation.box(extents=(4.0, 4.0, 2.0)).apply_translation((0.0, 0.0, 1.0))
    c2 = trimesh.creation.box(extents=(1.0, 2.0, 4.0)).apply_translation((1.0, 0.5, 2.0))
    meshes = [a, b, trimesh.util.concatenate([c1, c2])]
    return [scene_from_trimesh(m, f"s{i}", num_samples=4000) for i, m in enumerate(meshes)]


def orbit(k):
    """[N, 5] poses on a circle around the origin looking at it; step k of a trajectory."""
    ang = np.linspace(0, 2 * math.pi, N, endpoint=False) + 0.9 * k
    z = 2.0 + 1.5 * ((np.arange(N) + k) % 3)
    cam = np.c_[7 * np.cos(ang), 7 * np.sin(ang), z]
    return torch.as_tensor(np.c_[cam, -np.arctan2(z - 1.5, 7.0), ang + math.pi], dtype=torch.float32)


RESET = dict(scene_ids=[0, 1, 2, 1], yaw=[0.0, 0.5, -2.0, 1.0], scale=[1.0, 1.3, 0.8, 1.0],
             translation=[[0.0, 0.0, 0.0], [1.0, -0.5, 0.0], [-0.7, 0.2, 0.0], [0.0, 1.5, 0.0]])


@pytest.fixture(scope="module")
def pool():
    return ScenePool(make_scenes())


@pytest.fixture(scope="module")
def cfg():
    return SimCfg(res=20, obs_res=10, grid_res=12, num_frames=3)


def state(sim, envs=slice(None)):
    return {k: getattr(sim, k)[envs].clone() for k in STATE}


def test_batched_equals_single_env_runs(pool, cfg):
    sim = Simulator(pool, N, cfg)
    sim.reset(**RESET)
    singles = []
    for e in range(N):
        s = Simulator(pool, 1, cfg)
        s.reset(**{k: [v[e]] for k, v in RESET.items()})
        singles.append(s)
    for k in range(3):
        poses = orbit(k)
        if k == 2:
            poses[1, :3] = torch.tensor([0.5, 0.0, 2.0])  # env 1 flies into its ball: a collision
        sim.step(poses)
        for e, s in enumerate(singles):
            s.step(poses[e:e + 1])
    assert int(sim.collided[1]) == 1 and int(sim.collided.sum()) == 1
    for e, s in enumerate(singles):
        got, ref = state(sim, slice(e, e + 1)), state(s)
        for key in STATE:
            assert torch.equal(got[key], ref[key]), f"env {e}: {key} differs from the single-env run"
    assert torch.all(sim.coverage > 0.1)


def test_partial_reset_and_load_state(pool, cfg):
    sim = Simulator(pool, N, cfg)
    sim.reset(**RESET)
    sim.step(orbit(0))
    sim.step(orbit(1))
    # a second simulator takes envs 3, 1, 1 and both make the same move
    other = Simulator(pool, 3, SimCfg(res=12, obs_res=10, grid_res=12, num_frames=3))
    other.load_state(sim, torch.tensor([3, 1, 1]))
    for key in ("poses", "frames", "log_odds", "coverage", "scanned_coverage", "surface_coverage", "scene_ids"):
        assert torch.equal(getattr(other, key), getattr(sim, key)[[3, 1, 1]]), key
    assert torch.equal(other.gt_mask, sim.gt_mask[[3, 1, 1]])
    # a twin with the same config carries on exactly as its source, step for step (every piece of state was
    # copied: a missing one, e.g. the scanned cells, shows in a later step's coverage)
    twin = Simulator(pool, 2, cfg)
    twin.load_state(sim, torch.tensor([3, 1]))
    for key in STATE:
        assert torch.equal(getattr(twin, key), getattr(sim, key)[[3, 1]]), key
    for k in (2, 3):
        sim.step(orbit(k))
        twin.step(orbit(k)[[3, 1]])
        for key in STATE:
            assert torch.equal(getattr(twin, key), getattr(sim, key)[[3, 1]]), (k, key)
        np.testing.assert_array_equal(twin.seen_fine_voxels(0), sim.seen_fine_voxels(3))
    # partial reset: env 2 starts over on scene 0, the others keep their state
    before = state(sim)
    sim.reset(env_ids=torch.tensor([2]), scene_ids=[0])
    after = state(sim)
    for key in STATE:
        assert torch.equal(after[key][[0, 1, 3]], before[key][[0, 1, 3]]), key
    fresh = Simulator(pool, 1, cfg)
    fresh.reset(scene_ids=[0])
    for key in STATE:
        assert torch.equal(after[key][2:3], state(fresh)[key]), key


def test_graph_replay_equals_launches(pool, cfg):
    a = Simulator(pool, N, replace(cfg, store_occupancy_prob=True, store_hits=True))
    b = Simulator(pool, N, replace(cfg, store_occupancy_prob=True, store_hits=True))
    a.reset(**RESET)
    b.reset(**RESET)
    b.capture_graph()
    for k in range(3):
        a.step(orbit(k))
        b.step(orbit(k))
        sa, sb = state(a), state(b)
        for key in STATE:
            assert torch.equal(sa[key], sb[key]), key
        assert torch.equal(a.occupancy_prob, b.occupancy_prob) and torch.equal(a.hits, b.hits)


def test_optional_views_are_asked_for_in_the_config(pool, cfg):
    """The optional buffers exist from construction, change nothing else, and are named when missing."""
    plain = Simulator(pool, N, cfg)
    full = Simulator(pool, N, replace(cfg, store_hits=True, store_occupancy_prob=True))
    hits_bytes = cfg.res * cfg.res * 3 * 4  # a vec3 f32 world point a pixel
    prob_bytes = cfg.grid_res**3 * 4
    assert full.bytes_per_env() == plain.bytes_per_env() + hits_bytes + prob_bytes
    for s in (plain, full):
        s.reset(**RESET)
        s.step(orbit(0))
    for key in STATE:
        assert torch.equal(getattr(plain, key), getattr(full, key)), key
    with pytest.raises(AttributeError, match="store_hits"):
        plain.hits
    with pytest.raises(AttributeError, match="store_occupancy_prob"):
        plain.occupancy_prob
    ref = 1.0 / (1.0 + np.exp(-full.log_odds.numpy().astype(np.float64) * cfg.logodds_unit))
    np.testing.assert_allclose(full.occupancy_prob.numpy(), ref, rtol=1e-6)
    # hits: camera + depth * the pixel's ray (d . f = 1), checked at the centre pixel of a top-down view
    top = Simulator(pool, 1, replace(cfg, store_hits=True))
    c = cfg.res // 2
    p = top.hits[0, c, c].numpy()
    assert p[2] == pytest.approx(float(top.poses[0, 2]) - float(top.depth[0, c, c]), abs=1e-4)
    # gt_mask: from the bit set on access, as a 0/1 grid of the cells that hold surface points (numpy reference)
    pts = np.asarray(pool.scenes[0].surface_points, np.float64)
    cell = (np.asarray(cfg.grid_hi) - np.asarray(cfg.grid_lo)) / cfg.grid_res
    ijk = np.floor((pts - np.asarray(cfg.grid_lo)) / cell).astype(int)
    ijk = ijk[np.all((ijk >= 0) & (ijk < cfg.grid_res), 1)]
    want = np.zeros((cfg.grid_res,) * 3, np.int32)
    want[ijk[:, 2], ijk[:, 1], ijk[:, 0]] = 1
    np.testing.assert_array_equal(top.gt_mask[0].numpy(), want)


def test_buffers_views_and_memory(pool):
    cfg = SimCfg()  # the default config: 64^2 images and frames, K = 2, 20^3 grid
    sim = Simulator(pool, 2, cfg)
    assert sim.depth.shape == (2, 64, 64) and sim.gray.shape == (2, 64, 64)
    assert sim.frames.shape == (2, 2, 64, 64) and sim.log_odds.shape == (2, 20, 20, 20)
    assert sim.log_odds.dtype == torch.int32 and sim.coverage.shape == (2,)
    # zero-copy: the views alias the warp buffers (gray is the ring's newest slot; frames is put in order on access)
    assert sim.gray.data_ptr() == wp.to_torch(sim._frames)[:, sim._ring.newest].data_ptr()
    assert torch.allclose(sim.poses, torch.tensor(cfg.initial_pose).expand(2, 5))
    # memory: every exposed view lies in a counted buffer, and besides them there are the three bit sets
    # (ground-truth and scanned cells, seen fine voxels: 1 bit each) and small per-env state, nothing large
    views = [sim.poses, sim.depth, sim.frames, sim.log_odds, sim.occupancy_coverage, sim.scanned_coverage,
             sim.surface_coverage, sim.collided, sim.scene_ids, sim.env_yaw, sim.env_scale, sim.env_translation,
             sim.gt_count]
    view_bytes = sum(v.numel() * v.element_size() for v in views) / 2
    bit_bytes = (2 * 20**3 + pool.max_fine) / 8
    total = sim.bytes_per_env()
    assert sum(sim.bytes_per_env_by_buffer().values()) == total
    assert view_bytes + bit_bytes <= total <= view_bytes + bit_bytes + 512
    assert total < 100_000
    assert Simulator(pool, 5, cfg).bytes_per_env() == total  # per env: nothing shared is counted


def test_default_bvh_constructor_per_device(monkeypatch):
    """None builds cuBQL trees on CUDA when Warp has them (>= 1.18), Warp's own default otherwise; a name is kept."""
    import gennbv_warp.pool as pool_module

    assert pool_module.resolve_bvh_constructor(None, "cpu") is None
    assert pool_module.resolve_bvh_constructor("median", "cpu") == "median"

    class FakeCuda:
        is_cuda = True

    monkeypatch.setattr(pool_module.wp, "get_device", lambda device=None: FakeCuda())
    for version, built_with_cubql, expected in (("1.18.0", True, "cubql"), ("1.20.1", True, "cubql"),
                                                ("1.20.1", False, None), ("1.17.3", True, None), ("1.9.0", True, None)):
        monkeypatch.setattr(pool_module.wp.config, "version", version)
        monkeypatch.setattr(pool_module.wp, "is_cubql_available", lambda: built_with_cubql, raising=False)
        assert pool_module.resolve_bvh_constructor(None, "cuda:0") == expected, (version, built_with_cubql)
        assert pool_module.resolve_bvh_constructor("lbvh", "cuda:0") == "lbvh"


def test_errors(pool):
    with pytest.raises(ValueError):
        SimCfg(integrate_res=0).validate()
    with pytest.raises(ValueError):
        SimCfg(integrate_max_block=0).validate()
    with pytest.raises(ValueError, match="bvh_constructor"):
        SimCfg(bvh_constructor="octree").validate()
    for pieces in (0, 2.0):
        with pytest.raises(ValueError, match="collision_pieces must be an int >= 1"):
            SimCfg(collision_pieces=pieces).validate()
    with pytest.raises(ValueError, match="shared ScenePool"):
        Simulator(pool, 2, SimCfg(res=8, obs_res=8, bvh_constructor="median"))
    sim = Simulator(pool, 2, SimCfg(res=8, obs_res=8))
    with pytest.raises(ValueError):
        sim.step(torch.zeros(3, 5))
    with pytest.raises(ValueError):
        sim.reset(scene_ids=[5, 0])
    with pytest.raises(ValueError):
        sim.load_state(sim, torch.tensor([0]))


@pytest.mark.parametrize("reject", [False, True])
def test_non_finite_poses_are_never_stored(pool, reject):
    """A NaN or infinite target counts as a collision and the camera stays where it was (the task sanitizes actions;
    this holds for direct callers of ``Simulator.step`` too)."""
    sim = Simulator(pool, 4, SimCfg(res=8, obs_res=8, reject_colliding=reject))
    before = sim.poses.clone()
    target = before.clone()
    target[0, 0] = float("nan")
    target[1, 3] = float("inf")
    target[2, 4] = -float("inf")
    target[3, 2] = 8.0  # a finite, free move
    sim.step(target)
    assert sim.collided.tolist() == [1, 1, 1, 0]
    torch.testing.assert_close(sim.poses[:3], before[:3], rtol=0, atol=0)
    torch.testing.assert_close(sim.poses[3], target[3], rtol=0, atol=0)
    assert torch.isfinite(sim.depth).all() and torch.isfinite(sim.coverage).all()


def test_integrate_res_rule():
    assert SimCfg().rays_res() == 32  # the default at 64^2: 2 x 2 px blocks
    assert SimCfg(res=16).rays_res() == 16 and SimCfg(integrate_res=None).rays_res() == 64
    assert SimCfg(res=400).rays_res() == 50  # blocks of at most 8 x 8 px
    assert SimCfg(res=400, integrate_max_block=None).rays_res() == 32
    assert SimCfg(res=400, integrate_res=100).rays_res() == 100


def test_strided_integration_marks_the_same_fine_voxels(pool, cfg):
    """The fine surface voxels are marked per hit pixel inside the integration's pixel blocks: the seen sets do not
    depend on integrate_res (the per-pixel run is checked against trimesh in test_kernels_coverage)."""
    sims = [Simulator(pool, N, SimCfg(res=20, obs_res=10, grid_res=12, num_frames=3, integrate_res=r))
            for r in (None, 4, 7)]
    for s in sims:
        s.reset(**RESET)
        for k in range(2):
            s.step(orbit(k))
    for s in sims[1:]:
        assert torch.equal(s.surface_coverage, sims[0].surface_coverage)
        for e in range(N):
            np.testing.assert_array_equal(s.seen_fine_voxels(e), sims[0].seen_fine_voxels(e))
    assert torch.all(sims[0].surface_coverage > 0.02)


def test_bind_occupancy_prob(pool, cfg):
    g = cfg.grid_res
    a = Simulator(pool, N, replace(cfg, store_occupancy_prob=True))
    b = Simulator(pool, N, cfg)
    for s in (a, b):
        s.reset(**RESET)
        s.step(orbit(0))
    prob_a = a.occupancy_prob  # a's own buffer (store_occupancy_prob)
    b.capture_graph()
    core = b.bytes_per_env()
    obs = torch.full((N, 4, g, g, g), -7.0)
    b.bind_occupancy_prob(obs[:, 0])  # a strided view: written in place, filled at once
    assert b.bytes_per_env() == core and b.occupancy_prob.data_ptr() == obs.data_ptr()
    ref = 1.0 / (1.0 + np.exp(-b.log_odds.numpy().astype(np.float64) * cfg.logodds_unit))
    np.testing.assert_allclose(obs[:, 0].numpy(), ref, rtol=1e-6)
    for k in (1, 2):  # the (re-captured) graph replay and a partial reset write into the bound view
        a.step(orbit(k))
        b.step(orbit(k))
        assert torch.equal(obs[:, 0], prob_a)
    a.reset(env_ids=torch.tensor([2]))
    b.reset(env_ids=torch.tensor([2]))
    assert torch.equal(obs[:, 0], prob_a) and torch.all(obs[:, 1:] == -7.0)
    np.testing.assert_array_equal(b.voxel_class.numpy(), np.where(b.log_odds.numpy() > 0, 2,
                                                                   (b.log_odds.numpy() != 0).astype(int)))
    # a's own buffer is counted; binding it away frees it from the count
    own = a.bytes_per_env()
    a.bind_occupancy_prob(torch.zeros(N, g, g, g))
    assert a.bytes_per_env() == own - 4 * g**3
    with pytest.raises(ValueError, match="shape"):
        b.bind_occupancy_prob(torch.zeros(N, g, g, g + 1))
    with pytest.raises(ValueError, match="float32"):
        b.bind_occupancy_prob(torch.zeros(N, g, g, g, dtype=torch.float16))
    with pytest.raises(ValueError, match="contiguous"):
        b.bind_occupancy_prob(torch.zeros(N, g, g, g).transpose(1, 3))
    with pytest.raises(TypeError):
        b.bind_occupancy_prob(np.zeros((N, g, g, g), np.float32))


@pytest.mark.parametrize("grid_res, kernel", [(13, "update_cells"), (14, "update_cells_x4")])
def test_update_cells_matches_numpy(pool, grid_res, kernel):
    """The step's ``update_cells`` clamps every cell, writes its probability 1 / (1 + exp(-L unit)) and counts the
    occupied ground-truth cells, the scanned ground-truth cells (scanned bits on other cells left out) and the seen
    fine voxels as numpy does, at grid sizes whose cells do not split evenly over its threads' strides: 13^3 cells
    one by one, 14^3 in groups of 4 (``update_cells_x4``)."""
    cfg = SimCfg(res=16, obs_res=16, integrate_res=8, grid_res=grid_res, store_occupancy_prob=True)
    sim = Simulator(pool, 3, cfg)
    assert dict(sim._step_cmds)["update_cells"].kernel.func.__name__ == kernel
    sim.step(torch.tensor([[6.0, 1.0, 5.0, -0.6, math.pi], [-1.0, -6.5, 4.0, -0.4, math.pi / 2],
                           [0.5, 7.0, 6.0, -0.7, -math.pi / 2]]))
    state = sim._log_odds_2d.numpy().copy()
    state[:, ::7] = cfg.l_max + 5  # cells past both ends of the clamp
    state[:, 3::11] = cfg.l_min - 3
    sim._log_odds_2d.assign(state)
    scan_bits = sim._scan_bits.numpy().copy()
    scan_bits[:, ::3] |= np.int32(0x01010101)  # scanned bits on cells that are not ground truth too
    sim._scan_bits.assign(scan_bits)
    for c in (sim._occ_count, sim._scan_count, sim._seen_count):
        c.zero_()
    dict(sim._step_cmds)["update_cells"].launch()

    bits = lambda a: np.unpackbits(a.view(np.uint8), axis=1, bitorder="little")  # noqa: E731
    cells = grid_res ** 3
    gt = bits(sim._gt_bits.numpy().copy())[:, :cells].astype(bool)
    want = np.clip(state, cfg.l_min, cfg.l_max)
    np.testing.assert_array_equal(sim._log_odds_2d.numpy(), want)
    prob = 1.0 / (1.0 + np.exp(-want.astype(np.float64) * cfg.logodds_unit))
    np.testing.assert_allclose(sim.occupancy_prob.numpy().reshape(3, -1), prob, rtol=1e-6)
    occ = ((want > sim._l_occ) & gt).sum(1)
    scanned = bits(scan_bits)[:, :cells].astype(bool)
    assert (scanned & ~gt).any()
    scan = (scanned & gt).sum(1)
    seen = bits(sim._seen_bits.numpy().copy()).sum(1)
    assert occ.all() and scan.all() and seen.all() and (want == cfg.l_max).any()
    np.testing.assert_array_equal(sim._occ_count.numpy(), occ)
    np.testing.assert_array_equal(sim._scan_count.numpy(), scan)
    np.testing.assert_array_equal(sim._seen_count.numpy(), seen)


def test_integration_kernels_and_their_bench_parts(pool):
    """Without ``fuse_hit_marking`` the step integrates in two kernels: ``integrate_hits`` alone gives the scanned and seen bits and (with blocks)
    no free space, ``integrate_walks`` alone the free space; together the step's own grid. ``bench --parts`` times
    the walks without atomics (they add nothing), the walks and the marking in the casts' 4 x 8 tile order (the same
    grid and marks; ``same_walks`` reports the walks' on the bench's device), the marking without fine voxels (the
    same scanned cells), the cast without the frame ring (the same depth, the frames untouched) and row-major (the
    same images), and the marked cast without fine voxels (the same scanned cells and c_occ adds)."""
    from gennbv_warp import bench_parts
    from gennbv_warp.bench_parts import part_launches

    # l_min out of reach: the walks skip no add (``occupancy.walk``), so the kernels' raw sums add up
    sim = Simulator(pool, 3, SimCfg(res=16, obs_res=16, integrate_res=8, grid_res=12, l_min=-10**4,
                                    fuse_hit_marking=False))
    sim.step(torch.tensor([[6.0, 1.0, 5.0, -0.6, math.pi], [-1.0, -6.5, 4.0, -0.4, math.pi / 2],
                           [0.5, 7.0, 6.0, -0.7, -math.pi / 2]]))
    bufs = (sim._log_odds_2d, sim._scan_bits, sim._seen_bits)

    def cleared_then(*launches):
        for b in bufs:
            b.zero_()
        for launch in launches:
            launch()
        return [b.numpy().copy() for b in bufs]

    cmds = dict(sim._step_cmds)
    whole = cleared_then(cmds["integrate_hits"].launch, cmds["integrate_walks"].launch)
    assert whole[0].min() < 0 and whole[0].max() > 0 and whole[1].any() and whole[2].any()
    hits, walks = cleared_then(cmds["integrate_hits"].launch), cleared_then(cmds["integrate_walks"].launch)
    assert hits[0].min() >= 0 and walks[0].max() <= 0 and not walks[1].any() and not walks[2].any()
    np.testing.assert_array_equal(hits[0] + walks[0], whole[0])
    for got, want in zip(hits[1:], whole[1:]):
        np.testing.assert_array_equal(got, want)
    parts = part_launches(sim)
    assert not any(b.any() for b in cleared_then(parts["integrate_walks: no atomics"]))
    np.testing.assert_array_equal(cleared_then(parts["integrate_walks: 4 x 8 tiles"])[0], walks[0])
    assert bench_parts.same_walks(sim, parts) == {"integrate_walks: 4 x 8 tiles": True}
    for got, want in zip(cleared_then(parts["integrate_hits: 4 x 8 tiles"]), hits):
        np.testing.assert_array_equal(got, want)
    sim._log_odds_2d.fill_(sim.cfg.l_min)  # every cell already at l_min: the walks skip every add
    cmds["integrate_walks"].launch()
    assert (sim._log_odds_2d.numpy() == sim.cfg.l_min).all()
    marks = cleared_then(parts["integrate_hits: no fine voxels"])
    assert not marks[2].any() and np.array_equal(marks[1], whole[1])  # scanned cells, no seen voxels
    marks = cleared_then(parts["cast + hit marking: no fine voxels"])  # the same, marked in the cast
    assert not marks[2].any() and np.array_equal(marks[1], whole[1]) and np.array_equal(marks[0], hits[0])
    depth, frames = sim.depth.clone(), sim.frames.clone()
    parts["cast: no frame ring"]()
    np.testing.assert_array_equal(sim.depth.numpy(), depth.numpy())
    np.testing.assert_array_equal(sim.frames.numpy(), frames.numpy())  # the grey image went elsewhere
    assert frames[:, 0].max() > 0.2
    sim.depth.zero_()
    parts["cast: row order"]()  # the step's cast in tiles (the default), this one row-major: the same images
    np.testing.assert_array_equal(sim.depth.numpy(), depth.numpy())
    np.testing.assert_array_equal(sim.frames.numpy()[:, 0], frames.numpy()[:, 0])


FUSED_CASES = {  # (res, obs_res, integrate_res, color, cast_tiles)
    "blocks": (20, 10, 10, "gray", True),
    "every pixel": (16, 16, None, "gray", True),
    "rgb blocks": (20, 20, 7, "rgb", True),
    "row-major, warps across envs": (22, 11, 11, "gray", False),
}


def check_fused_marking(case: str, device: str) -> None:
    """Steps a simulator with the hits marked in the cast at the default register caps and one with
    ``integrate_hits`` and no caps side by side; every state array must be equal."""
    res, obs_res, integrate_res, color, tiles = FUSED_CASES[case]
    pool = ScenePool(make_scenes(), device=device)
    base = SimCfg(res=res, obs_res=obs_res, grid_res=12, num_frames=2, integrate_res=integrate_res, color=color,
                  cast_tiles=tiles)
    sims = [Simulator(pool, N, replace(base, fuse_hit_marking=False, cast_max_registers=None,
                                               walk_max_registers=None), device=device),
            Simulator(pool, N, replace(base, fuse_hit_marking=True), device=device)]
    assert "integrate_hits" not in dict(sims[1]._step_cmds) and "integrate_hits" in dict(sims[0]._step_cmds)
    for k in range(4):
        poses = orbit(k)
        if k == 1:
            poses[1, :3] = torch.tensor([0.5, 0.0, 2.0])  # env 1 flies into its ball
        for sim in sims:
            if k == 0:
                sim.reset(**RESET)
            if k == 3:
                sim.reset(env_ids=torch.tensor([2]), scene_ids=[0])
            sim.step(poses.to(sim.poses.device))
        a, b = (state(sim) for sim in sims)
        for key in STATE:
            assert torch.equal(a[key], b[key]), (device, k, key)
        for e in range(N):
            np.testing.assert_array_equal(sims[0].seen_fine_voxels(e), sims[1].seen_fine_voxels(e))
        assert torch.equal(sims[0].gt_mask, sims[1].gt_mask)
        assert k != 1 or int(sims[1].collided[1]) == 1
    assert float(sims[1].scanned_coverage.min()) > 0.05 and float(sims[1].surface_coverage.min()) > 0.02


@pytest.mark.parametrize("case", list(FUSED_CASES))
def test_fused_hit_marking_equals_the_hits_kernel(case):
    """``SimCfg.fuse_hit_marking``: the cast marks its hits (``kernels.cast_marked``) and ``integrate_hits`` is not
    launched; every image, grid cell, scanned and seen bit and coverage is the two-kernel step's, over steps with a
    collision and a partial reset (``check_fused_marking``). On CUDA, where a warp's threads share their atomics,
    the same check runs on the device (when present)."""
    for device in ["cpu"] + (["cuda:0"] if torch.cuda.is_available() else []):
        check_fused_marking(case, device)


def test_face_normal_table_matches_trimesh(pool):
    """The cast shades with ``pool.face_normal``: every scene's unit face normals in the pool's face order, as
    trimesh computes them (float64), zero for a degenerate face."""
    from gennbv_warp.pool import face_normals

    got = pool.face_normal.numpy()
    offsets = pool.face_offset.numpy()
    for s, scene in enumerate(pool.scenes):
        m = trimesh.Trimesh(scene.vertices, scene.faces, process=False)
        np.testing.assert_allclose(got[offsets[s]:offsets[s] + len(scene.faces)], m.face_normals, atol=1e-5)
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], np.float32)
    np.testing.assert_array_equal(face_normals(tri, [[0, 1, 2], [0, 1, 3]]), [[0, 0, 0], [0, 0, 1]])


def test_bench_json(tmp_path, pool):
    import json

    from gennbv_warp import bench

    path = tmp_path / "bench.json"
    assert bench.main(["--device", "cpu", "--num_envs", "3", "--res", "16", "--integrate_res", "8", "--iters", "1",
                       "--scenes", "1", "--primitives", "--coverage_envs", "2", "--parts", "--json", str(path)]) == 0
    out = json.loads(path.read_text())
    assert {"integrate_walks: no atomics", "integrate_hits: no fine voxels", "cast: no frame ring"} <= set(out["parts"])
    assert out["num_envs"] == 3 and out["res"] == 16 and out["integrate_res"] == 8
    # it times every launch of the step of the configuration it names (a simulator of our own, same config)
    same = Simulator(pool, 3, SimCfg(res=16, integrate_res=8))
    assert set(out["kernels"]) == {name for name, _ in same._step_cmds}
    assert all(v >= 0.0 for v in out["kernels"].values()) and out["step_ms"] > 0 and out["bare_cast_ms"] > 0
    # its memory is that simulator's, buffer by buffer (the seen bits depend on the scenes)
    theirs = {k: v for k, v in out["bytes_per_env_buffers"].items() if k != "seen_bits"}
    assert theirs == {k: v for k, v in same.bytes_per_env_by_buffer().items() if k != "seen_bits"}
    # the grid observation is bound to the bench's own buffer [4, 20, 20, 20] f32: not in the simulator's bytes
    assert out["bytes_per_env"] == out["bytes_per_env_core"]
    assert out["obs_grid_bytes_per_env"] == 4 * 4 * 20**3
    # the cameras are aimed at the scene, and the strided integration stays near the per-ray one
    assert 0.1 < out["hit_fraction"] < 1.0 and 0.0 <= out["collided_fraction"] <= 1.0
    assert 0.0 <= out["coverage_delta"] <= 0.05
    # the targets that apply at 16^2 on the CPU: the step-to-cast ratio and the coverage delta (no memory target)
    assert set(out["targets"]) == {"CPU step <= 1.5 x bare cast", "coverage within 1 point of per-ray"}


@pytest.mark.parametrize("args, named", [
    (["--iters", "0"], "--iters 0: must be >= 1"),
    (["--num_envs", "-2"], "--num_envs -2: must be >= 1"),
    (["--integrate_res", "-3"], "--integrate_res -3: must be >= 0"),
    (["--device", "cuda:x"], "--device cuda:x: expected cuda, cuda:<i> or cpu"),
    (["--json", "no/such/folder/b.json"], "the folder"),
    (["--bvh_leaf_size", "0"], "bvh_leaf_size must be >= 1"),
])
def test_bench_refuses_bad_inputs_in_one_line(args, named):
    """Before any scene is built (the simulator's settings through ``SimCfg``), exit 2 and one line on stderr."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "gennbv_warp.bench", "--device", "cpu", "--num_envs", "2",
                          "--res", "8", "--iters", "1", "--scenes", "1", "--primitives", "--no-per_ray_reference",
                          *args], capture_output=True, text=True)
    assert out.returncode == 2, out.stderr
    assert named in out.stderr and "Traceback" not in out.stderr
