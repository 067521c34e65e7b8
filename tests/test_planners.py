"""The classical planners and the safe baselines: info-gain scores against a numpy ray march, the orbit geometry, and
no pose or move of the hemisphere, orbit or info-gain baselines comes closer to the mesh than the collision radius
(trimesh proximity)."""

import math
import types

import numpy as np
import pytest

from gennbv_warp.policies.safe_views import DEFAULT_STANDOFF
import torch
import trimesh
import warp as wp

from gennbv_warp.policies import make_policy
from gennbv_warp.policies.info_gain import ViewGainScorer, ray_grid
from gennbv_warp.simulator import SimCfg

# ----------------------------------------------------------------------------------------------------------------------
# information gain: the Warp scores against a numpy march (cells found by dense sampling along the ray)


def march_cells(o, d, lo, hi, cell, res, step=1e-3):
    """The grid cells (i, j, k) a ray o + t d, t >= 0, passes in order, by sampling it every ``step`` metres."""
    d = d / np.linalg.norm(d)
    ta, tb = (lo - o) / np.where(d == 0, 1e-30, d), (hi - o) / np.where(d == 0, 1e-30, d)
    t0, t1 = max(0.0, np.minimum(ta, tb).max()), np.maximum(ta, tb).min()
    if t0 >= t1:
        return []
    t = np.arange(t0 + step / 2, t1, step)
    c = np.clip(np.floor((o + t[:, None] * d - lo) / cell).astype(int), 0, res - 1)
    keep = np.r_[True, (np.diff(c, axis=0) != 0).any(1)]
    return [tuple(x) for x in c[keep]]


def entropy(p):
    return 0.0 if p <= 0 or p >= 1 else -p * math.log(p) - (1 - p) * math.log(1 - p)


def reference_gain(kind, grid, cells, unit):
    """``kind``'s gain of one ray over its cell list (grid[k, j, i] log-odds), as the metrics are defined."""
    if kind == "occlusion_aware":
        g, vis = 0.0, 1.0
        for i, j, k in cells:
            p = 1 / (1 + math.exp(-grid[k, j, i] * unit))
            g += vis * entropy(p)
            vis *= 1 - p
            if vis < 1e-4:
                return g
        return g + vis * entropy(0.5)  # left the grid: the prior's entropy beyond
    g, prev_unknown = 0.0, False
    for i, j, k in cells:
        lo = grid[k, j, i]
        if lo > 0:  # the first occupied cell stops the ray
            return g + (1.0 if kind == "rear_side" and prev_unknown else 0.0)
        if kind == "unobserved" and lo == 0:
            g += 1
        prev_unknown = lo == 0
    return g


def camera_rays(pose, ab, tan_half):
    """The world directions of image-plane offsets ab [P, 2] for pose (x, y, z, pitch, yaw), as camera.py's
    docstring defines the frame: f = (cos p cos y, cos p sin y, sin p), r = (sin y, -cos y, 0), u = r x f."""
    p, y = pose[3], pose[4]
    f = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    r = np.array([math.sin(y), -math.cos(y), 0.0])
    u = np.cross(r, f)
    return f[None] + tan_half * (ab[:, :1] * r[None] + ab[:, 1:] * u[None])


