"""Geometric queries for pose samplers (baselines, greedy candidates): does a camera move collide with a scene mesh?"""

import warp as wp


@wp.func
def world_to_scene(p: wp.vec3, t: wp.vec3, yaw: float, scale: float) -> wp.vec3:
    """Inverse env transform: p_scene = Rz(-yaw) (p - t) / scale."""
    q = (p - t) / scale
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    return wp.vec3(c * q[0] + s * q[1], -s * q[0] + c * q[1], q[2])


@wp.kernel
def move_collides(
    mesh_ids: wp.array(dtype=wp.uint64),  # [S] one mesh per scene, scene frame
    env_scene: wp.array(dtype=wp.int32),  # [N] scene index per env
    env_t: wp.array(dtype=wp.vec3),  # [N] env translation, metres
    env_yaw: wp.array(dtype=float),  # [N] env yaw, radians
    env_scale: wp.array(dtype=float),  # [N] env scale
    query_env: wp.array(dtype=wp.int32),  # [M] env of each query
    start: wp.array(dtype=wp.vec3),  # [M] world start position, metres
    end: wp.array(dtype=wp.vec3),  # [M] world end position, metres
    radius: float,  # collision sphere radius, world metres
    out: wp.array(dtype=wp.int32),  # [M] 1 if the end sphere touches the mesh or the straight segment crosses it
):
    m = wp.tid()
    n = query_env[m]
    mesh = mesh_ids[env_scene[n]]
    s = env_scale[n]
    a = world_to_scene(start[m], env_t[n], env_yaw[n], s)
    b = world_to_scene(end[m], env_t[n], env_yaw[n], s)
    hit = int(0)
    q = wp.mesh_query_point_no_sign(mesh, b, radius / s)
    if q.result:
        hit = 1
    d = b - a
    length = wp.length(d)
    if hit == 0 and length > 1.0e-6:
        if wp.mesh_query_ray_anyhit(mesh, a, d / length, length):
            hit = 1
    out[m] = hit
