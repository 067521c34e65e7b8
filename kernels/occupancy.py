"""Log-odds occupancy integration: a 3D DDA (Amanatides & Woo 1987) from the camera to every hit.

A ray o + t d, t in [0, t_end], adds ``c_free`` to every cell of the world grid it passes before its end cell and
``c_occ`` to the end cell (the cell holding the hit). A ray whose end lies outside the grid, or a miss, adds
``c_free`` to every cell until it leaves the grid. Cells the segment only touches (zero-length overlap: an edge, a
corner, or a face it starts on while moving away) are not visited. Log-odds are int32, so atomics are exact.
"""

import warp as wp

from .camera import camera_position, pixel_ray

BIG = 1.0e30


@wp.struct
class Dda:
    cell: wp.vec3i  # current cell (i, j, k)
    step: wp.vec3i  # -1, 0 or +1 per axis
    t_max: wp.vec3  # ray parameter of the next boundary per axis
    t_delta: wp.vec3  # ray parameter across one cell per axis
    t_stop: float  # leave the grid (or the segment) at this parameter
    t_end: float  # parameter of the end point
    has_end: int  # 1: the segment ends inside the grid, the end cell gets c_occ
    alive: int  # 0 once the traversal is over


@wp.func
def dda_axis_cell(g: float, dcomp: float, res: int):
    """Cell index along one axis for grid coordinate g, taking the cell the ray moves into when g is on a boundary."""
    c = wp.floor(g)
    ci = int(c)
    if dcomp < 0.0 and g == c:
        ci = ci - 1
    return wp.clamp(ci, 0, res - 1)


@wp.func
def dda_begin(o: wp.vec3, d: wp.vec3, t_end: float, is_hit: int, lo: wp.vec3, cs: wp.vec3, res: int):
    """Start a traversal of the segment o + t d, t in [0, t_end], through the grid [lo, lo + res * cs]."""
    s = Dda()
    s.alive = 0
    s.has_end = 0
    s.t_end = t_end
    t0 = float(0.0)
    t1 = t_end
    hi = lo + float(res) * cs
    for a in range(3):
        if wp.abs(d[a]) < 1.0e-12:
            if o[a] < lo[a] or o[a] > hi[a]:
                t1 = -1.0
        else:
            ta = (lo[a] - o[a]) / d[a]
            tb = (hi[a] - o[a]) / d[a]
            t0 = wp.max(t0, wp.min(ta, tb))
            t1 = wp.min(t1, wp.max(ta, tb))
    if t0 >= t1:
        return s
    s.alive = 1
    s.t_stop = t1
    if is_hit != 0 and t_end <= t1:
        s.has_end = 1
    p = o + t0 * d
    cell = wp.vec3i(0, 0, 0)
    step = wp.vec3i(0, 0, 0)
    t_max = wp.vec3(BIG, BIG, BIG)
    t_delta = wp.vec3(BIG, BIG, BIG)
    for a in range(3):
        g = (p[a] - lo[a]) / cs[a]
        ca = dda_axis_cell(g, d[a], res)
        cell[a] = ca
        if d[a] > 1.0e-12:
            step[a] = 1
            t_max[a] = (lo[a] + float(ca + 1) * cs[a] - o[a]) / d[a]
            t_delta[a] = cs[a] / d[a]
        elif d[a] < -1.0e-12:
            step[a] = -1
            t_max[a] = (lo[a] + float(ca) * cs[a] - o[a]) / d[a]
            t_delta[a] = -cs[a] / d[a]
    s.cell = cell
    s.step = step
    s.t_max = t_max
    s.t_delta = t_delta
    return s


@wp.func
def dda_next_t(s: Dda):
    return wp.min(wp.min(s.t_max[0], s.t_max[1]), s.t_max[2])


@wp.func
def dda_at_end(s: Dda):
    """True if the current cell is the end cell: the segment ends before its next boundary."""
    return s.has_end != 0 and dda_next_t(s) >= s.t_end


