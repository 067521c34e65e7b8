"""Safe view placement for the geometric baselines: scene extents, the per-env safe hemisphere radius and the
"first free pose" rule.

Clearance is tested with the simulator's own collision query (``CollisionQuery``) run at an inflated radius, the
collision radius plus a ``standoff`` (metres), inside the task's action box: a pose or a straight move that passes it
keeps at least ``0.968 (radius + standoff)`` (the query's sphere-tracing bound) from the mesh, so more than the
collision radius for any standoff >= 0.02 m, and the task executes it unchanged (no clamping into the box).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import torch

DEFAULT_STANDOFF = 0.5  # metres beyond the collision radius
BOX_TOLERANCE = 1e-3  # metres a tested pose may lie outside the action box (rounding): the clamp moves it no farther


def clearance_query(env, standoff: float):
    """A :class:`~gennbv_warp.policies.baselines.CollisionQuery` of task ``env``'s envs whose sphere is the collision
    radius plus ``standoff`` metres and whose position box is the task's action box (``pose_box``, widened by
    ``BOX_TOLERANCE``), with the simulator's ground rule.

    The action box, not the simulator's wider pose box: the task clamps a pose outside it into it, so the simulator
    would sweep a move that was never tested (a view above the box top comes down onto the roof)."""
    from .baselines import CollisionQuery, pose_box

    if standoff < 0.0:
        raise ValueError(f"standoff must be >= 0 metres, got {standoff}")
    lo, hi = pose_box(env)
    return CollisionQuery.from_sim(env.sim, radius=float(env.sim.cfg.collision_radius) + float(standoff),
                                   pose_lo=(lo[:3] - BOX_TOLERANCE).tolist(), pose_hi=(hi[:3] + BOX_TOLERANCE).tolist())


def footprint_centers(scenes) -> torch.Tensor:
    """[S, 3] the centre of each scene's bounding box in x, y, on the ground (z = 0), in its scene frame: the origin
    for fitted scenes, off it for the off-centre structures."""
    return torch.tensor([[float(b[0, 0] + b[1, 0]) / 2, float(b[0, 1] + b[1, 1]) / 2, 0.0]
                         for b in (sc.bounds for sc in scenes)], dtype=torch.float32)


def scene_extents(sim) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(footprint radius [N], height [N], bounding radius [N]) in world metres of each env's scene: the largest
    horizontal distance of a mesh vertex from the footprint centre (``footprint_centers``), the highest
    vertex and the largest distance of a vertex from that centre, all times the env's scale."""
    centers = footprint_centers(sim.scenes).numpy()
    per_scene = torch.tensor([[float((v[:, :2] ** 2).sum(1).max() ** 0.5), float(v[:, 2].max()),
                               float((v ** 2).sum(1).max() ** 0.5)]
                              for v in (sc.vertices - c for sc, c in zip(sim.scenes, centers))], dtype=torch.float32)
    per_env = per_scene.to(sim.scene_ids.device)[sim.scene_ids.long()] * sim.env_scale.float()[:, None]
    return per_env[:, 0], per_env[:, 1], per_env[:, 2]


def hemisphere_box_radius(center: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, elevation_range) -> torch.Tensor:
    """[N] the largest radius whose band of elevations ``elevation_range`` around ``center`` [N, 3] stays inside the
    position box [lo[:3], hi[:3]] at every azimuth."""
    e_lo, e_hi = elevation_range
    side = torch.minimum(hi[:2] - center[:, :2], center[:, :2] - lo[:2]).min(1).values
    return torch.minimum(side / math.cos(e_lo), (hi[2] - center[:, 2]) / math.sin(e_hi))


def first_free_pose(query, current: torch.Tensor, cand: torch.Tensor, env_ids: torch.Tensor,
                    valid: torch.Tensor | None = None) -> torch.Tensor:
    """[N, 5]: per env, the first of its candidates ``cand`` [N, C, 5] (where ``valid`` [N, C] or [C], if given)
    whose straight move from ``current`` [N, 5] passes ``query``; an env with none stays where it is (a zero move
    never collides from a free pose). ``env_ids`` [N * C]: each candidate's env (``arange(N).repeat_interleave(C)``)."""
    n, c, _ = cand.shape
    start = current[:, None, :3].expand(n, c, 3).reshape(-1, 3)
    free = ~query(start, cand[..., :3].reshape(-1, 3), env_ids).view(n, c)
    if valid is not None:
        free = free & valid
    pick = cand[torch.arange(n, device=cand.device), free.float().argmax(1)]
    return torch.where(free.any(1)[:, None], pick, current)


