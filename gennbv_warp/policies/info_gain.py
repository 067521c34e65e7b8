"""``info_gain``: classical volumetric information-gain NBV on the current map (Isler et al., ICRA 2016; Delmerico et
al., "A comparison of volumetric information gain metrics for active 3D object reconstruction", Autonomous Robots
2018).

Every step, per env: ``candidates`` poses, half uniform in the pose box (heading at a random point of the scene's
bounding cylinder) and half on the safe hemisphere (``random_hemisphere``'s sampler, heading at the centre); each is
scored by casting a sparse ``rays`` x ``rays`` set of its camera rays through the env's current log-odds grid
(``kernels/info_gain.view_gain``, one launch for all envs x candidates) with the selected ``gain`` (``unobserved``,
``rear_side``, ``occlusion_aware``), less ``travel_cost`` per metre of the move; candidates whose move comes within
the collision radius plus ``standoff`` of the mesh are dropped, and the best of the rest is taken (an env with none
stays). It reads the grid the policy has built, never the ground truth.
"""

from __future__ import annotations

import math

import torch
import warp as wp

from gennbv_warp.kernels import info_gain as K
from gennbv_warp.simulator import grid_struct

from .baselines import RandomHemispherePolicy, _Seeded, check_option, look_at, pose_box, scene_centers
from .safe_views import DEFAULT_STANDOFF, clearance_query, scene_extents

GAINS = {"unobserved": K.GAIN_UNOBSERVED, "rear_side": K.GAIN_REAR_SIDE, "occlusion_aware": K.GAIN_OCCLUSION_AWARE}


def ray_grid(rays: int) -> torch.Tensor:
    """[rays^2, 2] image-plane offsets (a, b) of a ``rays`` x ``rays`` grid of pixel centres over [-1, 1]^2."""
    c = (torch.arange(rays, dtype=torch.float32) + 0.5) / rays * 2.0 - 1.0
    a, b = torch.meshgrid(c, c, indexing="xy")
    return torch.stack([a.reshape(-1), b.reshape(-1)], 1)


class ViewGainScorer:
    """Scores candidate poses [N, C, 5] of a simulator's envs on their current grids: gain [N, C] (``gain``'s units:
    cells, rear-side cells or nats summed over the ``rays`` x ``rays`` rays)."""

    def __init__(self, sim, gain: str = "occlusion_aware", rays: int = 12):
        if gain not in GAINS:
            raise ValueError(f"unknown gain {gain!r}; choose one of {', '.join(GAINS)}")
        if rays < 1:
            raise ValueError(f"rays must be >= 1, got {rays}")
        c = sim.cfg
        self.sim = sim
        self.kind = GAINS[gain]
        self.tan_half = math.tan(math.radians(c.fov_deg) / 2.0)
        self.aspect = 1.0  # square images
        self.grid = grid_struct(c)  # geometry only: the gains read raw log-odds
        self.unit = float(c.logodds_unit)
        dev = sim.poses.device
        self.ray_ab = wp.from_torch(ray_grid(rays).to(dev).contiguous(), dtype=wp.vec2)
        self._bufs: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}

    def __call__(self, cand: torch.Tensor) -> torch.Tensor:
        n, c, _ = cand.shape
        m = n * c
        if m not in self._bufs:
            dev = cand.device
            self._bufs[m] = (torch.arange(n, device=dev, dtype=torch.int32).repeat_interleave(c),
                             torch.zeros(m, dtype=torch.float32, device=dev))
        env, gain = self._bufs[m]
        gain.zero_()
        log_odds = self.sim.log_odds.reshape(self.sim.num_envs, -1)
        wp.launch(K.view_gain, dim=(m, self.ray_ab.shape[0]),
                  inputs=[wp.from_torch(log_odds), wp.from_torch(env), wp.from_torch(cand.reshape(m, 5).contiguous()),
                          self.ray_ab, self.tan_half, self.aspect, self.grid, self.unit,
                          self.kind],
                  outputs=[wp.from_torch(gain)], device=self.sim.device)
        return gain.view(n, c)


