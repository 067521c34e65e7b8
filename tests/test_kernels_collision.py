"""Swept-sphere collision: constructed cases (through a wall, grazing, clear, box exit, ground) and random moves
against a brute-force segment-to-mesh distance from trimesh, with the step's test a thread a piece of a segment
(``SimCfg.collision_pieces``, the default 8) and one thread a move (1)."""

import math

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from gennbv_warp import bench_parts
from gennbv_warp.kernels import collision, queries
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.simulator import SimCfg, Simulator

R = 0.5


def wall_mesh():
    """A 0.1 m thick wall, x in [-0.05, 0.05], y in [-3, 3], z in [0, 6]."""
    w = trimesh.creation.box(extents=(0.1, 6.0, 6.0))
    w.apply_translation((0.0, 0.0, 3.0))
    return w


PIECES = [8, 1]  # SimCfg.collision_pieces: collide_pieces + apply_moves, and the one-thread collide


def make_sim(n, reject=False, substep=0.5, pieces=8):
    cfg = SimCfg(res=8, obs_res=8, collision_radius=R, collision_substep=substep, reject_colliding=reject,
                 pose_lo=(-10.0, -10.0, 0.0), pose_hi=(10.0, 10.0, 10.0), collision_pieces=pieces)
    return Simulator([scene_from_trimesh(wall_mesh(), "wall", num_samples=2000)], n, cfg)


def to_world(p, yaw, t, s):
    c, sn = math.cos(yaw), math.sin(yaw)
    return np.asarray(t) + s * np.array([c * p[0] - sn * p[1], sn * p[0] + c * p[1], p[2]])


def move(sim, start, end, **reset):
    """Reset every env at ``start`` [N, 3] then step to ``end`` [N, 3]; returns collided [N] and the poses."""
    n = sim.num_envs
    look = np.tile([-0.3, 0.0], (n, 1))
    sim.reset(poses=np.c_[start, look], **reset)
    sim.step(torch.as_tensor(np.c_[end, look], dtype=torch.float32))
    return sim.collided.numpy().copy(), sim.poses.numpy()[:, :3].copy()


@pytest.mark.parametrize("pieces", PIECES)
def test_constructed_cases(pieces):
    # (start, end, collides): the wall's end face is the plane y = 3, its side faces x = +-0.05
    cases = [
        ((-3.0, 0.0, 3.0), (3.0, 0.0, 3.0), 1),  # straight through the wall, both ends clear
        ((-3.0, 3.0 + 0.8 * R, 3.0), (3.0, 3.0 + 0.8 * R, 3.0), 1),  # grazing the end face at 0.8 r
        ((-3.0, 3.0 + 0.95 * R, 3.0), (3.0, 3.0 + 0.95 * R, 3.0), 1),  # grazing at 0.95 r
        ((-3.0, 3.0 + 1.05 * R, 3.0), (3.0, 3.0 + 1.05 * R, 3.0), 0),  # passing at 1.05 r: clear
        ((0.05 + 1.2 * R, -2.0, 3.0), (0.05 + 1.2 * R, 2.0, 5.0), 0),  # along the side face at 1.2 r
        ((0.05 + 0.9 * R, -2.0, 3.0), (0.05 + 0.9 * R, 2.0, 5.0), 1),  # along the side face at 0.9 r
        ((-3.0, 5.0, 3.0), (-6.0, 8.0, 9.0), 0),  # clear
        ((-3.0, 5.0, 3.0), (-3.0, 5.0, 3.0), 0),  # no move
        ((-3.0, 5.0, 3.0), (-11.0, 5.0, 3.0), 1),  # leaves the pose box
        ((-3.0, 5.0, 3.0), (-3.0, 5.0, 10.5), 1),  # leaves the pose box at the top
        ((-3.0, 5.0, 3.0), (-3.0, 5.0, 0.4), 1),  # below the radius above the ground
        ((-3.0, 5.0, 3.0), (-3.0, 5.0, 0.6), 0),  # just above it
    ]
    start = np.array([c[0] for c in cases])
    end = np.array([c[1] for c in cases])
    want = np.array([c[2] for c in cases])
    sim = make_sim(len(cases), pieces=pieces)
    got, poses = move(sim, start, end)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(poses, end, atol=1e-6)  # not rejected: every env moved
    sim = make_sim(len(cases), reject=True, pieces=pieces)
    got, poses = move(sim, start, end)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(poses, np.where(want[:, None] == 1, start, end), atol=1e-6)
    # the rejected envs render from where they stayed
    fresh = make_sim(len(cases))
    fresh.reset(poses=sim.poses)
    assert torch.equal(sim.depth, fresh.depth)


