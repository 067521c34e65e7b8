"""Volumetric information gain of candidate views on the current log-odds grid (Isler et al., ICRA 2016; Delmerico
et al., Autonomous Robots 2018), for the ``info_gain`` planner.

One thread per (candidate, ray): the ray f + a r' + b u' of a sparse set of image-plane points (the camera frame of
``camera.place_cameras``) is marched through the grid with the occupancy DDA (``occupancy.dda_begin``, the cells in
``walk``'s order) from the candidate's position to the grid exit, reading the log-odds (never the ground truth), and
its gain is added to the candidate's. Cell classes as the simulator's: unknown L = 0, occupied L > 0, free L < 0;
p = sigmoid(L * logodds_unit).

Gains (``kind``):
- ``GAIN_UNOBSERVED`` (0): unknown cells the ray passes before its first occupied cell.
- ``GAIN_REAR_SIDE`` (1): 1 if the ray's first occupied cell lies right behind an unknown cell.
- ``GAIN_OCCLUSION_AWARE`` (2): sum over the cells of P_vis H(p), P_vis the product of (1 - p) over the cells
  before it and H the binary entropy (nats); a ray leaving the grid adds P_vis H(0.5) (the prior's entropy for the
  unmapped space beyond). Marching stops once P_vis < ``VIS_MIN``.
"""

import warp as wp

from .camera import camera_forward
from .grid import Grid
from .occupancy import dda_begin

wp.set_module_options({"enable_backward": False})

GAIN_UNOBSERVED = 0
GAIN_REAR_SIDE = 1
GAIN_OCCLUSION_AWARE = 2
VIS_MIN = 1.0e-4
FAR = 1.0e6  # the ray's length: it runs to the grid exit


@wp.func
def entropy(p: float):
    """Binary entropy in nats; 0 at p = 0 or 1."""
    h = float(0.0)
    if p > 0.0 and p < 1.0:
        h = -p * wp.log(p) - (1.0 - p) * wp.log(1.0 - p)
    return h


@wp.func
def cell_gain(kind: int, lo: int, unit: float, prev_unknown: int, vis: float):
    """(gain of the cell, visibility after it, 1 if the ray stops here) for a cell of log-odds ``lo``."""
    g = float(0.0)
    stop = int(0)
    if kind == GAIN_OCCLUSION_AWARE:
        p = 1.0 / (1.0 + wp.exp(-float(lo) * unit))
        g = vis * entropy(p)
        vis = vis * (1.0 - p)
        if vis < VIS_MIN:
            stop = 1
    elif lo > 0:
        stop = 1
        if kind == GAIN_REAR_SIDE and prev_unknown != 0:
            g = 1.0
    elif lo == 0 and kind == GAIN_UNOBSERVED:
        g = 1.0
    return g, vis, stop


@wp.kernel
def view_gain(
    log_odds: wp.array2d(dtype=wp.int32),  # [N, R^3], linear cell i + R (j + R k)
    cand_env: wp.array(dtype=wp.int32),  # [M] env of each candidate
    cand_pose: wp.array2d(dtype=wp.float32),  # [M, 5] world x, y, z (m), pitch, yaw (rad)
    ray_ab: wp.array(dtype=wp.vec2),  # [P] image-plane offsets (a, b) in [-1, 1]^2 (times r' and u')
    tan_half: float,  # tan of half the vertical FOV
    aspect: float,  # width / height
    grid: Grid,
    unit: float,  # nats per log-odds unit
    kind: int,  # GAIN_*
    gain: wp.array(dtype=wp.float32),  # [M], zero on entry: the sum over the candidate's rays
):
    m, q = wp.tid()
    res = grid.res
    n = cand_env[m]
    o = wp.vec3(cand_pose[m, 0], cand_pose[m, 1], cand_pose[m, 2])
    yaw = cand_pose[m, 4]
    f = camera_forward(cand_pose[m, 3], yaw)
    r = wp.vec3(wp.sin(yaw), -wp.cos(yaw), 0.0)
    u = wp.cross(r, f)
    ab = ray_ab[q]
    d = f + (ab[0] * tan_half * aspect) * r + (ab[1] * tan_half) * u
    s = dda_begin(o, d, FAR, 0, grid)
    if s.alive == 0:
        if kind == GAIN_OCCLUSION_AWARE:
            wp.atomic_add(gain, m, entropy(0.5))
        return
    tx = s.t_max[0]
    ty = s.t_max[1]
    tz = s.t_max[2]
    cell = s.cell
    total = float(0.0)
    vis = float(1.0)
    prev_unknown = int(0)
    left = int(0)  # 1 once the ray has left the grid
    for _it in range(3 * res + 3):
        lo = log_odds[n, cell[0] + res * (cell[1] + res * cell[2])]
        g, vis, stop = cell_gain(kind, lo, unit, prev_unknown, vis)
        total += g
        if stop != 0:
            break
        prev_unknown = wp.where(lo == 0, 1, 0)
        # step along the axis of the nearest boundary (ties: x, then y), as ``walk``
        a = int(2)
        if tx <= ty and tx <= tz:
            a = 0
        elif ty <= tz:
            a = 1
        if a == 0:
            tx += s.t_delta[0]
        elif a == 1:
            ty += s.t_delta[1]
        else:
            tz += s.t_delta[2]
        cell[a] = cell[a] + s.step[a]
        if cell[a] < 0 or cell[a] >= res:
            left = 1
            break
    if left != 0 and kind == GAIN_OCCLUSION_AWARE:
        total += vis * entropy(0.5)
    wp.atomic_add(gain, m, total)
