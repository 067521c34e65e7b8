"""Geometric queries for pose samplers (baselines, greedy candidates): would a camera move collide?

The test is the simulator's own (``collision.move_hits``: the swept sphere, the pose box and the ground), so a pose that
passes here is never rejected by ``Simulator.step``.
"""

import warp as wp

from .collision import move_hits


@wp.kernel
def move_collides(
    mesh_ids: wp.array(dtype=wp.uint64),  # [S] one mesh per scene, scene frame
    env_scene: wp.array(dtype=wp.int32),  # [N] scene index per env
    env_t: wp.array(dtype=wp.vec3),  # [N] env translation, metres
    env_yaw: wp.array(dtype=wp.float32),  # [N] env yaw, radians
    env_scale: wp.array(dtype=wp.float32),  # [N] env scale
    query_env: wp.array(dtype=wp.int32),  # [M] env of each query
    start: wp.array(dtype=wp.vec3),  # [M] world start position, metres
    end: wp.array(dtype=wp.vec3),  # [M] world end position, metres
    radius: float,  # collision sphere radius, world metres
    substep: float,  # sphere-tracing floor, in radii (the simulator's)
    pose_lo: wp.vec3,  # position box, metres
    pose_hi: wp.vec3,
    out: wp.array(dtype=wp.int32),  # [M] 1 if the move collides
):
    m = wp.tid()
    n = query_env[m]
    out[m] = move_hits(mesh_ids[env_scene[n]], start[m], end[m], env_yaw[n], env_t[n], env_scale[n], radius, substep,
                       pose_lo, pose_hi)
