"""Log-odds occupancy integration: a 3D DDA (Amanatides & Woo 1987) from the camera to every hit.

A ray o + t d, t in [0, t_end], adds ``c_free`` to every cell of the world grid it passes before its end cell and
``c_occ`` to the end cell (the cell holding the hit). A ray whose end lies outside the grid, or a miss, adds
``c_free`` to every cell until it leaves the grid. Cells the segment only touches (zero-length overlap: an edge, a
corner, or a face it starts on while moving away) are not visited. The end cell is the cell holding the end point
shifted by END_BIAS cells towards +x, +y, +z: a hit on a cell face lands on the face's + side, like a ground-truth
surface point on that face (floor), whichever side the ray comes from. Log-odds are int32, so atomics are exact;
the walks skip the free-space adds to cells already at l_min, which leaves the clamped grid the same (``walk``).
"""

import numpy as np
import warp as wp

from .camera import cam_ray, ray_through
from .coverage import ScanMarks, SurfaceMarks, mark_scanned, mark_seen
from .grid import Grid, divide, grid_coords
from .rows import row_at

wp.set_module_options({"enable_backward": False})

BIG = 1.0e30
END_BIAS = 1.0e-3  # cells
NO_FLOOR = wp.constant(-2147483648)  # ``walk``'s floor that skips nothing


@wp.struct
class Dda:
    cell: wp.vec3i  # current cell (i, j, k)
    step: wp.vec3i  # -1, 0 or +1 per axis
    t_max: wp.vec3  # ray parameter of the next boundary per axis
    t_delta: wp.vec3  # ray parameter across one cell per axis
    t_last: wp.vec3  # per axis: cross no boundary at or after this (the grid exit / segment end, or biased t_end)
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
def dda_begin(o: wp.vec3, d: wp.vec3, t_end: float, is_hit: int, grid: Grid):
    """Start a traversal of the segment o + t d, t in [0, t_end], through the grid [lo, lo + res * cell]. Each axis
    divides once, by its direction component (``inv``), and multiplies after: the walks' setup was a dozen IEEE
    divisions a ray, each with its slow-path check (docs/performance.md, row 27)."""
    lo = grid.lo
    cs = grid.cell
    res = grid.res
    s = Dda()
    s.alive = 0
    s.has_end = 0
    t0 = float(0.0)
    t1 = t_end
    hi = lo + float(res) * cs
    inv = wp.vec3(0.0, 0.0, 0.0)
    for a in range(3):
        if wp.abs(d[a]) < 1.0e-12:
            if o[a] < lo[a] or o[a] > hi[a]:
                t1 = -1.0
        else:
            inv[a] = 1.0 / d[a]
            ta = (lo[a] - o[a]) * inv[a]
            tb = (hi[a] - o[a]) * inv[a]
            t0 = wp.max(t0, wp.min(ta, tb))
            t1 = wp.min(t1, wp.max(ta, tb))
    if t0 >= t1:
        return s
    s.alive = 1
    if is_hit != 0 and t_end <= t1:
        s.has_end = 1
    p = o + t0 * d
    cell = wp.vec3i(0, 0, 0)
    step = wp.vec3i(0, 0, 0)
    t_max = wp.vec3(BIG, BIG, BIG)
    t_delta = wp.vec3(BIG, BIG, BIG)
    for a in range(3):
        g = divide(p[a] - lo[a], cs[a], grid.inv_cell[a])
        ca = dda_axis_cell(g, d[a], res)
        cell[a] = ca
        if d[a] > 1.0e-12:
            step[a] = 1
            t_max[a] = (lo[a] + float(ca + 1) * cs[a] - o[a]) * inv[a]
            t_delta[a] = cs[a] * inv[a]
        elif d[a] < -1.0e-12:
            step[a] = -1
            t_max[a] = (lo[a] + float(ca) * cs[a] - o[a]) * inv[a]
            t_delta[a] = -cs[a] * inv[a]
    t_last = wp.vec3(t1, t1, t1)
    if s.has_end != 0:
        for a in range(3):
            if step[a] != 0:
                t_last[a] = t_end + float(step[a]) * END_BIAS * t_delta[a]
    s.cell = cell
    s.step = step
    s.t_max = t_max
    s.t_delta = t_delta
    s.t_last = t_last
    return s


LEFT_BITS = wp.constant(10)  # Walk.left's bits an axis: grids of up to 2^10 cells a side
LEFT_MASK = wp.constant(1023)
WALKING, AT_LAST, LEFT = 1, 2, 0  # Walk.state: stepping on; stopped before t_last (``lin`` is the last cell); left


