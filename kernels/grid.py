"""The world occupancy grid every env maps into: its geometry and its integer log-odds rule, as one struct."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.struct
class Grid:
    """R^3 cells from ``lo`` (metres), ``cell`` metres a side per axis; linear cell i + R (j + R k).

    Log-odds (int32 units): a ray adds ``c_free`` to every cell before its end cell and ``c_occ`` to the end cell;
    values are clamped to [``l_min``, ``l_max``]; a cell is occupied when L > ``l_occ``."""

    lo: wp.vec3
    cell: wp.vec3
    res: int
    c_free: int
    c_occ: int
    l_min: int
    l_max: int
    l_occ: int


@wp.func
def grid_coords(grid: Grid, p: wp.vec3):
    """World point -> continuous grid coordinates (cell units from ``lo``)."""
    return wp.cw_div(p - grid.lo, grid.cell)
