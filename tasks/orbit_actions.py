"""The "orbit" action frame: each action is a move around the scene, relative to the camera's current azimuth.

``actions.mode = "orbit"`` (``ActionsCfg``) reads the five actions in [-1, 1] as
    a_0  the azimuth step about the scene's footprint centre, times ``orbit_step`` radians (+ is counter-clockwise);
    a_1  the horizontal distance from that centre: the scene's footprint radius plus a gap linear in ``orbit_gap``
         metres;
    a_2  the height, linear from ``orbit_height[0]`` times the scene's height to ``orbit_height[1]`` times the larger of
         its height and footprint radius (over a hall wider than it is tall the camera can still rise to look down
         on the roof);
    a_3  the pitch offset from looking at the aim point, times ``aim_span[0]`` (then clamped to ``pitch_range``);
    a_4  the yaw offset from looking at the aim point, times ``aim_span[1]`` (wrapped onto the yaw range).
The aim point is the footprint centre at ``aim_height`` times the scene's height; the footprint radius is the largest
horizontal distance of a vertex from that centre; both follow the env's scale. The position is clamped into the action
box. A move that leaves from above the building (within ``orbit_clearance`` of its footprint cylinder and at least
that much higher than the scene), or that the box clamps onto the footprint (a building whose circle the box cannot
hold), is raised where needed so that its straight path keeps that clearance over the cylinder: from the top-down
first view the camera cannot ask for a move through a tall building's roof, which the simulator would reject again and
again (the same observation asks for the same move). Action 0 keeps the azimuth and looks at the building, a constant
action flies an orbit, and distance and height scale with the building, which is why a policy learns this frame with
far fewer samples than GenNBV's absolute box (the CPU quickstart's frame).

With ``sim.move_waypoints`` > 0 a move flies through ``orbit_waypoints``: around the building by its azimuth step,
so that a wide ``orbit_step`` does not cut across the footprint.

Unlike the box frame, the mapping depends on the current pose: ``orbit_poses`` and its inverse ``orbit_actions``
(exact for poses it can reach) take it as an argument. Pure torch, batched over envs.
"""

from __future__ import annotations

import math

import torch


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    """Angles wrapped onto [-pi, pi)."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def _aim(pos: torch.Tensor, aim: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(pitch, yaw) [N] of the optical axis from ``pos`` [N, 3] at ``aim`` [N, 3]."""
    d = aim - pos
    return torch.atan2(d[:, 2], torch.linalg.norm(d[:, :2], dim=-1)), torch.atan2(d[:, 1], d[:, 0])


def azimuth_about(pos: torch.Tensor, aim: torch.Tensor) -> torch.Tensor:
    """[N]: the azimuth of each position [N, >= 2] about its aim point [N, >= 2], radians."""
    return torch.atan2(pos[:, 1] - aim[:, 1], pos[:, 0] - aim[:, 0])


def orbit_poses(actions: torch.Tensor, current: torch.Tensor, aim: torch.Tensor, size: torch.Tensor, lo: torch.Tensor,
                hi: torch.Tensor, cfg) -> torch.Tensor:
    """Actions [N, 5] in [-1, 1] -> poses [N, 5] (x, y, z, pitch, yaw), given the current poses [N, 5], the aim points
    [N, 3], the scenes' (footprint radius, height) [N, 2] and the action box ``lo`` / ``hi`` [5] (positions, pitch and
    yaw ranges); ``cfg`` is the ``ActionsCfg``."""
    u = (actions + 1.0) * 0.5
    (g_lo, g_hi), (h_lo, h_hi) = _ranges(cfg)
    azimuth = azimuth_about(current, aim) + actions[:, 0] * float(cfg.orbit_step)
    distance = size[:, 0] + g_lo + u[:, 1] * (g_hi - g_lo)
    x = (aim[:, 0] + distance * torch.cos(azimuth)).clamp(lo[0], hi[0])
    y = (aim[:, 1] + distance * torch.sin(azimuth)).clamp(lo[1], hi[1])
    z_lo, z_hi = _height_range(size, h_lo, h_hi)
    z = z_lo + u[:, 2] * (z_hi - z_lo)
    z = torch.maximum(z, _roof_clearing_height(current, x, y, aim, size, float(cfg.orbit_clearance)))
    pos = torch.stack([x, y, z.clamp(lo[2], hi[2])], dim=-1)
    pitch0, yaw0 = _aim(pos, aim)
    pitch = torch.clamp(pitch0 + actions[:, 3] * float(cfg.aim_span[0]), lo[3], hi[3])
    yaw = lo[4] + torch.remainder(yaw0 + actions[:, 4] * float(cfg.aim_span[1]) - lo[4], 2 * math.pi)
    return torch.cat([pos, pitch[:, None], yaw[:, None]], dim=-1)


