"""Outer surface of a mesh: does a surface sample see the open air around the building?

A sample reaches outside when one of a fixed set of directions leaves it without hitting the mesh (starting a small
offset off its face, on the side the direction points to) and without reaching the ground first: a downward
direction must leave the building's bounding cylinder (centre, radius) before it falls to the ground plane. Samples
that reach outside in no direction (the insides of walls, floors under roofs, rooms without a window) are where no
camera flying around the building can look.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def cylinder_exit(o: wp.vec3, d: wp.vec3, centre: wp.vec2, radius: float) -> float:
    """Distance along the unit direction ``d`` from ``o`` (inside the vertical cylinder) to the cylinder's wall;
    1e30 for a vertical direction."""
    a = d[0] * d[0] + d[1] * d[1]
    if a < 1.0e-12:
        return 1.0e30
    x = o[0] - centre[0]
    y = o[1] - centre[1]
    b = x * d[0] + y * d[1]
    c = x * x + y * y - radius * radius
    return (-b + wp.sqrt(wp.max(b * b - a * c, 0.0))) / a


@wp.kernel
def sample_reaches_outside(
    mesh: wp.uint64,  # the scene mesh
    points: wp.array(dtype=wp.vec3),  # [P] surface samples
    normals: wp.array(dtype=wp.vec3),  # [P] unit normal of each sample's face (zero for a degenerate face)
    directions: wp.array(dtype=wp.vec3),  # [D] unit directions to try, spread over the sphere
    stride: int,  # step through the directions (coprime with D), so that consecutive tries point apart
    centre: wp.vec2,  # bounding cylinder: axis (x, y) ...
    radius: float,  # ... and radius, metres
    ground: float,  # z of the ground plane
    offset: float,  # start this far off the face, metres
    out: wp.array(dtype=wp.int32),  # [P] 1 when some direction reaches outside
):
    i = wp.tid()
    p = points[i]
    n = normals[i]
    num = directions.shape[0]
    flat = wp.length(n) < 0.5
    for k in range(num):
        d = directions[(i + k * stride) % num]
        c = wp.dot(d, n)
        o = p + d * offset
        if not flat:
            if wp.abs(c) < 0.02:  # grazing the face: the start point would sit on it
                continue
            o = p + n * wp.sign(c) * offset
        if d[2] < 0.0:
            if (o[2] - ground) / (-d[2]) < cylinder_exit(o, d, centre, radius):
                continue
        q = wp.mesh_query_ray(mesh, o, d, 1.0e6)
        if not q.result:
            out[i] = 1
            return
    out[i] = 0