class InfoGainPolicy(_Seeded):
    """``info_gain`` (see the module docstring).

    Args:
        gain: ``unobserved``, ``rear_side`` or ``occlusion_aware`` (default).
        candidates: poses scored per env and step (half in the box, half on the hemisphere).
        rays: the sparse ray grid per candidate is ``rays`` x ``rays``.
        travel_cost: gain units subtracted per metre of the move (0: none).
        standoff: metres beyond the collision radius that a candidate's move must keep from the mesh.
        seed: seeds the candidate sampler.
    """

    name = "info_gain"

    def __init__(self, gain: str = "occlusion_aware", candidates: int = 64, rays: int = 12, travel_cost: float = 0.0,
                 standoff: float = DEFAULT_STANDOFF, seed: int = 0):
        super().__init__(seed)
        if gain not in GAINS:
            raise ValueError(f"info_gain: unknown gain {gain!r}; choose one of {', '.join(GAINS)}")
        self.gain = gain
        self.candidates = check_option("info_gain", "candidates", candidates, low=2, strict=False, integer=True)
        self.rays = check_option("info_gain", "rays", rays, low=1, strict=False, integer=True)
        self.travel_cost = check_option("info_gain", "travel_cost", travel_cost, strict=False)
        self.standoff = check_option("info_gain", "standoff", standoff, strict=False)
        if gain != "occlusion_aware":
            self.name = f"info_gain ({gain})"
        self.hemisphere = RandomHemispherePolicy(seed=seed + 1, standoff=standoff)
        self.hemisphere.owner = self.name  # its "cannot hold a hemisphere" warning names the policy the user chose

    def reseed(self) -> None:
        """Start the draws of the box candidates and of the hemisphere sampler again from their seeds."""
        super().reseed()
        self.hemisphere.reseed()

    def reset(self, env) -> None:
        sim = env.sim
        self.hemisphere.reset(env)
        self.scorer = ViewGainScorer(sim, self.gain, self.rays)
        self.query = clearance_query(env, self.standoff)
        self.lo, self.hi = pose_box(env)
        self.center = scene_centers(sim)
        footprint, height, _ = scene_extents(sim)
        self.target_extent = torch.stack([footprint, height], 1)  # [N, 2]: aim points lie in the bounding cylinder
        n, dev = sim.num_envs, sim.poses.device
        self._env_ids = torch.arange(n, device=dev).repeat_interleave(self.candidates)
        self._gen(dev)

    def sample(self) -> torch.Tensor:
        """[N, C, 5] candidates: C // 2 in the pose box aimed into the scene, the rest on the hemisphere."""
        n, k_box = len(self.center), self.candidates // 2
        g, dev = self.generator, self.center.device
        pos = self.lo[:3] + torch.rand(n, k_box, 3, generator=g, device=dev) * (self.hi[:3] - self.lo[:3])
        u = torch.rand(n, k_box, 3, generator=g, device=dev)
        rad = self.target_extent[:, None, 0] * u[..., 0].sqrt()
        ang = 2 * math.pi * u[..., 1]
        aim = self.center[:, None] + torch.stack([rad * torch.cos(ang), rad * torch.sin(ang),
                                                  self.target_extent[:, None, 1] * u[..., 2]], -1)
        pitch, yaw = look_at(pos, aim)
        box = torch.cat([pos, pitch[..., None], yaw[..., None]], -1)
        return torch.cat([box, self.hemisphere.sample(self.candidates - k_box)], 1)

    @torch.no_grad()
    def act(self, env, obs) -> torch.Tensor:
        sim = env.sim
        n, c = sim.num_envs, self.candidates
        cand = self.sample()
        current = sim.poses
        score = self.scorer(cand)
        if self.travel_cost:
            score = score - self.travel_cost * (cand[..., :3] - current[:, None, :3]).norm(dim=-1)
        start = current[:, None, :3].expand(n, c, 3).reshape(-1, 3)
        free = ~self.query(start, cand[..., :3].reshape(-1, 3), self._env_ids).view(n, c)
        score = score.masked_fill(~free, -math.inf)
        best = cand[torch.arange(n, device=cand.device), score.argmax(1)]
        return torch.where(free.any(1)[:, None], best, current)
