"""Clearance of straight flight segments from a mesh (mission safety): the smallest distance of sampled points."""

import warp as wp


@wp.kernel
def segment_clearance(
    mesh: wp.uint64,  # the real-size mesh, metres around a point near it (float32 keeps cm there; RealMesh)
    seg_a: wp.array(dtype=wp.vec3),  # [M] segment starts, metres in the mesh's frame
    seg_b: wp.array(dtype=wp.vec3),  # [M] segment ends, metres in the mesh's frame
    step: float,  # sample spacing along a segment, metres
    max_dist: float,  # closest-point query radius; farther points report max_dist
    out: wp.array(dtype=wp.float32),  # [M] smallest distance of a sample to the mesh
):
    """Samples every ``step`` metres (both ends included): the segment's true minimum is at most step / 2 lower."""
    m = wp.tid()
    a = seg_a[m]
    d = seg_b[m] - a
    n = wp.int32(wp.ceil(wp.length(d) / step))
    best = max_dist
    for k in range(n + 1):
        u = float(0.0)
        if n > 0:
            u = float(k) / float(n)
        p = a + u * d
        q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
        if q.result:
            best = wp.min(best, wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v)))
    out[m] = best