def orbit_waypoints(current: torch.Tensor, target: torch.Tensor, aim: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor,
                    count: int) -> torch.Tensor:
    """[N, count, 3] points the move from ``current`` to ``target`` [N, 5] flies through: around the aim points [N, 3]
    by the move's azimuth step, its horizontal distance and height linear in the fraction k / (count + 1), clamped
    into the action box ``lo`` / ``hi``. A wide step then circles the building instead of cutting across its footprint
    (the straight chord of a 90° step passes 0.71 x its distance from the centre)."""
    f = torch.arange(1, count + 1, dtype=target.dtype, device=target.device)[None, :] / (count + 1)
    az0 = azimuth_about(current, aim)
    azimuth = az0[:, None] + f * _wrap(azimuth_about(target, aim) - az0)[:, None]
    d0 = torch.linalg.norm(current[:, :2] - aim[:, :2], dim=-1)[:, None]
    distance = d0 + f * (torch.linalg.norm(target[:, :2] - aim[:, :2], dim=-1)[:, None] - d0)
    z = current[:, 2:3] + f * (target[:, 2:3] - current[:, 2:3])
    points = torch.stack([aim[:, 0:1] + distance * torch.cos(azimuth), aim[:, 1:2] + distance * torch.sin(azimuth), z],
                         dim=-1)
    return torch.maximum(torch.minimum(points, hi[:3]), lo[:3])


def orbit_actions(poses: torch.Tensor, current: torch.Tensor, aim: torch.Tensor, size: torch.Tensor, lo: torch.Tensor,
                  hi: torch.Tensor, cfg) -> torch.Tensor:
    """The inverse of :func:`orbit_poses`: the actions [N, 5] in [-1, 1] that move from ``current`` to ``poses``
    [N, 5] (clamped where a pose is out of the frame's reach: a larger azimuth step, distance, height or aim
    offset)."""
    (g_lo, g_hi), (h_lo, h_hi) = _ranges(cfg)
    step = _wrap(azimuth_about(poses, aim) - azimuth_about(current, aim)) / float(cfg.orbit_step)
    gap = torch.linalg.norm(poses[:, :2] - aim[:, :2], dim=-1) - size[:, 0]
    pitch0, yaw0 = _aim(poses[:, :3], aim)
    z_lo, z_hi = _height_range(size, h_lo, h_hi)
    a = torch.stack([step,
                     (gap - g_lo) / (g_hi - g_lo) * 2.0 - 1.0,
                     (poses[:, 2] - z_lo) / (z_hi - z_lo) * 2.0 - 1.0,
                     (poses[:, 3] - pitch0) / float(cfg.aim_span[0]),
                     _wrap(poses[:, 4] - yaw0) / float(cfg.aim_span[1])], dim=-1)
    return a.clamp(-1.0, 1.0)


