"""``orbit``: the circular missions drone pilots fly with common mapping apps.

Circles around each env's scene, centred on its footprint, at a fixed ``standoff`` (metres) beyond the collision
radius from the scene's bounding cylinder, on ``rings`` altitude rings from above the roof down to a third of the
height, the camera pitched at the centre of the bounding box, the view budget spread evenly over the rings (the
first rings take the remainder). Views are evenly spaced in azimuth and flown in one direction; a ring change
descends straight down to the next ring's first view.

Safety: the circle's radius R is chosen so that the chord between two views of a ring, at R cos(pi / k) from the
axis (k views a ring), keeps the clearance from the bounding cylinder, and the top ring lies the clearance above the
roof, so the first move from the top-down start stays above it. Where the pose box cannot hold that circle (counted
in ``unsafe``, one warning) the largest circle that fits is flown, and a view whose move would come within the
clearance of the mesh climbs at its azimuth, in steps of ``climb_step`` metres, to the first free height (none
free: the camera stays).
"""

from __future__ import annotations

import math
import warnings

import torch

from .baselines import check_option, look_at, pose_box, scene_centers
from .safe_views import DEFAULT_STANDOFF, clearance_query, first_free_pose, scene_extents


def orbit_layout(views: int, rings: int | None = None) -> list[int]:
    """Views per ring, top ring first: ``rings`` (default 3, fewer below 12 views) rings sharing ``views``."""
    if views < 1:
        raise ValueError(f"orbit: views must be >= 1, got {views}")
    rings = rings or max(1, min(3, views // 4))
    if rings < 1 or rings > views:
        raise ValueError(f"orbit: rings must be in [1, views={views}], got {rings}")
    return [views // rings + (1 if r < views % rings else 0) for r in range(rings)]


class OrbitPolicy:
    """``orbit`` (see the module docstring): ``views`` (default: the task's ``eval_views``), ``rings``, ``standoff``
    metres beyond the collision radius, ``climb_step`` metres for the fallback climb."""

    name = "orbit"

    def __init__(self, views: int | None = None, rings: int | None = None, standoff: float = DEFAULT_STANDOFF,
                 climb_step: float = 0.5):
        self.views = check_option(self.name, "views", views, low=1, strict=False, integer=True, allow_none=True)
        self.rings = check_option(self.name, "rings", rings, low=1, strict=False, integer=True, allow_none=True)
        self.standoff = check_option(self.name, "standoff", standoff, strict=False)
        self.climb_step = check_option(self.name, "climb_step", climb_step)
        self.unsafe = None

    def reset(self, env) -> None:
        views = int(self.views or env.cfg.env.eval_views or 0)
        if not views:
            raise ValueError("orbit needs the view budget: pass views= or use an eval task (eval_views)")
        sim = env.sim
        lo, hi = pose_box(env)
        self.query = clearance_query(env, self.standoff)
        clear = self.query.radius
        center = scene_centers(sim)
        footprint, height, _ = scene_extents(sim)
        per_ring = orbit_layout(views, self.rings)
        side = torch.minimum(hi[:2] - center[:, :2], center[:, :2] - lo[:2]).min(1).values
        radius = (footprint + clear) / math.cos(math.pi / max(min(per_ring), 3))
        self.unsafe = radius > side
        radius = torch.minimum(radius, side)
        if bool(self.unsafe.any()):
            warnings.warn(f"orbit: the pose box cannot hold a safe circle for {int(self.unsafe.sum())} of "
                          f"{len(radius)} envs; they fly the largest that fits (views climb where they come too "
                          f"close)", stacklevel=2)
        z_top = torch.minimum(height + clear, hi[2].expand_as(height))
        z_low = torch.maximum(height / 3, lo[2].expand_as(height))
        frac = torch.linspace(0.0, 1.0, len(per_ring), device=center.device) if len(per_ring) > 1 else \
            torch.zeros(1, device=center.device)
        ring_z = z_top[:, None] + frac[None] * (z_low - z_top)[:, None]  # [N, rings]
        ring_of = torch.cat([torch.full((k,), r, dtype=torch.long) for r, k in enumerate(per_ring)])
        azimuth = torch.cat([torch.arange(k, dtype=torch.float32) * (2 * math.pi / k) for k in per_ring])
        azimuth = azimuth.to(center.device)
        pos = torch.stack([center[:, 0, None] + radius[:, None] * torch.cos(azimuth),
                           center[:, 1, None] + radius[:, None] * torch.sin(azimuth),
                           ring_z[:, ring_of.to(center.device)]], -1)  # [N, V, 3]
        self.target = center + torch.stack([torch.zeros_like(height), torch.zeros_like(height), height / 2], 1)
        self.schedule = pos
        self.z_max = float(hi[2])
        self.step = 0
        climbs = int(max(0.0, (self.z_max - float(z_low.min()))) / self.climb_step) + 1
        self._climb = torch.arange(climbs, device=center.device, dtype=torch.float32) * self.climb_step  # [C]
        self._env_ids = torch.arange(len(center), device=center.device).repeat_interleave(climbs)

    def _aimed(self, pos: torch.Tensor) -> torch.Tensor:
        pitch, yaw = look_at(pos, self.target[:, None].expand_as(pos))
        return torch.cat([pos, pitch[..., None], yaw[..., None]], -1)

    def act(self, env, obs) -> torch.Tensor:
        v = self.step % self.schedule.shape[1]
        self.step += 1
        pos = self.schedule[:, v, None, :].repeat(1, len(self._climb), 1)  # [N, C, 3]
        pos[..., 2] = pos[..., 2] + self._climb
        valid = pos[..., 2] <= self.z_max
        pos[..., 2] = pos[..., 2].clamp(max=self.z_max)
        return first_free_pose(self.query, env.sim.poses, self._aimed(pos), self._env_ids, valid)