@pytest.mark.parametrize("kind", ["unobserved", "rear_side", "occlusion_aware"])
def test_view_gain_matches_numpy_march(kind):
    wp.init()  # no simulator here to start warp
    res, size = 6, 6.0
    cfg = SimCfg(grid_res=res, grid_lo=(0.0, 0.0, 0.0), grid_hi=(size, size, size), logodds_unit=0.05)
    g = np.random.default_rng(5)
    n, c = 2, 7
    # hand-built grids: free space, a wall of occupied cells with unknown in front of part of it, unknown pockets
    grid = np.full((n, res, res, res), -40, np.int32)
    grid[:, :, :, 4] = 20  # wall at i = 4
    grid[0, :, 2:5, 3] = 0  # unknown right in front of part of the wall (env 0)
    grid[1, 1:4, :, 1:3] = 0  # an unknown block (env 1)
    grid[1, 0, 0, 0] = -3  # barely free
    grid[:, 5, 5, :] = g.integers(-100, 101, size=(n, res))
    sim = types.SimpleNamespace(cfg=cfg, log_odds=torch.from_numpy(grid), num_envs=n, poses=torch.zeros(n, 5),
                                device="cpu")
    scorer = ViewGainScorer(sim, kind, rays=4)
    pos = g.uniform(0.3, 3.7, size=(n, c, 3))
    pitch = g.uniform(-1.2, 1.2, size=(n, c, 1))
    yaw = g.uniform(-math.pi, math.pi, size=(n, c, 1))
    yaw[0, 0], pitch[0, 0] = 0.0, 0.0  # straight at the wall
    cand = torch.from_numpy(np.concatenate([pos, pitch, yaw], -1).astype(np.float32))
    got = scorer(cand).numpy()
    ab = ray_grid(4).numpy().astype(np.float64)
    lo, hi, cell = np.zeros(3), np.full(3, size), np.full(3, size / res)
    want = np.zeros((n, c))
    for e in range(n):
        for k in range(c):
            pose = cand[e, k].double().numpy()
            for d in camera_rays(pose, ab, math.tan(math.radians(cfg.fov_deg) / 2)):
                want[e, k] += reference_gain(kind, grid[e], march_cells(pose[:3], d, lo, hi, cell, res), 0.05)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    assert want.std() > 0  # the candidates differ, so the scores say something
    if kind == "rear_side":
        assert got[0, 0] > 0  # the view at the wall sees occupied cells behind the unknown ones


# ----------------------------------------------------------------------------------------------------------------------
# safety: every pose and move of the hemisphere, orbit and info-gain baselines keeps the collision radius


@pytest.fixture(scope="module")
def building_task():
    """Two buildings: an L-shaped 8 x 6.4 x 4.8 m house that a safe hemisphere fits around inside the pose box, and a
    17 x 15 x 5 m block with an 8 m tower that the box cannot hold one around (it reaches past 9.6 m)."""
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.tasks import make_task

    a = trimesh.creation.box(extents=(10, 3, 6))
    a.apply_translation((0, -2.5, 3))
    b = trimesh.creation.box(extents=(3, 8, 4))
    b.apply_translation((-3.5, 0, 2))
    house = trimesh.util.concatenate([a, b])
    house.apply_scale(0.8)
    c = trimesh.creation.box(extents=(17, 15, 5))
    c.apply_translation((0, 0, 2.5))
    d = trimesh.creation.box(extents=(3, 3, 8))
    d.apply_translation((5, 4, 4))
    block = trimesh.util.concatenate([c, d])
    meshes = [house, block]
    scenes = [scene_from_trimesh(m, f"b{i}", num_samples=2000) for i, m in enumerate(meshes)]
    env = make_task("nbv_houses", actions={"mode": "box"}, num_envs=2, scenes=scenes, eval_views=24, device="cpu",
                    sim={"res": 16, "obs_res": 16})
    return env, meshes


def min_clearance(mesh: trimesh.Trimesh, a: np.ndarray, b: np.ndarray, step: float = 0.05, signed: bool = True
                  ) -> float:
    """The smallest distance from the mesh of the segment a -> b (sampled every ``step`` metres), metres; with
    ``signed`` (closed meshes) negative if a sample lies inside."""
    k = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    p = a[None] + np.linspace(0, 1, k)[:, None] * (b - a)[None]
    _, dist, _ = trimesh.proximity.closest_point(mesh, p)
    if signed:
        dist = np.where(mesh.contains(p), -dist, dist)
    return float(dist.min())


@pytest.mark.parametrize("name,kw", [("uniform_hemisphere", {}), ("random_hemisphere", {"seed": 2}),
                                     ("uniform_hemisphere", {"radius": 9.0}), ("orbit", {}),
                                     ("info_gain", {"candidates": 16, "seed": 1})])