@wp.func
def dda_advance(s: Dda, res: int):
    """Step into the next cell, or end the traversal when the segment leaves the grid."""
    r = s
    t = dda_next_t(s)
    if t >= s.t_stop:
        r.alive = 0
        return r
    a = int(2)
    if s.t_max[0] <= s.t_max[1] and s.t_max[0] <= s.t_max[2]:
        a = 0
    elif s.t_max[1] <= s.t_max[2]:
        a = 1
    c = r.cell
    c[a] = c[a] + s.step[a]
    r.cell = c
    tm = r.t_max
    tm[a] = tm[a] + s.t_delta[a]
    r.t_max = tm
    if c[a] < 0 or c[a] >= res:
        r.alive = 0
    return r


@wp.kernel
def integrate(
    active: wp.array(dtype=wp.int32),
    poses: wp.array2d(dtype=wp.float32),
    depth: wp.array3d(dtype=wp.float32),
    rays_res: int,
    tan_half: float,
    far: float,
    integrate_misses: int,
    grid_lo: wp.vec3,
    cell_size: wp.vec3,
    c_free: int,
    c_occ: int,
    log_odds: wp.array4d(dtype=wp.int32),
):
    """One thread per (env, a, b) of a rays_res x rays_res strided subset of the depth image's pixels (all pixels
    when rays_res == H): atomically add c_free / c_occ along the DDA from the camera to the back-projected point.
    log_odds is [N, R, R, R] indexed [n, k, j, i]."""
    n, a, b = wp.tid()
    if active[n] == 0:
        return
    h = depth.shape[1]
    w = depth.shape[2]
    i = ((2 * a + 1) * h) // (2 * rays_res)
    j = ((2 * b + 1) * w) // (2 * rays_res)
    z = depth[n, i, j]
    is_hit = int(0)
    if z < far:
        is_hit = 1
    elif integrate_misses == 0:
        return
    res = log_odds.shape[1]
    o = camera_position(poses, n)
    d = pixel_ray(poses[n, 3], poses[n, 4], i, j, h, w, tan_half)
    s = dda_begin(o, d, z, is_hit, grid_lo, cell_size, res)
    for _it in range(3 * res + 3):
        if s.alive == 0:
            break
        c = s.cell
        if dda_at_end(s):
            wp.atomic_add(log_odds, n, c[2], c[1], c[0], c_occ)
            break
        wp.atomic_add(log_odds, n, c[2], c[1], c[0], c_free)
        s = dda_advance(s, res)


@wp.kernel
def trace(
    origins: wp.array(dtype=wp.vec3),
    dirs: wp.array(dtype=wp.vec3),
    t_end: wp.array(dtype=wp.float32),
    is_hit: wp.array(dtype=wp.int32),
    grid_lo: wp.vec3,
    cell_size: wp.vec3,
    res: int,
    cells: wp.array2d(dtype=wp.int32),
    is_end: wp.array2d(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
):
    """The cell list (linear i + R (j + R k)) the DDA visits for each segment, and which of them is the end cell.
    cells / is_end are [M, max_cells]; for inspection and tests."""
    r = wp.tid()
    s = dda_begin(origins[r], dirs[r], t_end[r], is_hit[r], grid_lo, cell_size, res)
    m = int(0)
    for _it in range(3 * res + 3):
        if s.alive == 0 or m >= cells.shape[1]:
            break
        c = s.cell
        cells[r, m] = c[0] + res * (c[1] + res * c[2])
        if dda_at_end(s):
            is_end[r, m] = 1
            m += 1
            break
        is_end[r, m] = 0
        m += 1
        s = dda_advance(s, res)
    count[r] = m


@wp.kernel
def clear_grid(active: wp.array(dtype=wp.int32), log_odds: wp.array2d(dtype=wp.int32)):
    """Zero the log-odds of masked envs; the grid viewed as [N, R^3]."""
    n, m = wp.tid()
    if active[n] != 0:
        log_odds[n, m] = 0
