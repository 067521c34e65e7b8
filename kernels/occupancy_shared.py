"""``integrate_walks`` with each env's free-space sums in shared memory (issue 19; a bench part, not in the step).

One thread block per env: its lanes walk the env's block-centre rays (lane, lane + block_dim, ...) with ``walk``'s
own helpers (``block_traversal``, ``walk_start``, ``walk_next``, ``last_cell_value``), adding every value into a
shared tile of the R^3 int32 cells with ``wp.tile_scatter_add`` instead of a global atomic per cell, then add the
tile to log_odds[n] once: one plain read-modify-write per nonzero cell (the block owns env n; nothing else in the
kernel writes it). ``tile_scatter_add`` is cooperative (every lane calls it, with a barrier), so the walks run in
lockstep for the block's bound on any lane's adds (``lane_bound``), a lane going on to its next ray as soon as one
ends (a walk passes at most 3 R cells, so ``walk``'s 3 R + 3 cap never stops one early and none is needed here).
The integer sums are those of ``integrate_walks``; ``walk``'s floor rule is applied to the sums at the flush
(``flush_cell``), so the grid after ``update_cells`` is the step's, bit for bit. On the CPU a block runs as one lane
unless ``wp.config.enable_cpu_blocks`` (then block_dim fibers): the lane loops cover every ray either way.

The tile's shape is a compile-time constant: ``integrate_walks_shared(res)`` builds (and caches) a kernel per R.
docs/performance.md row 10 tried this with a fixed 3 R + 3 steps per walk (slower on an H200); the bound here is
the block's own.
"""

import warp as wp

from . import occupancy as occ
from .grid import Grid

SHARED_BLOCK_DIM = 256  # lanes per env block (``wp.launch_tiled``'s block_dim); the bench also times 1024


@wp.func
def walk_bound(s: occ.Dda, res: int):
    """At least the number of values ``walk`` adds for traversal s: per moving axis the boundaries before its
    t_last (one more for the rounding of the walk's running sums), at most the cells left to the grid's edge plus
    one; then the last cell. 0 when s is not alive."""
    if s.alive == 0:
        return 0
    w = occ.walk_start(s, res)
    m = int(1)
    for a in range(3):
        if s.step[a] != 0:
            k = wp.floor((s.t_last[a] - s.t_max[a]) / s.t_delta[a]) + 2.0
            m += int(wp.clamp(k, 0.0, float(w.left[a] + 1)))
    return m


@wp.func
def lane_bound(cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32), blocks: occ.RayBlocks,
               grid: Grid, n: int, lane: int, stride: int):
    """Upper bound on the adds of the lane's rays lane, lane + stride, ... of env n (ray r: block (r / rr, r % rr))."""
    rr = blocks.rays_res
    m = int(0)
    for r in range(lane, rr * rr, stride):
        s, cf, c_end = occ.block_traversal(cams, depth, blocks, grid, n, r // rr, r % rr)
        m += walk_bound(s, grid.res)
    return m


@wp.func
def ray_at(cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32), blocks: occ.RayBlocks, grid: Grid,
           n: int, r: int):
    """Ray r of env n (block (r / rr, r % rr)) at its first cell: (traversal, walk, c_free, c_end) as ``walk_block``
    starts it; the walk is LEFT when there is nothing to carve, or r is past the last ray."""
    rr = blocks.rays_res
    s, cf, c_end = occ.block_traversal(cams, depth, blocks, grid, n, r // rr, r % rr)
    return s, occ.walk_start(s, grid.res), cf, c_end


@wp.func
def flush_cell(log_odds: wp.array2d(dtype=wp.int32), n: int, m: int, v: int, l_min: int):
    """log_odds[n, m] += v (the tile's sum for cell m), skipped when v < 0 and the cell already holds <= l_min: it
    would end below l_min either way, which ``update_cells`` clamps to l_min (``walk``'s floor rule on the sum). A
    plain read-modify-write: only env n's block writes env n."""
    if v == 0:
        return
    old = log_odds[n, m]
    if v < 0 and old <= l_min:
        return
    log_odds[n, m] = old + v


_KERNELS = {}


def integrate_walks_shared(res: int, block_dim: int = SHARED_BLOCK_DIM) -> wp.Kernel:
    """The kernel for grid resolution ``res`` (R^3 int32 in shared memory: 32 KB at R = 20) and ``block_dim`` lanes
    (its CUDA launch bound), launched ``wp.launch_tiled(kernel, dim=[N], inputs=[active, cams, depth, blocks, grid,
    log_odds], block_dim=block_dim)`` after ``integrate_hits``, in place of ``integrate_walks`` (the same inputs)."""
    key = (res, block_dim)
    if key in _KERNELS:
        return _KERNELS[key]
    cells = res * res * res

    @wp.kernel(enable_backward=False, launch_bounds=block_dim, module="unique")
    def integrate_walks_shared_k(active: wp.array(dtype=wp.int32), cams: wp.array2d(dtype=wp.vec3),
                                 depth: wp.array3d(dtype=wp.float32), blocks: occ.RayBlocks, grid: Grid,
                                 log_odds: wp.array2d(dtype=wp.int32)):
        """Env n's walks summed in a shared tile (the module docstring), then added to log_odds[n] once."""
        n, lane = wp.tid()
        if active[n] == 0:
            return
        stride = wp.block_dim()
        acc = wp.tile_zeros(shape=cells, dtype=wp.int32, storage="shared")
        steps = wp.tile_max(wp.tile(lane_bound(cams, depth, blocks, grid, n, lane, stride)))[0]
        rays = blocks.rays_res * blocks.rays_res
        r = lane
        s, w, cf, c_end = ray_at(cams, depth, blocks, grid, n, r)
        for _it in range(steps):
            # the lane's next add as ``walk`` makes them: c_free on the next cell its walk passes; once the walk
            # stops, its last cell's value (none when 0) and on to the lane's next ray; cell -1 once all are done
            cell = int(-1)
            v = int(0)
            while cell < 0 and r < rays:
                if w.state == occ.WALKING:
                    w, passed = occ.walk_next(w, s)
                    cell = passed
                    v = cf
                else:
                    v = occ.last_cell_value(w, s, cf, c_end)
                    if v != 0:
                        cell = w.lin
                    r += stride
                    s, w, cf, c_end = ray_at(cams, depth, blocks, grid, n, r)
            wp.tile_scatter_add(acc, wp.max(cell, 0), v, cell >= 0)
        for m in range(lane, cells, stride):
            flush_cell(log_odds, n, m, acc[m], grid.l_min)

    _KERNELS[key] = integrate_walks_shared_k
    return integrate_walks_shared_k