@wp.struct
class Walk:
    """Where a traversal ``Dda`` stands: the next boundary per axis, the cells left before the grid's edge per
    axis (``left``: LEFT_BITS bits an axis, x lowest), the linear cell ``lin`` (i + R (j + R k)) and its ``jump``
    per axis step, and its ``state``."""

    t_next: wp.vec3
    left: int
    jump: wp.vec3i
    lin: int
    state: int


@wp.func
def walk_start(s: Dda, res: int):
    """The walk of traversal s at its first cell (LEFT when s is not alive)."""
    w = Walk()
    w.t_next = s.t_max
    w.left = (wp.where(s.step[0] > 0, res - 1 - s.cell[0], s.cell[0])
              | (wp.where(s.step[1] > 0, res - 1 - s.cell[1], s.cell[1]) << LEFT_BITS)
              | (wp.where(s.step[2] > 0, res - 1 - s.cell[2], s.cell[2]) << (2 * LEFT_BITS)))
    w.jump = wp.vec3i(s.step[0], s.step[1] * res, s.step[2] * res * res)
    w.lin = s.cell[0] + res * (s.cell[1] + res * s.cell[2])
    w.state = wp.where(s.alive != 0, WALKING, LEFT)
    return w


@wp.func
def walk_next(w: Walk, s: Dda):
    """One step of a WALKING walk along the axis of the nearest boundary (ties: x, then y), unless that boundary
    lies at or after t_last (then AT_LAST, and ``lin`` is the last cell); else the cell ``lin`` was is passed (it
    gets c_free) and ``lin`` moves on (LEFT when it left the grid). The axis is applied by selects, not branches: a
    warp's rays step along different axes, and branches would run each axis' code in turn (docs/performance.md,
    row 30)."""
    t = w.t_next
    on_x = t[0] <= t[1] and t[0] <= t[2]
    on_y = not on_x and t[1] <= t[2]
    on_z = not on_x and not on_y
    t_a = wp.where(on_x, t[0], wp.where(on_y, t[1], t[2]))
    if t_a >= wp.where(on_x, s.t_last[0], wp.where(on_y, s.t_last[1], s.t_last[2])):
        w.state = AT_LAST
        return w
    d = s.t_delta
    w.t_next = wp.vec3(wp.where(on_x, t[0] + d[0], t[0]), wp.where(on_y, t[1] + d[1], t[1]),
                       wp.where(on_z, t[2] + d[2], t[2]))
    one = wp.where(on_x, 1, wp.where(on_y, 1 << LEFT_BITS, 1 << (2 * LEFT_BITS)))  # a cell of the axis in ``left``
    if (w.left & (one * LEFT_MASK)) == 0:  # no cell left along the axis: the step leaves the grid
        w.state = LEFT
    w.left = w.left - one
    w.lin = w.lin + wp.where(on_x, w.jump[0], wp.where(on_y, w.jump[1], w.jump[2]))
    return w


@wp.func
def last_cell_value(w: Walk, s: Dda, c_free: int, c_end: int):
    """What the walk's last cell ``w.lin`` gets once it stops: c_end when the segment ends in the grid, else c_free
    (it leaves the grid or ends outside it); 0 once it has left the grid (no last cell)."""
    if w.state == LEFT:
        return 0
    if s.has_end != 0:
        return c_end
    return c_free


@wp.func_native("""
    int32_t* cell_value = (int32_t*)((char*)log_odds.data + (size_t)n * log_odds.strides[0]) + cell;
    if (*cell_value > floor)
        wp::atomic_add(cell_value, v);
""")
def add_cell(log_odds: wp.array2d(dtype=wp.int32), n: int, cell: int, v: int, floor: int):
    """log_odds[n, cell] += v unless the cell already holds <= ``floor`` (``walk`` passes NO_FLOOR, below any value
    a cell holds, with its positive adds). One read and one atomic at one address; a row's cells are contiguous."""
    ...


@wp.func
def floor_of(v: int, floor: int):
    """The floor ``add_cell`` gets for an add of v: ``floor`` for a negative add, NO_FLOOR (skip nothing) else."""
    return wp.where(v < 0, floor, NO_FLOOR)


@wp.func
def walk_free(w: Walk, s: Dda, n: int, c_free: int, free_floor: int, log_odds: wp.array2d(dtype=wp.int32)):
    """Step the walk w of traversal s to its end, c_free on every cell it passes (``add_cell`` under
    ``free_floor``); returns the walk at its end."""
    while w.state == WALKING:  # each step takes a cell off one axis' ``left``: at most 3 R steps
        passed = w.lin
        w = walk_next(w, s)
        if w.state != AT_LAST:
            add_cell(log_odds, n, passed, c_free, free_floor)
    return w


