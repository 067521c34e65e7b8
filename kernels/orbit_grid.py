"""The occupancy grid resampled in the orbit frame of each env's current view.

The orbit frame has its origin at the env's aim point (the scene's footprint centre; heights as in the world grid)
and its +u axis towards the camera: cell (i, j, k) of the resampled grid lies at u = (i + 1/2 - R/2) cell_x,
v = (j + 1/2 - R/2) cell_y from the aim point and at the world grid's height k. A policy whose actions are moves
about the aim point then sees the map in the frame its moves are made in: what lies left of the camera lies at
-v, whatever the azimuth. The probability is interpolated bilinearly over the world cells of the same height; the
cell states (unknown / free / occupied) are the nearest world cell's. Beyond the world grid the probability is 0
and no state is set (the three channels are 0).
"""

import warp as wp

from .grid import Grid, grid_coords

wp.set_module_options({"enable_backward": False})


@wp.struct
class GridView:
    """The world grid as the resampling reads it: geometry and occupied level, log-odds [N, R^3] (linear cell
    i + R (j + R k)), the probability of each log-odds value (index L - l_min) and the camera poses [N, 5]."""

    grid: Grid
    log_odds: wp.array2d(dtype=wp.int32)
    prob_lut: wp.array(dtype=wp.float32)
    poses: wp.array2d(dtype=wp.float32)


@wp.func
def cell_prob(view: GridView, n: int, i: int, j: int, k: int):
    """The occupancy probability of world cell (i, j, k) of env n; 0 beyond the grid."""
    r = view.grid.res
    if i < 0 or j < 0 or i >= r or j >= r:
        return 0.0
    return view.prob_lut[view.log_odds[n, i + r * (j + r * k)] - view.grid.l_min]


@wp.func
def world_coords(view: GridView, n: int, centre: wp.vec3, i: int, j: int):
    """Continuous world grid coordinates (x, y; cell units, centres at integers) of orbit-frame cell (i, j)."""
    g = view.grid
    half = 0.5 * float(g.res)
    u = (float(i) + 0.5 - half) * g.cell[0]
    v = (float(j) + 0.5 - half) * g.cell[1]
    azimuth = wp.atan2(view.poses[n, 1] - centre[1], view.poses[n, 0] - centre[0])
    c = wp.cos(azimuth)
    s = wp.sin(azimuth)
    q = grid_coords(g, wp.vec3(centre[0] + c * u - s * v, centre[1] + s * u + c * v, g.lo[2]))
    return wp.vec2(q[0] - 0.5, q[1] - 0.5)


@wp.kernel
def grid_in_orbit_frame(view: GridView, centres: wp.array(dtype=wp.vec3), state_channel: int,
                        out: wp.array3d(dtype=wp.float32)):
    """out [N, C, R^3]: channel 0 the probability; with ``state_channel`` > 0 the one-hot cell state in channels
    ``state_channel`` .. + 2 (unknown, free, occupied). Launched over (N, R^3)."""
    n, q = wp.tid()
    r = view.grid.res
    i = q % r
    j = (q // r) % r
    k = q // (r * r)
    g = world_coords(view, n, centres[n], i, j)
    x0 = int(wp.floor(g[0]))
    y0 = int(wp.floor(g[1]))
    fx = g[0] - float(x0)
    fy = g[1] - float(y0)
    p = ((1.0 - fx) * (1.0 - fy) * cell_prob(view, n, x0, y0, k) + fx * (1.0 - fy) * cell_prob(view, n, x0 + 1, y0, k)
         + (1.0 - fx) * fy * cell_prob(view, n, x0, y0 + 1, k) + fx * fy * cell_prob(view, n, x0 + 1, y0 + 1, k))
    out[n, 0, q] = p
    if state_channel > 0:
        xn = int(wp.floor(g[0] + 0.5))
        yn = int(wp.floor(g[1] + 0.5))
        unknown = float(0.0)
        free = float(0.0)
        occupied = float(0.0)
        if xn >= 0 and yn >= 0 and xn < r and yn < r:
            lo = view.log_odds[n, xn + r * (yn + r * k)]
            if lo == 0:
                unknown = 1.0
            elif lo > view.grid.l_occ:
                occupied = 1.0
            else:
                free = 1.0
        out[n, state_channel, q] = unknown
        out[n, state_channel + 1, q] = free
        out[n, state_channel + 2, q] = occupied