@dataclasses.dataclass
class SafeRadius:
    """Per-env hemisphere radii (metres) and which envs the pose box could not hold a safe one for."""

    radius: torch.Tensor  # [N]
    unsafe: torch.Tensor  # [N] bool: no tested radius up to the box's was clear; radius is the box's

    def warn_once(self, who: str) -> None:
        """One warning naming how many envs got the box's radius instead of a safe one."""
        k = int(self.unsafe.sum())
        if k:
            warnings.warn(f"{who}: the pose box cannot hold a hemisphere clear of the mesh for {k} of "
                          f"{len(self.unsafe)} envs; they use the largest radius that fits (moves that would come "
                          f"too close are replaced by free ones)", stacklevel=3)


def smallest_clear_radius(query, center: torch.Tensor, r_min: torch.Tensor, r_max: torch.Tensor, segments,
                          step: float = 0.2) -> SafeRadius:
    """Per env, the smallest radius in ``r_min`` [N] + k ``step`` (up to ``r_max`` [N], the box's) whose test moves
    all pass ``query``; envs where none passes get ``r_max`` and are marked unsafe.

    ``segments(radius [N, J]) -> (start, end)``, each [N, J, P, 3] world metres: the moves (a point: start = end)
    that must be clear at each candidate radius. All envs and radii are tested in one query."""
    n = len(center)
    j = max(1, int(math.ceil(float((r_max - r_min).max().clamp(min=0.0)) / step)) + 1)
    radii = torch.minimum(r_min[:, None] + step * torch.arange(j, device=center.device, dtype=torch.float32),
                          r_max[:, None])  # [N, J]
    start, end = segments(radii)
    p = start.shape[2]
    env_ids = torch.arange(n, device=center.device).repeat_interleave(j * p)
    bad = query(start.reshape(-1, 3), end.reshape(-1, 3), env_ids).view(n, j, p).any(2)
    ok = ~bad
    first = ok.float().argmax(1)
    rows = torch.arange(n, device=center.device)
    safe = ok.any(1)
    return SafeRadius(torch.where(safe, radii[rows, first], r_max), ~safe)


def safe_hemisphere_radius(query, sim, center: torch.Tensor, elevation: torch.Tensor, azimuth: torch.Tensor,
                           lo: torch.Tensor, hi: torch.Tensor, elevation_range, chords: bool,
                           r_min: float = 2.0, step: float = 0.2) -> SafeRadius:
    """Per env, the smallest hemisphere radius around ``center`` [N, 3] that keeps ``query``'s sphere off the mesh at
    the views (``elevation``, ``azimuth`` [P] radians), inside the position box [lo, hi].

    Each view must be reachable from outside: the radial move from beyond the scene's bounding sphere (plus the
    clearance) in to the view is clear, so a view inside the building never passes. With ``chords`` the straight
    moves between consecutive views (the visiting order) must be clear too."""
    from .baselines import hemisphere_poses

    _, _, bound = scene_extents(sim)
    r_box = hemisphere_box_radius(center, lo, hi, elevation_range)
    r_out = bound + query.radius + 0.05

    def segments(radii):
        n, j = radii.shape
        p = len(elevation)
        view = hemisphere_poses(center[:, None, None, :], radii[:, :, None], elevation.expand(n, j, p),
                                azimuth.expand(n, j, p))[..., :3]
        outer = hemisphere_poses(center[:, None, None, :], torch.maximum(r_out[:, None], radii)[:, :, None],
                                 elevation.expand(n, j, p), azimuth.expand(n, j, p))[..., :3]
        start, end = [outer], [view]
        if chords and p > 1:
            start.append(view[:, :, :-1])
            end.append(view[:, :, 1:])
        return torch.cat(start, 2), torch.cat(end, 2)

    r_lo = torch.minimum(torch.full_like(r_box, r_min), r_box)
    return smallest_clear_radius(query, center, r_lo, r_box, segments, step)
