"""The world occupancy grid every env maps into: its geometry and its integer log-odds rule, as one struct."""

import math

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.struct
class Grid:
    """R^3 cells from ``lo`` (metres), ``cell`` metres a side per axis; linear cell i + R (j + R k).

    Log-odds (int32 units): a ray adds ``c_free`` to every cell before its end cell and ``c_occ`` to the end cell;
    values are clamped to [``l_min``, ``l_max``]; a cell is occupied when L > ``l_occ``."""

    lo: wp.vec3
    cell: wp.vec3
    inv_cell: wp.vec3  # per axis ``exact_reciprocal(cell)``: 0 unless the cell is a power of two (``divide``)
    res: int
    c_free: int
    c_occ: int
    l_min: int
    l_max: int
    l_occ: int


def exact_reciprocal(d: float) -> float:
    """1 / d if d (as float32) is a power of two, so that x * (1 / d) has the bits of x / d for every float32 x;
    else 0, which makes ``divide`` divide."""
    d32 = float(np.float32(d))
    return 1.0 / d32 if d32 > 0.0 and math.frexp(d32)[0] == 0.5 and np.isfinite(np.float32(1.0 / d32)) else 0.0


@wp.func
def divide(x: float, d: float, inv: float):
    """x / d, as x * inv when inv != 0 (``exact_reciprocal``: the same bits): a float32 division is about ten
    instructions and a slow-path check, and the default grid's cells (1 m, 0.5 m) and fine voxels (0.25 m) are
    powers of two (docs/performance.md, row 33)."""
    if inv != 0.0:
        return x * inv
    return x / d


@wp.func
def grid_coords(grid: Grid, p: wp.vec3):
    """World point -> continuous grid coordinates (cell units from ``lo``)."""
    q = p - grid.lo
    return wp.vec3(divide(q[0], grid.cell[0], grid.inv_cell[0]), divide(q[1], grid.cell[1], grid.inv_cell[1]),
                   divide(q[2], grid.cell[2], grid.inv_cell[2]))
