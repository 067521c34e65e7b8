"""Baselines: shapes, hemisphere radius and heading, the uniform layouts, random poses in the box and collision-free."""

import math

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from gennbv_warp.policies import baselines as B


def forward(poses: torch.Tensor) -> torch.Tensor:
    p, y = poses[..., 3], poses[..., 4]
    return torch.stack([torch.cos(p) * torch.cos(y), torch.cos(p) * torch.sin(y), torch.sin(p)], -1)


def test_look_at_points_axis_at_target():
    g = torch.Generator().manual_seed(0)
    pos, tgt = torch.randn(50, 3, generator=g) * 5, torch.randn(50, 3, generator=g)
    pitch, yaw = B.look_at(pos, tgt)
    d = tgt - pos
    f = forward(torch.stack([pos[:, 0], pos[:, 1], pos[:, 2], pitch, yaw], -1))
    torch.testing.assert_close(f * d.norm(dim=-1, keepdim=True), d, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("views,rings,per_ring", [(30, 5, 6), (20, 4, 5)])
def test_uniform_layout_and_heading(views, rings, per_ring):
    assert B.uniform_hemisphere_layout(views) == (rings, per_ring)
    el, az = B.uniform_hemisphere_schedule(views, top_first=True)
    assert el.shape == az.shape == (views,)
    el_up, az_up = B.uniform_hemisphere_schedule(views, top_first=False)  # the same views, rings the other way up
    assert torch.allclose(torch.sort(el_up).values, torch.sort(el).values)
    center = torch.tensor([1.0, -2.0, 0.0])
    poses = B.hemisphere_poses(center, 9.0, el, az)
    assert poses.shape == (views, 5)
    # every position is 9 m from the centre and above the ground, and its optical axis goes through the centre
    torch.testing.assert_close((poses[:, :3] - center).norm(dim=-1), torch.full((views,), 9.0), atol=1e-4, rtol=0)
    assert bool((poses[:, 2] > 1.0).all())
    torch.testing.assert_close(poses[:, :3] + 9.0 * forward(poses), center.expand(views, 3), atol=1e-4, rtol=0)
    # `rings` distinct heights, evenly spaced in elevation, visited from the top down
    heights = torch.unique(torch.round(poses[:, 2] * 1e4) / 1e4)
    assert len(heights) == rings
    el_rings = el.view(rings, per_ring)
    assert bool((el_rings == el_rings[:, :1]).all())
    steps = el_rings[:-1, 0] - el_rings[1:, 0]
    assert bool((steps > 0).all()) and torch.allclose(steps, steps[0].expand_as(steps), atol=1e-5)
    # `per_ring` azimuths per ring, evenly spaced (sorted gaps all 2 pi / per_ring)
    for r in range(rings):
        a = torch.sort(torch.remainder(az.view(rings, per_ring)[r].double(), 2 * math.pi)).values
        gaps = torch.diff(torch.cat([a, a[:1] + 2 * math.pi]))
        torch.testing.assert_close(gaps, torch.full_like(gaps, 2 * math.pi / per_ring), atol=1e-5, rtol=0)
    # all views distinct
    assert len(torch.unique(torch.round(poses[:, :3] * 1e3), dim=0)) == views


def test_generic_layout_covers_budget():
    for v in (1, 7, 12, 50):
        rings, per_ring = B.uniform_hemisphere_layout(v)
        assert rings * per_ring >= v
        assert B.uniform_hemisphere_schedule(v)[0].shape == (v,)


# ----------------------------------------------------------------------------------------------------------------------
# random: in the box and collision-free, checked with trimesh


@pytest.fixture(scope="module")
def block_scene():
    """Two scenes (a 6 x 6 x 5 m block and a 3 x 8 x 7 m slab), as scene-frame warp meshes, and their trimeshes."""
    meshes = [trimesh.creation.box(extents=(6, 6, 5)), trimesh.creation.box(extents=(3, 8, 7))]
    for m in meshes:
        m.apply_translation((0, 0, m.extents[2] / 2))
    wp_meshes = [wp.Mesh(points=wp.array(np.asarray(m.vertices, np.float32), dtype=wp.vec3, device="cpu"),
                         indices=wp.array(np.asarray(m.faces, np.int32).reshape(-1), dtype=wp.int32, device="cpu"))
                 for m in meshes]
    ids = wp.array([m.id for m in wp_meshes], dtype=wp.uint64, device="cpu")
    return meshes, wp_meshes, ids


def segment_crosses(mesh: trimesh.Trimesh, a: np.ndarray, b: np.ndarray) -> bool:
    d = b - a
    length = np.linalg.norm(d)
    if length < 1e-9:
        return False
    locs, _, _ = mesh.ray.intersects_location(a[None], (d / length)[None])
    return bool(len(locs)) and bool((np.linalg.norm(locs - a, axis=1) <= length).any())


def test_random_poses_in_box_and_collision_free(block_scene):
    meshes, _, ids = block_scene
    n = 64
    env_scene = torch.arange(n) % 2
    # env transforms: envs 0..31 identity, 32..63 moved by (2, -1, 0), yawed 30 deg, scaled 1.2
    t = torch.zeros(n, 3)
    yaw, scale = torch.zeros(n), torch.ones(n)
    t[32:] = torch.tensor([2.0, -1.0, 0.0])
    yaw[32:], scale[32:] = math.radians(30), 1.2
    radius = 0.5
    q = B.CollisionQuery(ids, env_scene, t, yaw, scale, radius, "cpu", pose_lo=(-10, -10, 0), pose_hi=(10, 10, 10))
    lo = torch.tensor([-9.5, -9.5, 0.55, -math.pi / 2, -math.pi])
    hi = torch.tensor([9.5, 9.5, 9.45, math.pi / 2, math.pi])
    current = torch.zeros(n, 5)
    current[:, 2] = 9.5  # above both buildings
    gen = torch.Generator().manual_seed(3)
    rounds = []
    for _ in range(3):
        poses = B.sample_free_poses(q, lo, hi, current, torch.arange(n), gen)
        assert poses.shape == (n, 5) and poses.dtype == torch.float32
        assert bool(((poses >= lo) & (poses <= hi)).all())
        for e in range(n):
            m = meshes[int(env_scene[e])].copy()
            c, s = math.cos(float(yaw[e])), math.sin(float(yaw[e]))
            tf = np.eye(4)
            tf[:3, :3] = float(scale[e]) * np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            tf[:3, 3] = t[e].numpy()
            m.apply_transform(tf)
            p = poses[e, :3].double().numpy()
            _, dist, _ = trimesh.proximity.closest_point(m, p[None])
            assert dist[0] > radius - 1e-3, (e, p, dist)
            assert not m.contains(p[None])[0]
            assert not segment_crosses(m, current[e, :3].double().numpy(), p)
        rounds.append(poses)
        current = poses
    # fresh samples each step
    assert not torch.allclose(rounds[0], rounds[1])


def test_collision_query_flags_known_moves(block_scene):
    _, _, ids = block_scene
    q = B.CollisionQuery(ids, torch.zeros(1), torch.zeros(1, 3), torch.zeros(1), torch.ones(1), 0.5, "cpu")
    q = B.CollisionQuery(ids, torch.zeros(1), torch.zeros(1, 3), torch.zeros(1), torch.ones(1), 0.5, "cpu",
                         pose_lo=(-10, -10, 0), pose_hi=(10, 10, 10))
    start = torch.tensor([[0.0, 0, 9], [0.0, 0, 9], [8.0, 0, 1], [0.0, 0, 9], [8.0, 0, 1], [8.0, 0, 1], [8.0, 0, 1]])
    end = torch.tensor([[8.0, 0, 1], [0.0, 0, 5.3], [-8.0, 0, 1], [3.2, 0, 2], [8.0, 9.0, 1], [8.0, 11.0, 1],
                        [8.0, 0, 0.3]])
    # free; sphere touches the roof (z = 5); segment through the block; sphere touches the wall (x = 3);
    # free along the wall; out of the box; below the radius (ground)
    assert q(start, end, torch.zeros(7, dtype=torch.long)).tolist() == [False, True, True, True, False, True, True]


# ----------------------------------------------------------------------------------------------------------------------
# policies behind the NBVPolicy interface, on a minimal stand-in env


@pytest.fixture(scope="module")
def block_task():
    """An eval task (3 envs, 16 px) over the two block scenes of ``block_scene``."""
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.tasks import make_task

    meshes = [trimesh.creation.box(extents=(6, 6, 5)), trimesh.creation.box(extents=(3, 8, 7))]
    for m in meshes:
        m.apply_translation((0, 0, m.extents[2] / 2))
    scenes = [scene_from_trimesh(m, f"block{i}", num_samples=2000) for i, m in enumerate(meshes)]
    return make_task("nbv_houses", actions={"mode": "box"}, num_envs=3, scenes=scenes, eval_views=30, device="cpu",
                     sim={"res": 16, "obs_res": 16})


def test_clearance_query_keeps_the_standoff_and_the_action_box(block_task):
    """The baselines' clearance query: the sphere is the collision radius plus the standoff, and a pose outside the
    task's action box (which the task would clamp into it, onto a move never tested) collides; the simulator's
    plain query passes all of these moves."""
    from gennbv_warp.policies.safe_views import clearance_query

    env = block_task
    env.reset()
    assert int(env.sim.scene_ids[0]) == 0 and float(env.sim.env_translation[0].abs().max()) == 0.0  # the 6x6x5 block
    q, plain = clearance_query(env, 0.5), B.CollisionQuery.from_sim(env.sim)
    assert q.radius == env.cfg.sim.collision_radius + 0.5 == 1.0
    with pytest.raises(AttributeError):
        q.radius = 2.0  # fixed at construction: the kernel's rule holds it
    top, side = float(env.action_hi[2]), float(env.action_hi[0])
    assert top + 0.01 < env.cfg.sim.pose_hi[2] and side + 0.01 < env.cfg.sim.pose_hi[0]
    end = torch.tensor([[0.0, 0, 5.8], [0.0, 0, 6.2], [0.0, 0, top + 0.01], [0.0, 0, top - 0.01],
                        [side + 0.01, 0, 7], [side - 0.01, 0, 7]])
    start = torch.tensor([[0.0, 0, 7.0]]).expand(6, 3)
    env0 = torch.zeros(6, dtype=torch.long)
    # 0.8 m above the roof (z = 5); 1.2 m above; just above / below the box top; just outside / inside its side
    assert q(start, end, env0).tolist() == [True, False, True, False, True, False]
    assert plain(start, end, env0).tolist() == [False] * 6


def test_policies_share_interface_and_are_seeded(block_task):
    from gennbv_warp.policies import NBVPolicy, make_policy

    env = block_task
    center = torch.zeros(3, 3)  # eval: no randomization, every scene origin at the world origin
    for name in ("random", "random_hemisphere", "uniform_hemisphere"):
        outs = []
        for _ in range(2):
            obs = env.reset()
            pol = make_policy(name, **({} if name == "uniform_hemisphere" else {"seed": 7}))
            assert isinstance(pol, NBVPolicy) and pol.name == name
            pol.reset(env)
            steps = []
            for _ in range(4):
                poses = pol.act(env, obs)
                steps.append(poses.clone())
                obs, _, _, _ = env.step(env.poses_to_actions(poses))
                # every baseline pose is reachable by an action and never rejected by the simulator
                got = env.sim.poses
                torch.testing.assert_close(got[:, :4], poses[:, :4], atol=1e-4, rtol=0)
                dyaw = torch.remainder(got[:, 4] - poses[:, 4] + math.pi, 2 * math.pi) - math.pi
                assert float(dyaw.abs().max()) < 1e-4
                assert int(env.sim.collided.sum()) == 0
            outs.append(torch.stack(steps))
        assert outs[0].shape == (4, 3, 5)
        torch.testing.assert_close(outs[0], outs[1])  # same seed, same poses
        if name != "random":
            poses = outs[0].reshape(-1, 5)
            c, r = center.repeat(4, 1), pol.env_radius.repeat(4)
            torch.testing.assert_close((poses[:, :3] - c).norm(dim=-1), r, atol=1e-4, rtol=0)
            torch.testing.assert_close(poses[:, :3] + r[:, None] * forward(poses), c, atol=1e-4, rtol=0)
        if name == "uniform_hemisphere":  # the first ring is the lowest: 10 degrees elevation
            assert torch.allclose(pol.elevation[:6], torch.full((6,), math.radians(10.0)))
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("nope")


def test_make_policy_rejects_unknown_options():
    from gennbv_warp.policies import BASELINES, CLI_OPTIONS, make_policy, policy_options

    with pytest.raises(TypeError, match="takes no option candidatez"):
        make_policy("greedy", candidatez=8)
    with pytest.raises(TypeError, match="seed"):
        make_policy("uniform_hemisphere", seed=0)  # it has no randomness
    shared = {"seed": 3, "views": 30, "candidates": 8, "radius": None, "standoff": 0.25, "gain": "rear_side",
              "travel_cost": None}
    assert policy_options("uniform_hemisphere", shared) == {"views": 30, "standoff": 0.25}
    assert policy_options("info_gain", shared) == {"seed": 3, "gain": "rear_side", "candidates": 8, "standoff": 0.25}
    for name in BASELINES:  # every option the command line may pass is one the policy takes
        pol = make_policy(name, **policy_options(name, shared))
        assert pol.name.startswith(name) and set(CLI_OPTIONS[name]) >= set(policy_options(name, shared))
    assert make_policy("info_gain", gain="rear_side").name == "info_gain (rear_side)"
    assert make_policy("uniform_hemisphere", radius=9).name == "uniform_hemisphere (r = 9 m)"


def area_uniform_pvalue(z: np.ndarray, elevation_range=B.ELEVATION_RANGE) -> float:
    """KS p-value of heights z = sin(elevation) (unit sphere) against the uniform-in-area law on the band, under
    which z is uniform on [sin(lo), sin(hi)] (Archimedes' hat-box theorem)."""
    from scipy import stats

    lo, hi = (math.sin(e) for e in elevation_range)
    return float(stats.kstest(z, stats.uniform(loc=lo, scale=hi - lo).cdf).pvalue)


def test_random_hemisphere_is_uniform_in_area(block_task):
    from gennbv_warp.policies import make_policy

    env = block_task
    env.reset()
    pol = make_policy("random_hemisphere", seed=11)
    pol.reset(env)
    poses = pol.sample(1000).reshape(-1, 5)  # 3 envs x 1000
    r = pol.env_radius.repeat_interleave(1000)
    z = (poses[:, 2] / r).double().numpy()
    assert area_uniform_pvalue(z) > 0.01
    # azimuth uniform on the circle too
    from scipy import stats

    az = torch.atan2(poses[:, 1], poses[:, 0]).double().numpy()
    assert stats.kstest(az, stats.uniform(loc=-math.pi, scale=2 * math.pi).cdf).pvalue > 0.01
    # the test tells an angle-uniform sampler apart (same seed, same count)
    g = np.random.default_rng(11)
    el = g.uniform(*B.ELEVATION_RANGE, size=len(z))
    assert area_uniform_pvalue(np.sin(el)) < 1e-6


def test_greedy_takes_best_candidate(block_task):
    from gennbv_warp.policies import make_policy

    env = block_task
    obs = env.reset()
    pol = make_policy("greedy", candidates=8, seed=1)
    pol.reset(env)
    k = 8
    for _ in range(2):
        before = env.sim.coverage.clone()
        poses = pol.act(env, obs)
        scored = pol.scorer.coverage.view(env.num_envs, k).clone()  # coverage after each candidate view
        obs, _, _, _ = env.step(env.poses_to_actions(poses))
        # the env reaches the best candidate's coverage (same renderer, same state), which is no worse than staying
        torch.testing.assert_close(env.sim.coverage, scored.max(1).values, atol=1e-6, rtol=0)
        assert bool((env.sim.coverage >= before - 1e-6).all())
        assert int(env.sim.collided.sum()) == 0


def test_uniform_hemisphere_steers_clear_of_a_wide_building():
    """A 17 x 17 x 3 m block reaches the paper's fixed 9 m low ring (8.86 m out at 10 degrees): the scheduled views
    collide, the collision-aware policy moves them up their meridian, stays on the hemisphere, and is never rejected."""
    from gennbv_warp.policies import make_policy
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.tasks import make_task

    m = trimesh.creation.box(extents=(17, 17, 3))
    m.apply_translation((0, 0, 1.5))
    env = make_task("nbv_houses", actions={"mode": "box"}, num_envs=1,
                    scenes=[scene_from_trimesh(m, "wide", num_samples=2000)], eval_views=12, device="cpu",
                    sim={"res": 16, "obs_res": 16})
    collisions = {}
    for avoid in (False, True):
        obs = env.reset()
        pol = make_policy("uniform_hemisphere", views=12, avoid_collisions=avoid, radius=9.0)
        pol.reset(env)
        count, lifted = 0, 0
        for v in range(12):
            poses = pol.act(env, obs)
            torch.testing.assert_close(poses[:, :3].norm(dim=-1), torch.full((1,), 9.0), atol=1e-4, rtol=0)
            torch.testing.assert_close(poses[:, :3] + 9.0 * forward(poses), torch.zeros(1, 3), atol=1e-4, rtol=0)
            lifted += int(poses[0, 2] > 9.0 * math.sin(float(pol.elevation[v])) + 1e-3)
            obs, _, _, _ = env.step(env.poses_to_actions(poses))
            count += int(env.sim.collided.sum())
        collisions[avoid] = (count, lifted)
    assert collisions[False][0] > 0  # the plain schedule runs into the block
    assert collisions[True][0] == 0 and collisions[True][1] > 0


def test_uniform_hemisphere_tries_both_ways_round_to_a_view_straight_across(monkeypatch):
    """A scheduled view straight across the centre has two half-way meridians: the collision avoidance offers both
    (after the view's own meridian), where it used to try one side only and keep the camera still when that side was
    blocked."""
    from gennbv_warp.policies import make_policy, safe_views
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.tasks import make_task

    m = trimesh.creation.box(extents=(4, 4, 3))
    m.apply_translation((0, 0, 1.5))
    env = make_task("nbv_houses", actions={"mode": "box"}, num_envs=1,
                    scenes=[scene_from_trimesh(m, "block", num_samples=2000)], eval_views=4, device="cpu",
                    sim={"res": 16, "obs_res": 16})
    obs = env.reset()
    pol = make_policy("uniform_hemisphere", views=4, radius=9.0)  # azimuths 0, 180, 270, 90 degrees
    pol.reset(env)
    obs, _, _, _ = env.step(env.poses_to_actions(pol.act(env, obs)))  # to azimuth 0
    seen = {}
    real = safe_views.first_free_pose

    def spy(query, poses, cand, env_ids, valid):
        seen["cand"] = cand
        return real(query, poses, cand, env_ids, valid)

    monkeypatch.setattr(safe_views, "first_free_pose", spy)
    pol.act(env, obs)  # towards azimuth 180: straight across
    rel = env.sim.poses[0, :2] - pol.center[0, :2]
    az_now = math.degrees(math.atan2(float(rel[1]), float(rel[0])))
    az = torch.rad2deg(torch.atan2(seen["cand"][0, :, 1] - pol.center[0, 1], seen["cand"][0, :, 0] - pol.center[0, 0]))
    offsets = {round(float((a - az_now + 180) % 360 - 180)) for a in az}
    assert {-90, 90} <= offsets and len(offsets) == 3, offsets


def test_info_gains_hemisphere_warns_under_the_policys_name():
    """The box cannot hold a safe hemisphere around a 17 x 17 m block: info_gain's warning names info_gain (the
    policy the user chose), not the random_hemisphere sampler inside it; random_hemisphere's names itself."""
    from gennbv_warp.policies import make_policy
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.tasks import make_task

    m = trimesh.creation.box(extents=(17, 17, 3))
    m.apply_translation((0, 0, 1.5))
    env = make_task("nbv_houses", actions={"mode": "box"}, num_envs=1,
                    scenes=[scene_from_trimesh(m, "wide", num_samples=2000)], eval_views=12, device="cpu",
                    sim={"res": 16, "obs_res": 16})
    env.reset()
    for name, kw in (("info_gain", {}), ("info_gain (rear_side)", {"gain": "rear_side"}),
                     ("random_hemisphere", {})):
        with pytest.warns(UserWarning) as caught:
            make_policy(name.split()[0], **kw).reset(env)
        assert [str(w.message).split(": the pose box cannot hold")[0] for w in caught] == [name]


@pytest.fixture(scope="module")
def orbit_block_task():
    """``block_task``'s scenes in the orbit frame, with a distance gap small enough that the box never clamps a move
    (so every candidate is exactly an orbit move, and its actions map back to it)."""
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.tasks import make_task

    meshes = [trimesh.creation.box(extents=(3, 3, 4)), trimesh.creation.box(extents=(2, 4, 3))]
    for m in meshes:
        m.apply_translation((0, 0, m.extents[2] / 2))
    scenes = [scene_from_trimesh(m, f"block{i}", num_samples=2000) for i, m in enumerate(meshes)]
    return make_task("nbv_houses", actions={"mode": "orbit", "orbit_gap": (1.0, 3.0)}, num_envs=3, scenes=scenes,
                     eval_views=30, device="cpu", sim={"res": 16, "obs_res": 16})


def orbit_round_trip_error(env, cand: torch.Tensor, current: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    """[M] how far each candidate pose lies from the orbit move its own orbit actions give (0: an orbit move)."""
    from gennbv_warp.tasks.orbit_actions import orbit_actions, orbit_poses

    args = (current, env.aim_points[src], env.scene_sizes[src], env.action_lo, env.action_hi, env.cfg.actions)
    back = orbit_poses(orbit_actions(cand, *args), *args)
    angle = torch.atan2(torch.sin(back[:, 3:] - cand[:, 3:]), torch.cos(back[:, 3:] - cand[:, 3:])).abs()
    return torch.maximum((back[:, :3] - cand[:, :3]).abs().amax(-1), angle.amax(-1))


def test_greedy_orbit_takes_the_best_of_the_orbit_frames_moves(orbit_block_task, block_task):
    from gennbv_warp.policies import make_policy

    env, k = orbit_block_task, 8
    obs = env.reset()
    pol = make_policy("greedy_orbit", candidates=k, seed=1)
    pol.reset(env)
    drawn = []
    sample = pol.sample_candidates
    pol.sample_candidates = lambda e, current: drawn.append((current, sample(e, current))) or drawn[-1][1]
    for _ in range(3):
        before = env.sim.coverage.clone()
        poses = pol.act(env, obs)
        current, cand = drawn[-1]
        assert float(orbit_round_trip_error(env, cand, current, pol._src).max()) < 1e-4  # all moves of the frame
        scored = pol.scorer.coverage.view(env.num_envs, k).clone()
        obs, _, _, _ = env.step(env.poses_to_actions(poses))
        torch.testing.assert_close(env.sim.coverage, scored.max(1).values, atol=1e-6, rtol=0)
        assert bool((env.sim.coverage >= before - 1e-6).all()) and int(env.sim.collided.sum()) == 0
    # the check tells the box's candidates apart: uniform poses in the box are mostly out of one move's reach
    box = make_policy("greedy", candidates=k, seed=1)
    env.reset()
    box.reset(env)
    current = env.sim.poses[box._src]
    error = orbit_round_trip_error(env, box.sample_candidates(env, current), current, box._src)
    assert float((error > 1e-2).float().mean()) > 0.5


def test_greedy_scores_its_candidates_along_the_tasks_own_moves(block_task):
    """The scorer flies each candidate as the task flies a move: through the orbit frame's arc waypoints on a task
    with sim.move_waypoints (the arcs of those candidates exactly), straight (no waypoints) in the box frame."""
    from gennbv_warp.policies import make_policy
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.tasks import make_task
    from gennbv_warp.tasks.orbit_actions import orbit_waypoints

    hall = trimesh.creation.box(extents=(6, 6, 3))
    hall.apply_translation((0, 0, 1.5))
    env = make_task("nbv_houses", actions={"mode": "orbit", "orbit_step": math.pi / 2}, num_envs=2,
                    scenes=[scene_from_trimesh(hall, "hall", num_samples=2000)], eval_views=4, device="cpu",
                    sim={"res": 16, "obs_res": 16, "move_waypoints": 3})
    for task, name in ((env, "greedy_orbit"), (block_task, "greedy")):
        obs = task.reset()
        pol = make_policy(name, candidates=4, seed=2)
        pol.reset(task)
        flown = []
        step = pol.scorer.step
        pol.scorer.step = lambda poses, via=None: flown.append((poses.clone(), via)) or step(poses, via=via)
        current = task.sim.poses[pol._src].clone()
        pol.act(task, obs)
        cand, via = flown[-1]
        if task is env:
            want = orbit_waypoints(current, cand, env.aim_points[pol._src], env.action_lo, env.action_hi, 3)
            torch.testing.assert_close(via, want)
        else:
            assert via is None


def test_planners_are_evaluated_in_their_own_frame(orbit_block_task, block_task):
    from gennbv_warp.evaluate import evaluate
    from gennbv_warp.policies import make_policy

    with pytest.raises(ValueError, match="greedy_orbit: its poses are moves of the orbit action frame; evaluate it on "
                                         "a task with actions.mode='orbit'"):
        evaluate(block_task, make_policy("greedy_orbit", candidates=4), 2, progress=False)
    with pytest.raises(ValueError, match="greedy: its poses are moves of the box action frame"):
        evaluate(orbit_block_task, make_policy("greedy", candidates=4), 2, progress=False)
    r = evaluate(orbit_block_task, make_policy("greedy_orbit", candidates=4), 3, progress=False)
    assert r.curves.shape == (3, 3) and float(r.collisions.sum()) == 0


@pytest.mark.parametrize("flag, value", [("--standoff", "nan"), ("--standoff", "-1"), ("--hemisphere_radius", "inf"),
                                         ("--hemisphere_radius", "0"), ("--travel_cost", "nan")])
def test_the_baselines_metres_must_be_finite(flag, value, capsys):
    """NaN or infinite metres used to be taken: the cameras never moved (or the policy was blamed for non-finite
    actions). argparse now refuses them in one line with exit code 2, before anything loads."""
    import argparse

    from gennbv_warp.policies import add_policy_args

    parser = argparse.ArgumentParser(prog="play.py")
    add_policy_args(parser)
    assert parser.parse_args([flag, "2.5"]) is not None
    with pytest.raises(SystemExit) as stop:
        parser.parse_args([flag, value])
    assert stop.value.code == 2 and f"argument {flag}: {value}: must be a finite number" in capsys.readouterr().err