@wp.func
def walk(s: Dda, res: int, n: int, c_free: int, c_end: int, floor: int, log_odds: wp.array2d(dtype=wp.int32)):
    """Run the traversal s of env n: c_free on every cell before the last, then ``last_cell_value`` on the last
    (nothing when c_end == 0 and the segment ends in the grid). A negative add to a cell already at or below
    ``floor`` is skipped: with ``floor`` = l_min, and no positive add left in the kernel (c_end <= 0, as with
    blocks, whose hits were added before), the cell ends at or below l_min either way, which ``update_cells`` clamps
    to l_min, so the step's grid is the same while most free-space atomics, those to cells already free, are saved.
    With positive end-cell adds among the walks (every pixel) the caller passes NO_FLOOR: nothing is skipped."""
    w = walk_start(s, res)
    if c_free < 0:  # either way the floor is one value for all threads, kept out of the loop's registers (row 34)
        w = walk_free(w, s, n, c_free, floor, log_odds)
    else:
        w = walk_free(w, s, n, c_free, NO_FLOOR, log_odds)
    v = last_cell_value(w, s, c_free, c_end)
    if v != 0:
        add_cell(log_odds, n, w.lin, v, floor_of(v, floor))


@wp.func
def end_cell(cams: wp.array2d(dtype=wp.vec3), n: int, i: int, j: int, h: int, w: int, z: float, grid: Grid):
    """Linear grid cell of the hit of pixel (i, j) at depth z (nudged by END_BIAS towards +), or -1 outside."""
    res = grid.res
    g = grid_coords(grid, row_at(cams, n, 0) + z * cam_ray(cams, n, 0, i, j, h, w))
    ix = int(wp.floor(g[0] + END_BIAS))
    iy = int(wp.floor(g[1] + END_BIAS))
    iz = int(wp.floor(g[2] + END_BIAS))
    if ix < 0 or iy < 0 or iz < 0 or ix >= res or iy >= res or iz >= res:
        return -1
    return ix + res * (iy + res * iz)


END_SLOTS = 8  # distinct end cells a block thread sums in registers before flushing them with atomics
vec_slots = wp.types.vector(length=END_SLOTS, dtype=wp.int32)


@wp.func
def flush_ends(log_odds: wp.array2d(dtype=wp.int32), n: int, cells: vec_slots, counts: vec_slots, used: int,
               c_occ: int):
    """One atomic per distinct end cell held in the first ``used`` slots: c_occ times its hit count. (Loops over
    the constant END_SLOTS unroll, so the slots are indexed statically and stay in registers.)"""
    for u in range(END_SLOTS):
        if u < used:
            wp.atomic_add(log_odds, n, cells[u], c_occ * counts[u])


@wp.func
def add_end(log_odds: wp.array2d(dtype=wp.int32), n: int, cells: vec_slots, counts: vec_slots, used: int, c: int,
            k: int, c_occ: int):
    """Add k hits of end cell c to the slots (a new slot if c is not held; all slots flushed first when full).
    Returns the updated (cells, counts, used)."""
    slot = int(-1)
    for u in range(END_SLOTS):
        if u < used and cells[u] == c:
            slot = u
    found = slot >= 0
    if not found:
        if used == END_SLOTS:
            flush_ends(log_odds, n, cells, counts, used, c_occ)
            used = 0
        slot = used
        used += 1
    for u in range(END_SLOTS):
        if u == slot:
            if found:
                counts[u] = counts[u] + k
            else:
                cells[u] = c
                counts[u] = k
    return cells, counts, used


@wp.struct
class BlockRay:
    """Pixel block k = a rays_res + b of the ``RayBlocks`` split: its traversed ray's pixel (``row``, ``col``), that
    pixel's image-plane coordinates (``camera.cam_ray``'s (a, b): ``right``, ``up``) and the block's ``pixels``. The
    walks look these up rather than divide for them (docs/performance.md, rows 31, 34)."""

    row: int
    col: int
    right: float
    up: float
    pixels: int