def _roof_clearing_height(current: torch.Tensor, x: torch.Tensor, y: torch.Tensor, aim: torch.Tensor,
                          size: torch.Tensor, clearance: float) -> torch.Tensor:
    """The lowest target height [N] for the straight move from ``current`` [N, 5] to (x, y) that keeps ``clearance``
    over the scene's height while within ``clearance`` of its footprint cylinder (radius ``size[:, 0]`` about
    ``aim``), for the two moves that cross it: one leaving from above the building, and one that ends over the
    footprint (a circle the action box cannot hold, clamped into it); -inf for every other move (no constraint)."""
    h0 = current[:, :2] - aim[:, :2]
    h1 = torch.stack([x, y], dim=-1) - aim[:, :2]
    dh = h1 - h0
    a, b = (dh * dh).sum(-1), (h0 * dh).sum(-1)
    c = (h0 * h0).sum(-1) - (size[:, 0] + clearance) ** 2
    root = torch.sqrt((b * b - a * c).clamp(min=0.0))
    moving = a > 1e-12
    # the fractions of the move at which it enters and leaves the cylinder (a vertical move stays where it is)
    enter = torch.where(moving, (-b - root) / a.clamp(min=1e-12), torch.zeros_like(a)).clamp(1e-6, 1.0)
    leave = torch.where(moving, (-b + root) / a.clamp(min=1e-12), torch.ones_like(a)).clamp(1e-6, 1.0)
    top, z0 = size[:, 1] + clearance, current[:, 2]
    from_roof = (c < 0.0) & (z0 >= top)
    onto_roof = (c >= 0.0) & ((h1 * h1).sum(-1) < size[:, 0] ** 2)
    need = torch.where(from_roof, z0 - (z0 - top) / leave, torch.maximum(z0 + (top - z0) / enter, top))
    return torch.where(from_roof | onto_roof, need, torch.full_like(need, -math.inf))


def _height_range(size: torch.Tensor, h_lo: float, h_hi: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The heights [N] that actions -1 and +1 of a_2 ask for: ``h_lo`` x the scene's height and ``h_hi`` x the larger
    of its height and footprint radius (``size`` [N, 2]: radius, height)."""
    return size[:, 1] * h_lo, torch.maximum(size[:, 1], size[:, 0]) * h_hi


def _ranges(cfg) -> tuple[tuple[float, float], tuple[float, float]]:
    return tuple(float(v) for v in cfg.orbit_gap), tuple(float(v) for v in cfg.orbit_height)


def check_orbit_cfg(cfg) -> None:
    """One-line errors for an unusable orbit frame (``ActionsCfg``)."""
    (g_lo, g_hi), (h_lo, h_hi) = _ranges(cfg)
    if not g_lo < g_hi:
        raise ValueError(f"actions.orbit_gap must be (lo, hi) metres with lo < hi, got {cfg.orbit_gap}")
    if not 0.0 <= h_lo < h_hi:
        raise ValueError(f"actions.orbit_height must be (lo, hi) with 0 <= lo < hi, got {cfg.orbit_height}")
    if not 0.0 < float(cfg.orbit_step) <= math.pi:
        raise ValueError(f"actions.orbit_step must be in (0, pi] radians, got {cfg.orbit_step}")
    if float(cfg.orbit_clearance) < 0.0:
        raise ValueError(f"actions.orbit_clearance must be >= 0 metres, got {cfg.orbit_clearance}")
    if len(cfg.aim_span) != 2 or min(float(v) for v in cfg.aim_span) <= 0.0:
        raise ValueError(f"actions.aim_span must be two angles > 0 radians (pitch, yaw), got {cfg.aim_span}")
    if cfg.discrete:
        raise ValueError("actions.discrete works with actions.mode='box' only")
    yaw_lo, yaw_hi = (float(v) for v in cfg.yaw_range)
    if abs(yaw_hi - yaw_lo - 2 * math.pi) > 1e-6:  # the orbit frame aims the camera and wraps its yaw
        raise ValueError(f"actions.yaw_range {tuple(cfg.yaw_range)}: the orbit frame turns the yaw all the way round "
                         "(a span of 2 pi); a narrower range works with actions.mode='box' only")
