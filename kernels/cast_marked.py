"""The casts with the hit marking fused in (``SimCfg.fuse_hit_marking``): each cast thread marks its own hit, so
the step needs no ``occupancy.integrate_hits`` and reads no depth back for it.

A hit pixel marks what ``integrate_hits`` marks for it: its end cell scanned and, with pixel blocks, c_occ added
to it; its fine surface voxel seen. On CUDA the threads of a warp holding the same cell (or voxel) are grouped
(``__match_any_sync``) and one of them does the group's atomic, c_occ times the group's size: the same integer
sums and bit sets as one atomic per pixel, with about as many atomics as ``integrate_hits``' per-block slots. With
one atomic per pixel the cast takes 1.9 x as long at 400^2, where a block's 64 pixels share few cells (row 24 of
docs/performance.md). No atomic's old value is waited for: ``coverage.update_cells`` counts the bits. On the CPU
every pixel does its own.
"""

import warp as wp

from .camera import Images, SceneColors, cast_pixel, render_gray, render_rgb
from .coverage import ScanMarks, SurfaceMarks, mark_bit, mark_scanned
from .fine_lookup import fine_voxel_index
from .grid import Grid
from .occupancy import end_cell
from .rows import table_at

wp.set_module_options({"enable_backward": False})


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    unsigned int peers = __match_any_sync(__activemask(), (unsigned long long)key);
    return ((__ffs(peers) - 1) == (int)(threadIdx.x & 31)) ? __popc(peers) : 0;
#else
    return 1;
#endif
""")
def lead_count(key: wp.int64) -> int:
    """How many of the warp's active threads hold ``key`` if this thread is the lowest of them, else 0 (the CPU:
    always 1, every thread its own group)."""
    ...


@wp.struct
class HitMarks:
    """What a marked cast marks (``integrate_hits``' arguments): the ``grid`` geometry and ``log_odds`` [N, R^3],
    with ``add_occ`` != 0 (pixel blocks) the end cells' c_occ; the scanned cells ``scan``; the fine voxels ``seen``."""

    grid: Grid
    log_odds: wp.array2d(dtype=wp.int32)
    add_occ: int
    scan: ScanMarks
    seen: SurfaceMarks


@wp.func
def mark_hit(m: HitMarks, cams: wp.array2d(dtype=wp.vec3), n: int, i: int, j: int, h: int, w: int, z: float,
             p_s: wp.vec3):
    """The marks of hit pixel (i, j) of env n at depth z, scene-frame point p_s (the cast's), one atomic per group of
    the warp's threads with the same end cell (or fine voxel): ``lead_count``."""
    res = m.grid.res
    c = end_cell(cams, n, i, j, h, w, z, m.grid)
    if c >= 0:
        k = lead_count(wp.int64(n) * wp.int64(res * res * res) + wp.int64(c))
        if k > 0:
            mark_scanned(m.scan, n, c)
            if m.add_occ != 0:
                wp.atomic_add(m.log_odds, n, c, m.grid.c_occ * k)
    if m.seen.mark != 0:
        f = fine_voxel_index(p_s, table_at(m.seen.scene_ids, n), m.seen.fine)
        if f >= 0:
            if lead_count(wp.int64(n) * wp.int64(m.seen.seen_bits.shape[1]) * wp.int64(32) + wp.int64(f)) > 0:
                mark_bit(m.seen.seen_bits, n, f)


@wp.kernel
def cast_gray_marked(
    active: wp.array(dtype=wp.int32),
    cams: wp.array2d(dtype=wp.vec3),
    scene_ids: wp.array(dtype=wp.int32),
    mesh_ids: wp.array(dtype=wp.uint64),
    face_albedo: wp.array(dtype=wp.float32),
    face_normal: wp.array(dtype=wp.vec3),
    face_offset: wp.array(dtype=wp.int32),
    colors: SceneColors,
    far: float,
    ambient: float,
    out: Images,
    marks: HitMarks,
):
    """``camera.cast_gray``, then the pixel's hit marked (``mark_hit``)."""
    n, t = wp.tid()
    h = out.depth.shape[1]
    w = out.depth.shape[2]
    i, j, inside = cast_pixel(t, h, w, out.pixel_tiles)
    if active[n] != 0 and inside:
        z, p_s = render_gray(out, cams, n, i, j, scene_ids[n], mesh_ids, face_albedo, face_normal, face_offset, far,
                             ambient)
        if z < far:  # integrate_hits' test of a hit
            mark_hit(marks, cams, n, i, j, h, w, z, p_s)


@wp.kernel
def cast_rgb_marked(
    active: wp.array(dtype=wp.int32),
    cams: wp.array2d(dtype=wp.vec3),
    scene_ids: wp.array(dtype=wp.int32),
    mesh_ids: wp.array(dtype=wp.uint64),
    face_albedo: wp.array(dtype=wp.float32),
    face_normal: wp.array(dtype=wp.vec3),
    face_offset: wp.array(dtype=wp.int32),
    colors: SceneColors,
    far: float,
    ambient: float,
    out: Images,
    marks: HitMarks,
):
    """``camera.cast_rgb``, then the pixel's hit marked (``mark_hit``)."""
    n, t = wp.tid()
    h = out.depth.shape[1]
    w = out.depth.shape[2]
    i, j, inside = cast_pixel(t, h, w, out.pixel_tiles)
    if active[n] != 0 and inside:
        z, p_s = render_rgb(out, cams, n, i, j, scene_ids[n], mesh_ids, face_albedo, face_normal, face_offset,
                            colors, far, ambient)
        if z < far:  # integrate_hits' test of a hit
            mark_hit(marks, cams, n, i, j, h, w, z, p_s)