def test_baseline_poses_and_moves_keep_clear(building_task, name, kw):
    env, meshes = building_task
    obs = env.reset()
    pol = make_policy(name, **kw)
    if "radius" in kw:
        pol.reset(env)
    else:
        with pytest.warns(UserWarning, match="cannot hold"):  # the block
            pol.reset(env)
    radius = env.cfg.sim.collision_radius + DEFAULT_STANDOFF  # what the views and moves must keep from the mesh
    path = [env.sim.poses.clone()]
    for _ in range(12):
        poses = pol.act(env, obs)
        obs, _, _, _ = env.step(env.poses_to_actions(poses))
        assert int(env.sim.collided.sum()) == 0
        torch.testing.assert_close(env.sim.poses[:, :3], poses[:, :3], atol=1e-4, rtol=0)
        path.append(env.sim.poses.clone())
    path = torch.stack(path, 1).double().numpy()  # [N, 13, 5]
    for e, mesh in enumerate(meshes):
        clear = min(min_clearance(mesh, path[e, v, :3], path[e, v + 1, :3]) for v in range(12))
        assert clear > radius - 0.02, (name, e, clear)  # 0.02: the sampling of the segments (every 5 cm)
        moved = np.linalg.norm(np.diff(path[e, :, :3], axis=0), axis=1)
        assert (moved > 1e-3).sum() >= 8  # it flies, rather than staying put
    if name.endswith("hemisphere") and "radius" not in kw:
        # the house gets a safe radius below the paper's 9 m; the block is counted as unsafe, at the box's radius
        assert pol.unsafe.tolist() == [False, True]
        assert float(pol.env_radius[0]) < 9.0 and float(pol.env_radius[1]) > 9.5


def open_house() -> trimesh.Trimesh:
    """A 14 x 14 x 5 m house as real building meshes come: open (no floor, the +x wall missing), every face also
    facing inward, a gable roof to 7 m, an interior wall, and a 1.5 m square tower up to 8.4 m beside the ridge."""
    x, h = 7.0, 5.0
    v = [(-x, -x, 0), (x, -x, 0), (x, x, 0), (-x, x, 0), (-x, -x, h), (x, -x, h), (x, x, h), (-x, x, h),
         (-x, 0, 7), (x, 0, 7), (0, -x, 0), (0, x, 0), (0, -x, h), (0, x, h)]
    quads = [(0, 1, 5, 4), (2, 3, 7, 6), (3, 0, 4, 7), (4, 5, 9, 8), (6, 7, 8, 9), (10, 11, 13, 12)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))] + [(4, 8, 7)])
    house = trimesh.Trimesh(np.array(v, float), np.concatenate([f, f[:, ::-1]]), process=False)
    tower = trimesh.creation.box(extents=(1.5, 1.5, 8.4))
    tower.apply_translation((2.5, 0.5, 4.2))
    return trimesh.util.concatenate([house, tower])


@pytest.mark.parametrize("name,kw", [("uniform_hemisphere", {}), ("random_hemisphere", {"seed": 2}), ("orbit", {}),
                                     ("info_gain", {"candidates": 16, "seed": 1})])
def test_open_house_moves_are_the_tested_ones(name, kw):
    """On an open mesh that the box cannot hold a safe hemisphere around, a full 30-view episode: the simulator
    rejects no move, executes every pose as asked (a pose outside the action box would be clamped onto an untested
    move), and every executed move keeps the clearance radius (collision radius + standoff, to the query's 0.968
    sphere-tracing bound) from the mesh (unsigned trimesh distance: an open mesh has no inside)."""
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.tasks import make_task

    mesh = open_house()
    assert not mesh.is_watertight
    env = make_task("nbv_houses", actions={"mode": "box"}, num_envs=1,
                    scenes=[scene_from_trimesh(mesh, "open", num_samples=2000)], eval_views=30, device="cpu",
                    sim={"res": 16, "obs_res": 16})
    obs = env.reset()
    pol = make_policy(name, **kw)
    with pytest.warns(UserWarning, match="cannot hold"):
        pol.reset(env)
    path = [env.sim.poses[0, :3].clone()]
    for _ in range(30):
        poses = pol.act(env, obs)
        obs, _, _, _ = env.step(env.poses_to_actions(poses))
        assert int(env.sim.collided.sum()) == 0
        torch.testing.assert_close(env.sim.poses[:, :3], poses[:, :3], atol=1e-4, rtol=0)
        path.append(env.sim.poses[0, :3].clone())
    path = torch.stack(path).double().numpy()
    clear = min(min_clearance(mesh, path[v], path[v + 1], signed=False) for v in range(30))
    assert clear >= 0.968 * (env.cfg.sim.collision_radius + 0.5) - 1e-3, (name, clear)
    assert (np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-3).sum() >= 20  # it flies, rather than staying put


