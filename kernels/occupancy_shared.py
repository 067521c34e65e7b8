"""The log-odds integration of ``occupancy.integrate`` with the free-space sums in shared memory (CUDA).

One thread block per env: its threads take the env's ``RayBlocks`` in turn, mark the hits as ``integrate`` does,
and walk the rays adding c_free into a shared-memory copy of the env's grid (``wp.tile_scatter_add``), which is
added to the global grid once at the end. This replaces ~R global atomics per ray, crowded on the cells near the
camera that every ray of the view passes, with shared-memory ones. The integer sums are those of ``integrate``.
The scatter is a block-wide operation, so every thread runs the walk's full bound of 3 R + 3 steps (a thread whose
walk is over adds nothing). The grid must fit a block's shared memory: ``fits_shared``.
"""

import warp as wp

from .coverage import ScanMarks, SurfaceMarks
from .grid import Grid
from .occupancy import Dda, RayBlocks, block_ray, last_cell_value, walk_next, walk_start

wp.set_module_options({"enable_backward": False})

SHARED_BYTES = 48 * 1024  # shared memory a block may use without an opt-in on every CUDA GPU
BLOCK_THREADS = 256
_KERNELS = {}


def fits_shared(grid_res: int) -> bool:
    """Whether an env's int32 grid of grid_res^3 cells fits one block's shared memory."""
    return 4 * grid_res**3 <= SHARED_BYTES


def integrate_shared_kernel(cells: int):
    """The kernel for grids of ``cells`` cells (the shared tile's size is a compile-time constant), built once."""
    if cells not in _KERNELS:
        _KERNELS[cells] = _build(cells)
    return _KERNELS[cells]


def _build(cells: int):
    @wp.kernel(module="unique")
    def integrate_shared(
        active: wp.array(dtype=wp.int32),
        cams: wp.array2d(dtype=wp.vec3),
        depth: wp.array3d(dtype=wp.float32),
        blocks: RayBlocks,
        grid: Grid,
        log_odds: wp.array2d(dtype=wp.int32),
        scan: ScanMarks,
        seen: SurfaceMarks,
    ):
        """Launched with ``wp.launch_tiled(dim=N)``: thread ``lane`` of env n's block takes the ray blocks lane,
        lane + block_dim, ... Arguments as ``occupancy.integrate``."""
        n, lane = wp.tid()
        if active[n] == 0:
            return
        sums = wp.tile_zeros(shape=cells, dtype=wp.int32, storage="shared")
        res = grid.res
        rr = blocks.rays_res
        rays = rr * rr
        for first in range(0, rays, wp.block_dim()):
            q = first + lane
            s = Dda()
            s.alive = 0
            cf = int(0)
            c_end = int(0)
            if q < rays:
                s, cf, c_end = block_ray(cams, depth, blocks, grid, n, q // rr, q % rr, log_odds, scan, seen)
            w = walk_start(s, res)
            for _it in range(3 * res + 3):
                w, passed = walk_next(w, s)
                wp.tile_scatter_add(sums, wp.max(passed, 0), cf, passed >= 0)
            v = last_cell_value(w, s, cf, c_end)
            wp.tile_scatter_add(sums, wp.max(w.lin, 0), v, v != 0)
        row = log_odds[n]
        wp.tile_store(row, wp.tile_load(row, shape=cells) + sums)

    return integrate_shared
