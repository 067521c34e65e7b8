"""Collision of a camera move: a sphere of radius r swept from the previous position to the new one (through the
move's waypoints, when it has some).

Against the mesh (in the env's scene frame, radius r / s): the centre line is ray-cast (thin walls), then the sphere
is sphere-traced along the segment with closest-point queries: from a point at distance D from the mesh the next
max(D - r, h) metres are provably clear when the step is D - r; the floor h = substep * r bounds the query count.
Any approach closer than r * sqrt(1 - substep^2 / 4) is found (0.968 r for substep 0.5); nothing farther than r is
reported. Leaving the pose box [pose_lo, pose_hi] or ending below z = r (the ground) also collides.

Each segment is swept in ``CollisionRule.pieces`` equal pieces, each trace starting afresh (the same guarantee, other
sample points). The step launches ``collide_pieces`` (a thread a piece: on the GPU 4096 moves are otherwise 4096
threads, each one long chain of BVH queries) then ``apply_moves``; ``collide`` is the one-thread-a-move kernel
(``SimCfg.collision_pieces = 1``). Whichever runs, a rule decides every move alike: ``move_hits`` (behind
``queries.move_collides``) sweeps the rule's pieces in a loop. The baselines' ``CollisionQuery`` builds its rule with
one piece (``policies/baselines.py``).
"""

import warp as wp

from .camera import place_camera
from .placement import EnvPlacement, env_to_scene_point

wp.set_module_options({"enable_backward": False})

COLLISION_PIECES = 8  # SimCfg.collision_pieces' default: a rule built without ``pieces`` decides as the default step


@wp.struct
class CollisionRule:
    """The sphere of ``radius`` (world metres) swept along a move, sphere-traced with a floor step of ``substep``
    radii, each segment in ``pieces`` equal pieces; the move's end must lie in the position box [``pose_lo``,
    ``pose_hi``] and at least ``radius`` above the ground."""

    radius: float
    substep: float
    pieces: int
    pose_lo: wp.vec3
    pose_hi: wp.vec3


def collision_rule(radius: float, substep: float, pose_lo, pose_hi, pieces: int = COLLISION_PIECES) -> CollisionRule:
    rule = CollisionRule()
    rule.radius, rule.substep, rule.pieces = float(radius), float(substep), int(pieces)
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
def segment_point(a: wp.vec3, b: wp.vec3, k: int, pieces: int):
    """The start of piece k of the segment a -> b cut in ``pieces`` equal pieces (exactly a at 0, b at ``pieces``)."""
    if k == 0:
        return a
    if k == pieces:
        return b
    return a + (b - a) * (float(k) / float(pieces))


@wp.func
def piece_hits(mesh_ids: wp.array(dtype=wp.uint64), placement: EnvPlacement, n: int, a: wp.vec3, b: wp.vec3, k: int,
               rule: CollisionRule):
    """``sweep_hits`` along piece k of the ``rule.pieces`` pieces of env n's world segment a -> b."""
    return sweep_hits(mesh_ids, placement, n, segment_point(a, b, k, rule.pieces),
                      segment_point(a, b, k + 1, rule.pieces), rule)


@wp.func
def move_hits(mesh_ids: wp.array(dtype=wp.uint64), placement: EnvPlacement, n: int, a: wp.vec3, b: wp.vec3,
              rule: CollisionRule):
    """1 if env n's world move a -> b collides under ``rule``: b outside the pose box or below ``radius`` above the
    ground, or the sphere swept along one of the segment's pieces touches the env's mesh (in its scene frame)."""
    if outside_rule_box(b, rule) != 0:
        return 1
    for k in range(rule.pieces):
        if piece_hits(mesh_ids, placement, n, a, b, k, rule) != 0:
            return 1
    return 0


@wp.func
def move_segment(poses: wp.array2d(dtype=wp.float32), target: wp.array2d(dtype=wp.float32),
                 via: wp.array2d(dtype=wp.vec3), num_via: int, n: int, s: int):
    """(start, end) of segment s of env n's move, the polyline poses[n] -> via[n, 0] -> ... -> target[n]."""
    a = wp.vec3(poses[n, 0], poses[n, 1], poses[n, 2])
    if s > 0:
        a = via[n, s - 1]
    b = wp.vec3(target[n, 0], target[n, 1], target[n, 2])
    if s < num_via:
        b = via[n, s]
    return a, b


@wp.func
def target_finite(target: wp.array2d(dtype=wp.float32), n: int):
    """1 if every component of env n's target pose is finite."""
    for k in range(5):
        if not wp.isfinite(target[n, k]):
            return 0
    return 1


@wp.func
def point_finite(p: wp.vec3):
    """1 if every component of p is finite."""
    return wp.where(wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2]), 1, 0)