def test_the_flag_of_a_collision_is_cleared_for_the_next_step():
    """collide_pieces raises a per-env flag that apply_moves reads and clears, also in a replayed graph: a clear move
    after a collision does not collide; the flag buffer is allocated once, for the pieces only."""
    sim = make_sim(2)
    assert sim._move_hit is not None and make_sim(1, pieces=1)._move_hit is None
    sim.capture_graph()
    look = np.tile([-0.3, 0.0], (2, 1))
    sim.reset(poses=np.c_[[[-3.0, 0.0, 3.0], [-3.0, 5.0, 3.0]], look])
    for end, want in (([[3.0, 0.0, 3.0], [-6.0, 8.0, 9.0]], [1, 0]), ([[3.0, -5.0, 3.0], [-3.0, 5.0, 3.0]], [0, 0])):
        sim.step(torch.as_tensor(np.c_[end, look], dtype=torch.float32))
        assert sim.collided.tolist() == want
    assert not sim._move_hit.numpy().any()
    # a rule built without pieces (the pose samplers' CollisionQuery) sweeps as the default step
    assert collision.collision_rule(R, 0.5, (0, 0, 0), (1, 1, 1)).pieces == SimCfg().collision_pieces


@pytest.mark.parametrize("pieces", PIECES)
def test_scaled_and_rotated_envs(pieces):
    """The same grazing cases with the wall placed by yaw / translation / scale: distances are world metres."""
    yaw, t, s = 0.7, (1.5, -2.0, 0.0), 1.7
    offsets = [0.8, 0.95, 1.05, 1.3]
    want = np.array([1, 1, 0, 0])
    start, end = [], []
    for off in offsets:
        # scene-frame segment beside the end face at world distance off * R
        y = 3.0 + off * R / s
        start.append(to_world((-2.0, y, 2.0), yaw, t, s))
        end.append(to_world((2.0, y, 2.0), yaw, t, s))
    sim = make_sim(len(offsets), pieces=pieces)
    got, _ = move(sim, np.array(start), np.array(end), yaw=yaw, translation=t, scale=s)
    np.testing.assert_array_equal(got, want)


def query_collides(sim, start, end) -> np.ndarray:
    """``queries.move_collides`` (the pose samplers' test) under the step's rule, env n's move start[n] -> end[n]."""
    n, dev = sim.num_envs, sim.device
    out = wp.zeros(n, dtype=wp.int32, device=dev)
    wp.launch(queries.move_collides, n, [sim.pool.mesh_ids, sim._placement, wp.array(np.arange(n, dtype=np.int32)),
                                         wp.array(start, dtype=wp.vec3), wp.array(end, dtype=wp.vec3),
                                         sim._collision_rule, out], device=dev)
    return out.numpy()


# every BVH constructor answers the same point and ray queries (SimCfg.bvh_constructor changes only their speed)
@pytest.mark.parametrize("bvh, pieces", [(None, 8), (None, 1), ("median", 8), ("cubql", 8)])
def test_random_moves_against_brute_force_distance(bvh, pieces):
    rng = np.random.default_rng(4)
    mesh = trimesh.util.concatenate([wall_mesh(), trimesh.creation.icosphere(subdivisions=2, radius=1.5)
                                     .apply_translation((3.0, 1.0, 3.0))])
    n = 200
    start = rng.uniform((-4, -4, 1), (5, 4, 6), (n, 3))
    end = start + rng.normal(0, 2.5, (n, 3))
    end[:, 2] = np.clip(end[:, 2], 1.0, 9.0)
    end[:, :2] = np.clip(end[:, :2], -9.5, 9.5)
    # brute force: min distance from 400 points along each segment to the mesh
    tt = np.linspace(0, 1, 400)
    pts = (start[:, None] + tt[None, :, None] * (end - start)[:, None]).reshape(-1, 3)
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
    dmin = dist.reshape(n, -1).min(1)
    step = np.linalg.norm(end - start, axis=1) / 399  # sampling error bound of dmin
    start_clear = dist.reshape(n, -1)[:, 0] > R
    cfg = SimCfg(res=8, obs_res=8, collision_radius=R, bvh_constructor=bvh, collision_pieces=pieces)
    sim = Simulator([scene_from_trimesh(mesh, "wall+ball", num_samples=2000)], n, cfg)
    got, _ = move(sim, start, end)
    sure_hit = (dmin < 0.95 * R) & start_clear
    sure_clear = (dmin - step > 1.001 * R) & start_clear
    assert sure_hit.sum() > 10 and sure_clear.sum() > 10
    np.testing.assert_array_equal(got[sure_hit], 1)
    np.testing.assert_array_equal(got[sure_clear], 0)
    # the pose samplers' query decides every move as the step does (the same pieces)
    np.testing.assert_array_equal(query_collides(sim, start, end), got)
    # bench --parts' other test (one thread a move beside the pieces, or 8 pieces beside one thread) from the same
    # starts to the step's targets: the same on the sure cases
    sim.reset(poses=np.c_[start, np.tile([-0.3, 0.0], (n, 1))])
    bench_parts.other_collision(sim)[1]()
    other = sim.collided.numpy()
    np.testing.assert_array_equal(other[sure_hit], 1)
    np.testing.assert_array_equal(other[sure_clear], 0)
    np.testing.assert_allclose(sim.poses.numpy()[:, :3], end, atol=1e-5)  # reject_colliding off: every move made


