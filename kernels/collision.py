"""Collision of a camera move: a sphere of radius r swept from the previous position to the new one (through the
move's waypoints, when it has some).

Against the mesh (in the env's scene frame, radius r / s): the centre line is ray-cast (thin walls), then the sphere
is sphere-traced along the segment with closest-point queries: from a point at distance D from the mesh the next
max(D - r, h) metres are provably clear when the step is D - r; the floor h = substep * r bounds the query count.
Any approach closer than r * sqrt(1 - substep^2 / 4) is found (0.968 r for substep 0.5); nothing farther than r is
reported. Leaving the pose box [pose_lo, pose_hi] or ending below z = r (the ground) also collides.
"""

import warp as wp

from .placement import EnvPlacement, env_to_scene_point

wp.set_module_options({"enable_backward": False})


@wp.struct
class CollisionRule:
    """The sphere of ``radius`` (world metres) swept along a move, sphere-traced with a floor step of ``substep``
    radii; the move's end must lie in the position box [``pose_lo``, ``pose_hi``] and at least ``radius`` above the
    ground."""

    radius: float
    substep: float
    pose_lo: wp.vec3
    pose_hi: wp.vec3


def collision_rule(radius: float, substep: float, pose_lo, pose_hi) -> CollisionRule:
    rule = CollisionRule()
    rule.radius, rule.substep = float(radius), float(substep)
    rule.pose_lo = wp.vec3(*[float(v) for v in pose_lo[:3]])
    rule.pose_hi = wp.vec3(*[float(v) for v in pose_hi[:3]])
    return rule


@wp.func
def sphere_sweep_hits(mesh: wp.uint64, a: wp.vec3, b: wp.vec3, r: float, h: float):
    """1 if a sphere of radius r moved from a to b (mesh frame) touches the mesh, else 0."""
    seg = b - a
    length = wp.length(seg)
    dirn = wp.vec3(0.0, 0.0, 0.0)
    if length > 0.0:
        dirn = seg / length
        ray = wp.mesh_query_ray(mesh, a, dirn, length)
        if ray.result:
            return 1
    t = float(0.0)
    for _it in range(int(length / h) + 3):
        p = a + t * dirn
        q = wp.mesh_query_point_no_sign(mesh, p, length - t + r)
        if not q.result:
            return 0
        dist = wp.length(wp.mesh_eval_position(mesh, q.face, q.u, q.v) - p)
        if dist < r:
            return 1
        if t >= length:
            return 0
        t = wp.min(t + wp.max(dist - r, h), length)
    return 0


@wp.func
def outside_rule_box(b: wp.vec3, rule: CollisionRule):
    """1 if the world point b lies outside the pose box or below ``radius`` above the ground."""
    for k in range(3):
        if b[k] < rule.pose_lo[k] or b[k] > rule.pose_hi[k]:
            return 1
    if b[2] < rule.radius:
        return 1
    return 0


@wp.func
def sweep_hits(mesh_ids: wp.array(dtype=wp.uint64), placement: EnvPlacement, n: int, a: wp.vec3, b: wp.vec3,
               rule: CollisionRule):
    """1 if the sphere of ``rule`` swept along env n's world segment a -> b touches its mesh (in its scene frame)."""
    rs = rule.radius / placement.scale[n]
    return sphere_sweep_hits(mesh_ids[placement.scene[n]], env_to_scene_point(placement, n, a),
                             env_to_scene_point(placement, n, b), rs, rule.substep * rs)


@wp.func
def move_hits(mesh_ids: wp.array(dtype=wp.uint64), placement: EnvPlacement, n: int, a: wp.vec3, b: wp.vec3,
              rule: CollisionRule):
    """1 if env n's world move a -> b collides under ``rule``: b outside the pose box or below ``radius`` above the
    ground, or the sphere swept along the segment touches the env's mesh (in its scene frame)."""
    if outside_rule_box(b, rule) != 0:
        return 1
    return sweep_hits(mesh_ids, placement, n, a, b, rule)


@wp.func
def target_finite(target: wp.array2d(dtype=wp.float32), n: int):
    """1 if every component of env n's target pose is finite."""
    for k in range(5):
        if not wp.isfinite(target[n, k]):
            return 0
    return 1


@wp.func
def store_move(target: wp.array2d(dtype=wp.float32), n: int, hit: int, reject: int,
               poses: wp.array2d(dtype=wp.float32), collided: wp.array(dtype=wp.int32)):
    """collided[n] = hit; poses[n] = target[n], unless the move hit and ``reject`` != 0 (the camera stays)."""
    collided[n] = hit
    if hit == 0 or reject == 0:
        for k in range(5):
            poses[n, k] = target[n, k]


@wp.kernel
def collide(
    active: wp.array(dtype=wp.int32),
    target: wp.array2d(dtype=wp.float32),
    placement: EnvPlacement,
    mesh_ids: wp.array(dtype=wp.uint64),
    rule: CollisionRule,
    reject: int,
    via: wp.array2d(dtype=wp.vec3),
    num_via: int,
    poses: wp.array2d(dtype=wp.float32),
    collided: wp.array(dtype=wp.int32),
):
    """dim N: collided[n] = 1 if the move poses[n] -> via[n, 0 .. num_via - 1] -> target[n] collides (each point in
    the pose box, the sphere swept along each segment); then poses[n] = target[n], unless it collided and reject != 0
    (the camera stays). A target with a NaN or infinite component is never stored: it counts as a collision and the
    camera stays, whatever ``reject``."""
    n = wp.tid()
    if active[n] == 0:
        return
    if target_finite(target, n) == 0:
        collided[n] = 1
        return
    a = wp.vec3(poses[n, 0], poses[n, 1], poses[n, 2])
    b = wp.vec3(target[n, 0], target[n, 1], target[n, 2])
    hit = int(0)
    for k in range(num_via):  # the polyline a -> via[n, 0] -> ... -> b, segment by segment
        if hit == 0:
            hit = move_hits(mesh_ids, placement, n, a, via[n, k], rule)
            a = via[n, k]
    if hit == 0:
        hit = move_hits(mesh_ids, placement, n, a, b, rule)
    store_move(target, n, hit, reject, poses, collided)