@wp.func
def via_finite(via: wp.array2d(dtype=wp.vec3), num_via: int, n: int):
    """1 if every one of env n's ``num_via`` waypoints is finite."""
    for s in range(num_via):
        if point_finite(via[n, s]) == 0:
            return 0
    return 1


# A move's hit code above 1 (collide, collide_pieces -> apply_moves): a non-finite waypoint. It collides and, as a
# non-finite target, is never stored whatever ``reject``: the sweep of a NaN segment finds nothing, so it is no test.
NOT_FINITE = wp.constant(2)


@wp.func
def store_move(target: wp.array2d(dtype=wp.float32), n: int, hit: int, reject: int,
               poses: wp.array2d(dtype=wp.float32), collided: wp.array(dtype=wp.int32)):
    """collided[n] = hit (0 or 1); poses[n] = target[n], unless the move hit and ``reject`` != 0 (the camera stays).
    A target with a NaN or infinite component, or a hit of ``NOT_FINITE`` (a waypoint), collides and is never
    stored, whatever ``reject``."""
    finite = wp.where(hit >= NOT_FINITE, 0, target_finite(target, n))
    collided[n] = wp.max(wp.min(hit, 1), 1 - finite)
    if finite != 0 and (hit == 0 or reject == 0):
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
    """dim N, one thread a move: collided[n] = 1 if the move poses[n] -> via[n, 0 .. num_via - 1] -> target[n]
    collides (each point in the pose box, the sphere swept along each segment's pieces); then poses[n] = target[n],
    unless it collided and reject != 0 (the camera stays). A target with a NaN or infinite component is never
    stored: it counts as a collision and the camera stays, whatever ``reject``; so does a non-finite waypoint."""
    n = wp.tid()
    if active[n] == 0:
        return
    hit = NOT_FINITE * (1 - via_finite(via, num_via, n))
    hit = wp.max(hit, 1 - target_finite(target, n))  # a non-finite target or waypoint is not swept
    for s in range(num_via + 1):
        if hit == 0:
            a, b = move_segment(poses, target, via, num_via, n, s)
            hit = move_hits(mesh_ids, placement, n, a, b, rule)
    store_move(target, n, hit, reject, poses, collided)


@wp.kernel
def collide_pieces(active: wp.array(dtype=wp.int32), target: wp.array2d(dtype=wp.float32), placement: EnvPlacement,
                   mesh_ids: wp.array(dtype=wp.uint64), rule: CollisionRule, via: wp.array2d(dtype=wp.vec3),
                   num_via: int, poses: wp.array2d(dtype=wp.float32), hit: wp.array(dtype=wp.int32)):
    """dim (N, (num_via + 1) rule.pieces): ``collide``'s test a thread a piece. Thread (n, m) sweeps the sphere along
    piece m % pieces of segment m // pieces of env n's move (the last piece also tests the segment's end against the
    pose box and the ground); a collision raises hit[n], which ``apply_moves`` reads and clears. A segment with a
    non-finite waypoint at either end raises it to ``NOT_FINITE`` unswept (as ``collide``, the start pose aside)."""
    n, m = wp.tid()
    if active[n] == 0 or target_finite(target, n) == 0:
        return
    s = m // rule.pieces
    k = m - s * rule.pieces
    a, b = move_segment(poses, target, via, num_via, n, s)
    if point_finite(b) == 0 or (s > 0 and point_finite(a) == 0):  # b: a waypoint (the target is finite); a too
        wp.atomic_max(hit, n, NOT_FINITE)
        return
    c = int(0)
    if k == rule.pieces - 1:
        c = outside_rule_box(b, rule)
    if c == 0:
        c = piece_hits(mesh_ids, placement, n, a, b, k, rule)
    if c != 0:
        wp.atomic_max(hit, n, 1)


@wp.kernel
def apply_moves(active: wp.array(dtype=wp.int32), target: wp.array2d(dtype=wp.float32), reject: int,
                hit: wp.array(dtype=wp.int32), poses: wp.array2d(dtype=wp.float32),
                collided: wp.array(dtype=wp.int32), placement: EnvPlacement, tan_half: float, aspect: float,
                light_pos: wp.vec3, cams: wp.array2d(dtype=wp.vec3)):
    """dim N, after ``collide_pieces``: collided[n] = hit[n] (hit cleared for the next step), the move applied as
    ``collide`` does (a non-finite target or waypoint collides and is never stored), then the camera placed at the
    env's pose (``camera.place_camera``): one launch of the step's graph where two cost a node each (row 34)."""
    n = wp.tid()
    if active[n] == 0:
        return
    c = hit[n]
    hit[n] = 0
    store_move(target, n, c, reject, poses, collided)
    place_camera(poses, n, placement, tan_half, aspect, light_pos, cams)