def block_rays(h: int, w: int, rays_res: int, device) -> wp.array:
    """[rays_res^2] ``BlockRay``s of an h x w image split as ``block_rows_cols`` splits it, the coordinates in the
    float32 steps of ``camera.cam_ray`` (the same bits)."""
    k = np.arange(rays_res)
    rows, cols = ((2 * k + 1) * h) // (2 * rays_res), ((2 * k + 1) * w) // (2 * rays_res)
    up = np.float32(1.0) - (rows.astype(np.float32) + np.float32(0.5)) / np.float32(h) * np.float32(2.0)
    right = (cols.astype(np.float32) + np.float32(0.5)) / np.float32(w) * np.float32(2.0) - np.float32(1.0)
    edges = np.arange(rays_res + 1)
    heights, widths = np.diff(edges * h // rays_res), np.diff(edges * w // rays_res)
    host = np.zeros((rays_res, rays_res), dtype=BlockRay.numpy_dtype())
    host["row"], host["up"] = rows[:, None], up[:, None]
    host["col"], host["right"] = cols[None, :], right[None, :]
    host["pixels"] = heights[:, None] * widths[None, :]
    out = wp.empty(rays_res * rays_res, dtype=BlockRay, device=device)
    out.assign(host.reshape(-1))
    return out


@wp.struct
class RayBlocks:
    """How the integration splits the depth image: ``rays_res`` x ``rays_res`` pixel blocks (single pixels when
    rays_res == H), one traversed ray each. A depth >= ``far`` is a miss; with ``integrate_misses`` a miss adds
    c_free until it leaves the grid; with ``weight_free`` (blocks only) the traversed ray's c_free counts once per
    pixel of its block."""

    rays_res: int
    far: float
    integrate_misses: int
    weight_free: int
    rays: wp.array(dtype=BlockRay)  # [rays_res^2]: the blocks' rays (``block_rays``)


@wp.func
def block_hits(cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32), n: int, r0: int, r1: int,
               q0: int, q1: int, far: float, add_occ: bool, grid: Grid, log_odds: wp.array2d(dtype=wp.int32),
               scan: ScanMarks, seen: SurfaceMarks):
    """Every hit pixel of the block rows [r0, r1) x cols [q0, q1) of env n: its end cell is marked scanned (a cell
    repeated by the previous hit is skipped) and, with ``add_occ``, gets c_occ: counted per run of equal cells and
    summed per distinct cell in END_SLOTS registers, then added with one atomic per cell (the same integer sums as
    one atomic per pixel); its fine surface voxel is marked seen (``seen.mark``)."""
    h = depth.shape[1]
    w = depth.shape[2]
    o_s = cams[n, 4]
    c_occ = grid.c_occ
    cells = vec_slots()
    counts = vec_slots()
    used = int(0)
    cur = int(-1)  # the run of equal end cells in progress (pixels in row order), then into the slots
    cnt = int(0)
    prev_k = int(-1)
    for ii in range(r0, r1):
        for jj in range(q0, q1):
            zz = depth[n, ii, jj]
            if zz < far:
                c = end_cell(cams, n, ii, jj, h, w, zz, grid)
                if c != cur:
                    if add_occ and cur >= 0:
                        cells, counts, used = add_end(log_odds, n, cells, counts, used, cur, cnt, c_occ)
                    if c >= 0:
                        mark_scanned(scan, n, c)
                    cur = c
                    cnt = 0
                cnt += 1
                if seen.mark != 0:
                    prev_k = mark_seen(seen, n, o_s + zz * cam_ray(cams, n, 4, ii, jj, h, w), prev_k)
    if add_occ:
        if cur >= 0:
            cells, counts, used = add_end(log_odds, n, cells, counts, used, cur, cnt, c_occ)
        flush_ends(log_odds, n, cells, counts, used, c_occ)


@wp.func
def block_rows_cols(h: int, w: int, rays_res: int, a: int, b: int):
    """Pixel rows [r0, r1) and cols [q0, q1) of block (a, b) of an h x w image split into rays_res^2 blocks."""
    return (a * h) // rays_res, ((a + 1) * h) // rays_res, (b * w) // rays_res, ((b + 1) * w) // rays_res


@wp.func
def block_traversal(cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32), blocks: RayBlocks,
                    grid: Grid, n: int, k: int):
    """The traversal of block k's centre ray of env n (not alive when there is nothing to carve) and the (c_free,
    c_end) it adds (``integrate_walks``)."""
    none = Dda()
    none.alive = 0
    c_end = grid.c_occ
    cf = grid.c_free
    ray = blocks.rays[k]
    if blocks.rays_res < depth.shape[1]:
        c_end = 0
        if blocks.weight_free != 0:
            cf = grid.c_free * ray.pixels
    z = depth[n, ray.row, ray.col]
    is_hit = int(0)
    if z < blocks.far:
        is_hit = 1
    elif blocks.integrate_misses == 0:
        return none, cf, c_end
    return dda_begin(cams[n, 0], ray_through(cams, n, 0, ray.right, ray.up), z, is_hit, grid), cf, c_end