def test_orbit_geometry(building_task):
    env, _ = building_task
    env.reset()
    pol = make_policy("orbit", views=24)
    with pytest.warns(UserWarning, match="cannot hold"):
        pol.reset(env)
    pos = pol.schedule  # [N, 12, 3]
    footprint = torch.tensor([math.hypot(4, 3.2), math.hypot(8.5, 7.5)])  # farthest vertices from the origin
    height = torch.tensor([4.8, 8.0])
    clear = env.cfg.sim.collision_radius + 0.5
    # 3 rings of 8, from the roof + clearance (capped by the box) down to a third of the height
    z = pos[..., 2].view(2, 3, 8)
    assert bool((z == z[..., :1]).all())
    torch.testing.assert_close(z[:, 0, 0], torch.minimum(height + clear, env.action_hi[2].expand(2)))
    torch.testing.assert_close(z[:, 2, 0], height / 3)
    # circles around the centre; the house's keeps every chord clear of its bounding cylinder
    r = pos[..., :2].norm(dim=-1)
    assert bool((r - r[:, :1]).abs().max() < 1e-4)
    assert float(r[0, 0]) * math.cos(math.pi / 8) >= float(footprint[0]) + clear - 1e-4
    assert pol.unsafe.tolist() == [False, True] and float(r[1, 0]) <= float(env.action_hi[0]) + 1e-4
    # azimuths evenly spaced per ring
    az = torch.remainder(torch.atan2(pos[..., 1], pos[..., 0]), 2 * math.pi).view(2, 3, 8)
    torch.testing.assert_close(torch.diff(az, dim=-1), torch.full((2, 3, 7), math.pi / 4), atol=1e-4, rtol=0)
    # views aim at the bounding box centre
    obs = env.reset()
    pol.reset(env)
    p = pol.act(env, obs)
    f = torch.stack([torch.cos(p[:, 3]) * torch.cos(p[:, 4]), torch.cos(p[:, 3]) * torch.sin(p[:, 4]),
                     torch.sin(p[:, 3])], -1)
    to_target = torch.nn.functional.normalize(pol.target - p[:, :3], dim=-1)
    torch.testing.assert_close(f, to_target, atol=1e-4, rtol=0)


def test_info_gain_takes_the_best_free_candidate(building_task):
    env, _ = building_task
    obs = env.reset()
    pol = make_policy("info_gain", candidates=16, gain="unobserved", travel_cost=0.5, seed=4)
    pol.reset(env)
    for _ in range(2):
        state = pol.generator.get_state(), pol.hemisphere.generator.get_state()
        poses = pol.act(env, obs)
        pol.generator.set_state(state[0])
        pol.hemisphere.generator.set_state(state[1])
        cand = pol.sample()
        score = pol.scorer(cand) - 0.5 * (cand[..., :3] - env.sim.poses[:, None, :3]).norm(dim=-1)
        start = env.sim.poses[:, None, :3].expand(2, 16, 3).reshape(-1, 3)
        free = ~pol.query(start, cand[..., :3].reshape(-1, 3), pol._env_ids).view(2, 16)
        assert bool(free.any(1).all())
        best = score.masked_fill(~free, -math.inf).argmax(1)
        torch.testing.assert_close(poses, cand[torch.arange(2), best])
        # the box half aims into the scene's bounding cylinder, the hemisphere half at the centre
        assert cand.shape == (2, 16, 5)
        obs, _, _, _ = env.step(env.poses_to_actions(poses))
