"""The grid and pose history observed in the orbit frame of the current view (``observations.orbit_frame``).

The orbit frame's moves are relative to the camera's azimuth about the aim point (``tasks/orbit_actions.py``), but
the world-frame grid and pose history show the map and the past views at the scene's random yaw: a policy has to
turn an unseen region's world position into an azimuth step itself. In the orbit frame the camera always lies on the
+u axis from the aim point, so what lies left of it lies at -v on every scene and every turn:
- the grid is resampled about the aim point (``kernels.orbit_grid``: the probability bilinear, the cell states the
  nearest cell's), written straight into the observation's channels (channels 1-3 keep the constant cell centres,
  now in the orbit frame);
- each pose of the history is (u, v) from the aim point over the action box's half-extents (x, y), its height and
  pitch in action units as before, and its yaw less the camera's azimuth.
"""

from __future__ import annotations

import torch
import warp as wp

from gennbv_warp.kernels.orbit_grid import grid_in_orbit_frame

from .orbit_actions import azimuth_about


class OrbitFrameObservations:
    """Writes a task's grid and pose observations in the orbit frame. ``grids``: the task's grid observation buffers
    [N, C, R, R, R], written in place; ``state_channel``: the first cell-state channel (0: none)."""

    def __init__(self, task, grids: list[torch.Tensor], state_channel: int) -> None:
        self.task = task
        sim = task.sim
        self.view = sim.grid_view()
        self.centres = wp.from_torch(task.aim_points, dtype=wp.vec3)
        self.state_channel = int(state_channel)
        n, r = task.num_envs, int(sim.cfg.grid_res)
        self.dim = (n, r**3)
        self.device = sim.device
        flat = [g.view(n, g.shape[1], -1) for g in grids]
        self.scratch = None  # Warp has no bfloat16: a half-precision grid is written in float32 here, then copied
        if any(g.dtype != torch.float32 for g in grids):
            self.scratch = flat[0].float()  # the constant cell-centre channels with it
        self.targets = {g.data_ptr(): wp.from_torch(f if f.dtype == torch.float32 else self.scratch)
                        for g, f in zip(grids, flat)}
        self.half_extent = 0.5 * (task.action_hi[:2] - task.action_lo[:2])

    def grid_into(self, grid: torch.Tensor) -> None:
        """The orbit-frame probability (and cell states) into ``grid``, one of the buffers given at construction."""
        wp.launch(grid_in_orbit_frame, dim=self.dim, inputs=[self.view, self.centres, self.state_channel],
                  outputs=[self.targets[grid.data_ptr()]], device=self.device)
        if grid.dtype != torch.float32:
            grid.view(self.scratch.shape).copy_(self.scratch)

    def poses_into(self, out: torch.Tensor, world: torch.Tensor, valid: torch.Tensor) -> None:
        """``out`` [N, T, 6]: the poses ``world`` [N, T, 5] (metres, radians) in the orbit frame, then ``valid``
        [N, T] (1 for a visited pose); rows with valid 0 are zeros."""
        task = self.task
        aim = task.aim_points
        az = azimuth_about(task.sim.poses, aim)[:, None]  # the orbit frame's +u axis
        dx, dy = world[..., 0] - aim[:, None, 0], world[..., 1] - aim[:, None, 1]
        cos, sin = torch.cos(az), torch.sin(az)
        rel = torch.cat([world[..., :4], (world[..., 4] - az).unsqueeze(-1)], dim=-1)
        out[..., :5] = task.box_actions(rel)  # height, pitch and the relative yaw in action units
        out[..., 0] = (cos * dx + sin * dy) / self.half_extent[0]
        out[..., 1] = (cos * dy - sin * dx) / self.half_extent[1]
        out[..., 5] = valid
        out.mul_(valid.unsqueeze(-1))