@wp.func
def env_block(t: int, blocks: RayBlocks):
    """(env, block) of thread t of a walk launch over N x rays_res^2 threads: one 32-bit division, where a 3D
    launch's thread index costs three 64-bit ones (docs/performance.md, row 34)."""
    per_env = blocks.rays_res * blocks.rays_res
    n = t // per_env
    return n, t - n * per_env


@wp.func
def walk_block(cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32), blocks: RayBlocks, grid: Grid,
               n: int, k: int, log_odds: wp.array2d(dtype=wp.int32)):
    """Block k of env n: its centre ray walked through the grid with what it adds (``block_traversal``)."""
    s, cf, c_end = block_traversal(cams, depth, blocks, grid, n, k)
    if s.alive != 0:  # c_end is the walks' one positive add (every pixel; 0 with blocks): ``walk``'s floor rule
        walk(s, grid.res, n, cf, c_end, wp.where(c_end <= 0, grid.l_min, NO_FLOOR), log_odds)


@wp.kernel
def integrate_hits(
    active: wp.array(dtype=wp.int32),
    cams: wp.array2d(dtype=wp.vec3),
    depth: wp.array3d(dtype=wp.float32),
    blocks: RayBlocks,
    grid: Grid,
    log_odds: wp.array2d(dtype=wp.int32),
    scan: ScanMarks,
    seen: SurfaceMarks,
):
    """The integration's first kernel, one thread per (env, a, b) of the ``blocks`` split of the depth image: every
    hit pixel of the block marks its scanned cell and its seen fine voxel and, with blocks (rays_res < H), adds
    c_occ to its end cell (``block_hits``). log_odds is the grid viewed as [N, R^3] (linear cell i + R (j + R k))."""
    n, a, b = wp.tid()
    if active[n] == 0:
        return
    h = depth.shape[1]
    r0, r1, q0, q1 = block_rows_cols(h, depth.shape[2], blocks.rays_res, a, b)
    block_hits(cams, depth, n, r0, r1, q0, q1, blocks.far, blocks.rays_res < h, grid, log_odds, scan, seen)


@wp.kernel
def integrate_walks(
    active: wp.array(dtype=wp.int32),
    cams: wp.array2d(dtype=wp.vec3),
    depth: wp.array3d(dtype=wp.float32),
    blocks: RayBlocks,
    grid: Grid,
    log_odds: wp.array2d(dtype=wp.int32),
):
    """The second kernel, after ``integrate_hits``, dim N x rays_res^2 (``env_block``): each block's centre ray
    walked from the camera (``block_traversal``, ``walk``), adding c_free (times the block's pixel count with
    ``weight_free``) to the cells before its end; every pixel (rays_res == H): c_free before the end cell and c_occ
    to it. Two kernels rather than one: a walk's thread then holds no end-cell slots, and more of them run at once
    (docs/performance.md, row 13)."""
    n, k = env_block(wp.tid(), blocks)
    if active[n] != 0:
        walk_block(cams, depth, blocks, grid, n, k, log_odds)


@wp.kernel
def trace(
    origins: wp.array(dtype=wp.vec3),
    dirs: wp.array(dtype=wp.vec3),
    t_end: wp.array(dtype=wp.float32),
    is_hit: wp.array(dtype=wp.int32),
    grid: Grid,
    cells: wp.array2d(dtype=wp.int32),
    is_end: wp.array2d(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
):
    """The cell list (linear i + R (j + R k)) the DDA visits for each segment o + t d, t in [0, t_end], and which
    of them is the end cell. cells / is_end are [M, max_cells], is_end zero on entry; for inspection and tests.
    It steps with ``walk``'s own ``walk_next``, recording cells instead of adding to a grid; the log-odds test
    replays these lists in numpy against the integrated grid."""
    r = wp.tid()
    res = grid.res
    s = dda_begin(origins[r], dirs[r], t_end[r], is_hit[r], grid)
    w = walk_start(s, res)
    m = int(0)
    while w.state == WALKING and m < cells.shape[1] - 1:
        passed = w.lin
        w = walk_next(w, s)
        if w.state != AT_LAST:
            cells[r, m] = passed
            m += 1
    if w.state != LEFT:  # the walk stopped at t_last (or inside the grid): lin is the last cell
        cells[r, m] = w.lin
        if s.has_end != 0:
            is_end[r, m] = 1
        m += 1
    count[r] = m


@wp.kernel
def clear_grid(active: wp.array(dtype=wp.int32), log_odds: wp.array2d(dtype=wp.int32)):
    """Zero the log-odds of masked envs; the grid viewed as [N, R^3]."""
    n, m = wp.tid()
    if active[n] != 0:
        log_odds[n, m] = 0