@pytest.mark.parametrize("pieces", PIECES)
def test_moves_through_waypoints_are_swept_segment_by_segment(pieces):
    """SimCfg.move_waypoints: a move through K points collides exactly when one of its K + 1 segments does, each
    segment checked by the straight-move kernel; around the wall's end no segment touches it where the straight move
    goes through; without via a step fills the points along the segment (the straight move's outcome)."""
    rng = np.random.default_rng(7)
    n, k = 64, 2
    start = np.c_[rng.uniform(-4, -1, n), rng.uniform(-5, 5, n), rng.uniform(0.6, 6, n)]
    end = np.c_[rng.uniform(1, 4, n), rng.uniform(-5, 5, n), rng.uniform(0.6, 6, n)]
    via = np.stack([np.c_[rng.uniform(-4, 4, n), rng.uniform(-6, 6, n), rng.uniform(0.0, 8, n)] for _ in range(k)], 1)
    start[:2], end[:2] = (-3.0, 0.0, 3.0), (3.0, 0.0, 3.0)  # straight through the wall
    via[0] = [[-1.0, 4.0, 3.0], [1.0, 4.0, 3.0]]  # around the wall's end (y = 3) at 1 m
    via[1] = [[-1.0, 0.0, 3.0], [0.0, 0.0, 3.0]]  # the second point inside the wall
    cfg = SimCfg(res=8, obs_res=8, collision_radius=R, move_waypoints=k, collision_pieces=pieces)
    sim = Simulator([scene_from_trimesh(wall_mesh(), "wall", num_samples=2000)], n, cfg)
    look = np.tile([-0.3, 0.0], (n, 1))
    sim.reset(poses=np.c_[start, look])
    sim.step(torch.as_tensor(np.c_[end, look], dtype=torch.float32), via=torch.as_tensor(via, dtype=torch.float32))
    got = sim.collided.numpy().copy()
    points = np.concatenate([start[:, None], via, end[:, None]], axis=1)
    straight = make_sim(n, pieces=pieces)
    segments = np.stack([move(straight, points[:, i], points[:, i + 1])[0] for i in range(k + 1)], 1)
    np.testing.assert_array_equal(got, segments.max(1))
    assert got[0] == 0 and got[1] == 1 and 0 < got.mean() < 1
    sim.reset(poses=np.c_[start, look])  # bench --parts' other test: the same outcomes here
    assert bench_parts.same_collisions(sim, bench_parts.other_collision(sim)[1]) == 1.0
    np.testing.assert_array_equal(move(make_sim(1), start[:1], end[:1])[0], [1])  # the straight move hits the wall
    # no via: the points along the segment, the straight move's outcome
    sim.reset(poses=np.c_[start, look])
    sim.step(torch.as_tensor(np.c_[end, look], dtype=torch.float32))
    np.testing.assert_array_equal(sim.collided.numpy(), move(straight, start, end)[0])
    with pytest.raises(ValueError, match=r"via must be \[64, 2, 3\]"):
        sim.step(torch.as_tensor(np.c_[end, look], dtype=torch.float32), via=torch.zeros(64, 3, 3))
