"""The NBV task: a drone camera picks absolute 5D poses so that a building is scanned in few views (GenNBV, Sec. 3).

One env-step: sanitize the actions [N, 5] in [-1, 1] (counted) -> (discrete variant: snap to bins) -> map into the
pose box -> ``Simulator.step`` -> terminations, named rewards, episode statistics -> auto-reset of finished envs
(a new scene from the pool, uniformly or by the scene curriculum; a random yaw and scale) -> observations.

Observations (a ``TensorDict`` with batch size [N]; each source can be switched off in ``cfg.observations``):
    grid   [N, 4, R, R, R]  channel 0 the occupancy probability (``sim.occupancy_prob``), 1-3 the voxel-centre
                            x, y, z normalised to [-1, 1] (constant); indexed [n, c, k, j, i] (z, y, x). With
                            ``observations.grid_states`` [N, 7, R, R, R]: channels 4-6 the cell's state one-hot,
                            unknown / free / occupied (``sim.voxel_class`` 0 / 1 / 2).
    frames [N, K, 64, 64]   the last K grey frames (``sim.frames``), slot 0 the newest; [N, 3 K, 64, 64] RGB with
                            ``observations.frames = "rgb"`` (slot k is channels 3 k .. 3 k + 2).
    poses  [N, T, 6]        the poses of the episode so far in action units ([-1, 1], ``poses_to_actions``) plus a
                            valid flag, in visiting order, zero-padded to T (= max_episode_length + 1 by default;
                            longer episodes keep overwriting the last slot).
The task keeps two observation buffers and alternates between them, so the TensorDict returned by a step stays valid
until the step after next (rsl-rl stores a reference to the previous observation while the env steps); ``clone()``
it to keep it longer.

Evaluation mode (``cfg.env.eval_views = V``, set by ``make_task(..., eval_views=V)``): episodes of exactly V views,
no auto-reset and no time-outs (``dones`` turns on at V), no domain randomization, env ``i`` gets scene
``i % len(scenes)``, and a colliding move is rejected by the simulator (the camera stays) and counted instead of
ending the episode.
"""

from __future__ import annotations

import copy
import math
import os

import numpy as np
import torch
from tensordict import TensorDict

from gennbv_warp.checkpoint import GRID_STATE_CHANNELS, OBS_DTYPES
from gennbv_warp.policies.safe_views import footprint_centers
from gennbv_warp.simulator import Simulator

from .base_task import BaseTask
from .config import NBVTaskCfg
from .curriculum import SceneCurriculum, scene_complexity
from .mixture import MixtureSampler, as_mixture
from .orbit_actions import check_orbit_cfg, orbit_actions, orbit_poses, orbit_waypoints
from .orbit_observations import OrbitFrameObservations
from .teacher import TEACHER_COLUMNS, TEACHER_GROUP, OneStepTeacher



PRIVILEGED_GROUP = "privileged"  # the critic's ground-truth grid (observations.privileged_critic)
GRID_CHANNELS = 4  # the grid observation's channels without observations.grid_states: probability, x, y, z
ACTION_EXCESS_MAX = 3.0  # the action-bound penalty counts |a_i| - 1 up to this (|a_i| = 4): at most 5 x 9 per step


def _set_eval_mode(cfg: NBVTaskCfg) -> None:
    """Evaluation mode's settings in ``cfg`` (the task's own copy): colliding moves rejected and counted, no early
    ends, no domain randomization."""
    if int(cfg.env.eval_views) < 1:
        raise ValueError(f"eval_views must be >= 1, got {cfg.env.eval_views}")
    cfg.sim.reject_colliding = True
    cfg.rewards.terminate_on_collision = False
    cfg.rewards.terminate_on_completion = False
    cfg.domain_rand.randomize_scene = False
    cfg.domain_rand.randomize_yaw = False
    cfg.domain_rand.randomize_scale = False


class NBVTask(BaseTask):
    """The NBV task over a list of ``Scene`` (rsl-rl ``VecEnv``). ``env.sim`` is the ``Simulator``."""

    def __init__(self, cfg: NBVTaskCfg, scenes, device: str = "cpu") -> None:
        if isinstance(scenes, (str, os.PathLike)):
            raise TypeError(f"scenes must be a list of Scene or a SceneMixture, got the spec {os.fspath(scenes)!r} "
                            "(make_task(scenes=SPEC) loads one)")
        if not scenes:
            raise ValueError("NBVTask needs at least one scene.")
        cfg = copy.deepcopy(cfg)  # edited below (eval mode, sim flags): the caller's cfg stays as it was given
        device = str(device)  # a torch.device too: Warp takes "cpu" / "cuda:0" strings
        self.eval_mode = cfg.env.eval_views is not None
        if self.eval_mode:
            _set_eval_mode(cfg)
        if not 0.0 < cfg.rewards.remaining_floor <= 1.0:
            raise ValueError(f"rewards.remaining_floor must be in (0, 1], got {cfg.rewards.remaining_floor}")
        self.auto_reset = not self.eval_mode
        self.mixture = as_mixture(scenes)  # a list of scenes, or a weighted mixture (tasks/mixture.py)
        self.scenes = self.mixture.scenes
        num_envs = int(cfg.env.num_envs)
        max_len = int(cfg.env.eval_views) if self.eval_mode else int(cfg.env.max_episode_length)
        frames = cfg.observations.frames
        if frames not in ("gray", "rgb"):
            raise ValueError(f"observations.frames must be 'gray' or 'rgb', got {frames!r}")
        if frames == "gray" and cfg.sim.color == "rgb" and cfg.observations.use_frames:
            raise ValueError("observations.frames is 'gray' but sim.color is 'rgb' (RGB frames): set "
                             "observations.frames=rgb")
        cfg.sim.color = "rgb" if frames == "rgb" else cfg.sim.color
        # the world-frame grid observation copies the occupancy probability (the orbit frame's resamples the
        # log-odds); evaluation gathers the scanned points (hits)
        o = cfg.observations
        cfg.sim.store_occupancy_prob = cfg.sim.store_occupancy_prob or (o.use_grid and not o.orbit_frame)
        cfg.sim.store_hits = cfg.sim.store_hits or self.eval_mode
        self.sim = Simulator(self.scenes, num_envs, cfg.sim, device=device)
        super().__init__(cfg, num_envs, 5, max_len, device)
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(int(cfg.env.seed))
        self.curriculum = None
        self.scene_sampler = MixtureSampler(self.mixture, self.device)
        if cfg.curriculum.enabled and not self.eval_mode:
            self.curriculum = SceneCurriculum([scene_complexity(s) for s in self.scenes], cfg.curriculum, num_envs,
                                              self.device, self.generator, self.mixture.source, self.mixture.weights)
        self._init_action_space()
        self._init_buffers()
        labelled = TEACHER_GROUP in self._obs_bufs[0].keys()  # _init_buffers' decision (training with teacher.envs)
        self.teacher = OneStepTeacher(self, cfg.teacher) if labelled else None
        self.reset()

    # --- actions -----------------------------------------------------------------------------------------------------
    def _init_action_space(self) -> None:
        a, s = self.cfg.actions, self.cfg.sim
        shrink = float(s.collision_radius) + float(a.margin)
        lo = list(a.pos_lo) if a.pos_lo is not None else [float(v) + shrink for v in s.pose_lo]
        hi = list(a.pos_hi) if a.pos_hi is not None else [float(v) - shrink for v in s.pose_hi]
        lo += [float(a.pitch_range[0]), float(a.yaw_range[0])]
        hi += [float(a.pitch_range[1]), float(a.yaw_range[1])]
        if any(h <= l for l, h in zip(lo, hi)):
            raise ValueError(f"Empty action box: lo {lo}, hi {hi}")
        dev = self.device
        self.action_lo = torch.tensor(lo, dtype=torch.float32, device=dev)
        self.action_hi = torch.tensor(hi, dtype=torch.float32, device=dev)
        self.yaw_circular = abs((hi[4] - lo[4]) - 2 * math.pi) < 1e-6
        bins = [int(b) for b in a.bins_per_dim]
        if a.discrete and (len(bins) != 5 or min(bins) < 2):
            raise ValueError(f"actions.bins_per_dim needs 5 values >= 2, got {a.bins_per_dim}")
        self.action_bins = torch.tensor(bins, dtype=torch.float32, device=dev)
        self.action_circular = torch.tensor([False] * 4 + [self.yaw_circular], device=dev)
        if a.mode not in ("box", "orbit"):
            raise ValueError(f"actions.mode must be 'box' or 'orbit', got {a.mode!r}")
        self.orbit = a.mode == "orbit"
        if self.orbit:
            check_orbit_cfg(a)
            # per scene, in its frame: the aim point (footprint centre at aim_height x the height), footprint radius
            # and height; per env, in world: set at reset by _update_orbit_frame
            centre = footprint_centers(self.scenes).numpy()
            self.scene_orbit = torch.tensor(
                [[c[0], c[1], float(a.aim_height) * float(v[:, 2].max()),
                  float(np.hypot(v[:, 0] - c[0], v[:, 1] - c[1]).max()), float(v[:, 2].max())]
                 for c, v in zip(centre, (sc.vertices for sc in self.scenes))], dtype=torch.float32, device=dev)
            self.aim_points = torch.zeros(self.num_envs, 3, dtype=torch.float32, device=dev)
            self.scene_sizes = torch.zeros(self.num_envs, 2, dtype=torch.float32, device=dev)

    def _update_orbit_frame(self, env_ids: torch.Tensor) -> None:
        """The orbit frame's aim points and scene sizes of ``env_ids`` in world (their scene's under the env's
        placement)."""
        sim = self.sim
        c = self.scene_orbit[sim.scene_ids[env_ids].long()] * sim.env_scale[env_ids, None]
        cos, sin = torch.cos(sim.env_yaw[env_ids]), torch.sin(sim.env_yaw[env_ids])
        xyz = torch.stack([cos * c[:, 0] - sin * c[:, 1], sin * c[:, 0] + cos * c[:, 1], c[:, 2]], dim=-1)
        self.aim_points[env_ids] = xyz + sim.env_translation[env_ids]
        self.scene_sizes[env_ids] = c[:, 3:]

    def actions_to_poses(self, actions: torch.Tensor, out: torch.Tensor | None = None,
                         env_ids: torch.Tensor | None = None) -> torch.Tensor:
        """Actions [N, 5] in [-1, 1] (clamped) -> poses [N, 5] (x, y, z metres; pitch, yaw radians) in the box.
        ``env_ids`` [M]: actions [M, 5] of those envs (repeats allowed; the orbit frame's moves start at their poses).

        With ``cfg.actions.discrete`` the actions are first snapped to the nearest bin per dimension."""
        a = actions.clamp(-1.0, 1.0)
        if self.orbit:
            ids = slice(None) if env_ids is None else env_ids
            poses = orbit_poses(a, self.sim.poses[ids], self.aim_points[ids], self.scene_sizes[ids], self.action_lo,
                                self.action_hi, self.cfg.actions)
        else:
            if self.cfg.actions.discrete:
                a = self.snap_actions(a)
            poses = self.action_lo + (a + 1.0) * 0.5 * (self.action_hi - self.action_lo)
        if out is None:
            return poses
        return out.copy_(poses)

    def poses_to_actions(self, poses: torch.Tensor) -> torch.Tensor:
        """Poses [N, 5] -> actions [N, 5] in [-1, 1] (the inverse of ``actions_to_poses``; the orbit frame's is
        relative to the current poses)."""
        if self.orbit:
            return orbit_actions(poses, self.sim.poses, self.aim_points, self.scene_sizes, self.action_lo,
                                 self.action_hi, self.cfg.actions)
        return self.box_actions(poses)

    def box_actions(self, poses: torch.Tensor) -> torch.Tensor:
        """Poses [..., 5] -> their place in the action box, in [-1, 1] (yaw wrapped onto the circle when the yaw range
        is the whole circle, everything else clamped into the box): the box frame's actions, and the pose history's
        units in every frame."""
        p = poses
        if self.yaw_circular:
            lo = self.action_lo[4]
            yaw = lo + torch.remainder(p[..., 4] - lo, 2 * math.pi)
            p = torch.cat([p[..., :4], yaw.unsqueeze(-1)], dim=-1)
        a = (p - self.action_lo) / (self.action_hi - self.action_lo) * 2.0 - 1.0
        return a.clamp(-1.0, 1.0)

    def snap_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """The discrete variant: each action dimension snapped to the nearest of ``bins_per_dim`` values.

        Linear dimensions use ``b`` values from -1 to 1 inclusive; a full-circle yaw uses ``b`` values spaced
        2 / b apart starting at -1 (so -1 and +1, the same heading, are one bin)."""
        u = (actions.clamp(-1.0, 1.0) + 1.0) * 0.5
        b = self.action_bins
        linear = torch.round(u * (b - 1.0)) / (b - 1.0)
        circular = torch.remainder(torch.round(u * b), b) / b
        return torch.where(self.action_circular, circular, linear) * 2.0 - 1.0

    def sanitize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """Write finite, in-range actions into ``self.actions``: NaN entries take the current pose's value (the
        camera stays on that axis where its pose lies in the action frame; the fixed first view above the action box
        does not, so from it a NaN entry moves to the frame's nearest value), +-inf and out-of-range entries are
        clamped to +-1. Counted in the step's log."""
        actions = actions.detach().to(device=self.device, dtype=torch.float32)  # out= below refuses grad inputs
        nan = torch.isnan(actions)
        finite = torch.isfinite(actions)
        log = self.extras["log"]
        log["Actions/nonfinite_envs"] = (~finite).any(dim=-1).float().sum()
        log["Actions/out_of_range"] = ((actions.abs() > 1.0) & finite).float().mean()
        self.nonfinite_actions_total += (~finite).any(dim=-1).sum()
        current = self.poses_to_actions(self.sim.poses)
        if self.tracks_action_excess:  # the excess capped, so that huge finite actions keep the reward finite
            excess = torch.where(finite, actions.abs() - 1.0, 0.0).clamp(min=0.0, max=ACTION_EXCESS_MAX)
            torch.sum(excess.square(), dim=-1, out=self.action_excess)
        self.actions.copy_(torch.where(nan, current, actions).clamp(-1.0, 1.0))
        return self.actions

    # --- buffers -----------------------------------------------------------------------------------------------------
    def _init_buffers(self) -> None:
        n, dev, o = self.num_envs, self.device, self.cfg.observations
        self.actions = torch.zeros(n, 5, dtype=torch.float32, device=dev)
        self.action_excess = torch.zeros(n, dtype=torch.float32, device=dev)  # see _reward_action_bound
        self.tracks_action_excess = "action_bound" in self.reward_names  # else the step skips computing it
        self.target_poses = torch.zeros(n, 5, dtype=torch.float32, device=dev)
        self.prev_coverage = torch.zeros(n, dtype=torch.float32, device=dev)
        self.coverage_sum = torch.zeros(n, dtype=torch.float32, device=dev)
        # views taken this episode: the task's own counter, as the runner may start episode_length_buf at random values
        self.episode_steps = torch.zeros(n, dtype=torch.long, device=dev)
        self.collision_count = torch.zeros(n, dtype=torch.float32, device=dev)
        self.nonfinite_actions_total = torch.zeros((), dtype=torch.long, device=dev)
        self.env_index = torch.arange(n, device=dev)
        self.pose_history_length = int(o.pose_history or (int(self.cfg.env.max_episode_length) + 1))
        self.pose_history = torch.zeros(n, self.pose_history_length, 6, dtype=torch.float32, device=dev)
        if o.grid_dtype not in OBS_DTYPES:
            raise ValueError(f"observations.grid_dtype must be one of {sorted(OBS_DTYPES)}, got {o.grid_dtype!r}")
        if not (o.use_grid or o.use_frames or o.use_poses):
            raise ValueError("At least one of observations.use_grid / use_frames / use_poses must be on.")
        r = int(self.cfg.sim.grid_res)
        centres = (torch.arange(r, dtype=torch.float32, device=dev) + 0.5) / r * 2.0 - 1.0
        zz, yy, xx = torch.meshgrid(centres, centres, centres, indexing="ij")
        xyz = torch.stack([xx, yy, zz])  # [3, R, R, R] in [n, k, j, i] order
        self._obs_bufs = []
        for _ in range(2):
            groups = {}
            if o.use_grid:
                channels = GRID_CHANNELS + GRID_STATE_CHANNELS * o.grid_states
                grid = torch.zeros(n, channels, r, r, r, dtype=OBS_DTYPES[o.grid_dtype], device=dev)
                grid[:, 1:GRID_CHANNELS] = xyz
                groups["grid"] = grid
            if o.use_frames:
                groups["frames"] = torch.zeros_like(self.sim.frames)
            if o.use_poses:
                groups["poses"] = torch.zeros_like(self.pose_history)
            self._obs_bufs.append(TensorDict(groups, batch_size=[n], device=dev))
        self._obs_index = 0
        self.obs_groups = list(self._obs_bufs[0].keys())  # the models' inputs
        self.orbit_obs = None
        if o.orbit_frame:
            if not self.orbit:
                raise ValueError("observations.orbit_frame needs actions.mode 'orbit' (its frame is the moves' own), "
                                 f"got {self.cfg.actions.mode!r}")
            self.pose_world = torch.zeros(n, self.pose_history_length, 5, dtype=torch.float32, device=dev)
            grids = [b["grid"] for b in self._obs_bufs] if o.use_grid else []
            self.orbit_obs = OrbitFrameObservations(self, grids, GRID_CHANNELS if o.grid_states else 0)
        self.critic_groups = []  # the critic's groups beyond obs_groups (RunnerCfg.to_rsl's critic_only)
        if o.privileged_critic and not self.eval_mode:
            for obs in self._obs_bufs:
                obs[PRIVILEGED_GROUP] = torch.zeros(n, 2, r, r, r, dtype=torch.uint8, device=dev)
            self.critic_groups = [PRIVILEGED_GROUP]
        if int(self.cfg.teacher.envs) > 0 and not self.eval_mode:  # labels stored beside their states, no input
            for obs in self._obs_bufs:
                obs[TEACHER_GROUP] = torch.zeros(n, TEACHER_COLUMNS, dtype=torch.float32, device=dev)

    # --- step --------------------------------------------------------------------------------------------------------
    def pre_physics_step(self, actions: torch.Tensor) -> None:
        self.sanitize_actions(actions)
        self.actions_to_poses(self.actions, out=self.target_poses)
        if self.teacher is not None:  # into the observations of the state these actions were taken in
            self.teacher.label(self.actions, self.get_observations()[TEACHER_GROUP])

    def physics_step(self) -> None:
        self.sim.step(self.target_poses, via=self.move_waypoints(self.sim.poses, self.target_poses))
        self.episode_steps += 1

    def move_waypoints(self, current: torch.Tensor, target: torch.Tensor,
                       env_ids: torch.Tensor | None = None) -> torch.Tensor | None:
        """The points [M, K, 3] the moves ``current`` -> ``target`` [M, 5] of envs ``env_ids`` (None: all) fly
        through (``Simulator.step``'s ``via``): around the building in the orbit frame with ``sim.move_waypoints``;
        None (straight) otherwise."""
        if not (self.orbit and self.sim.cfg.move_waypoints):
            return None
        aim = self.aim_points if env_ids is None else self.aim_points[env_ids]
        return orbit_waypoints(current, target, aim, self.action_lo, self.action_hi, self.sim.cfg.move_waypoints)

    def check_termination(self) -> None:
        r = self.cfg.rewards
        collided = self.sim.collided.bool()
        completed = self.sim.coverage >= r.completion_coverage
        time_out = self.episode_length_buf >= self.max_episode_length
        if self.eval_mode:
            self.reset_buf.copy_(time_out)
            self.time_out_buf.zero_()
            return
        terminated = torch.zeros_like(self.reset_buf)
        if r.terminate_on_collision:
            terminated |= collided
        if r.terminate_on_completion:
            terminated |= completed
        self.reset_buf.copy_(terminated | time_out)
        if self.cfg.env.send_timeouts:
            self.time_out_buf.copy_(time_out & ~terminated)
        else:
            self.time_out_buf.zero_()

    def post_reward_step(self) -> None:
        cov = self.sim.coverage
        self.coverage_sum += cov
        self.collision_count += self.sim.collided.float()
        self.prev_coverage.copy_(cov)
        slot = self.episode_steps.clamp(max=self.pose_history_length - 1)
        self.pose_history[self.env_index, slot] = self._pose_features(self.sim.poses)
        if self.orbit_obs is not None:
            self.pose_world[self.env_index, slot] = self.sim.poses
        self.extras["log"]["Coverage/step_mean"] = cov.mean()

    def _pose_features(self, poses: torch.Tensor) -> torch.Tensor:
        """[M, 5] poses -> [M, 6]: action-space pose + valid flag 1."""
        return torch.cat([self.box_actions(poses), torch.ones_like(poses[:, :1])], dim=-1)

    # --- reset -------------------------------------------------------------------------------------------------------
    def reset_idx(self, env_ids: torch.Tensor, log: bool = True, placement=None) -> None:
        """Start new episodes for ``env_ids`` (a bool mask [N] or ids, see ``env_ids_of``): log the finished ones,
        draw scene / yaw / scale, reset the simulator (which renders and integrates the fixed first view, top-down
        above the centre) and clear the histories. ``placement``: (scene ids, yaws, scales), each [M], given
        instead of drawn (``head_es`` puts every perturbation of the policy on the same buildings)."""
        env_ids = self.env_ids_of(env_ids)  # a mask (the dones), ids; checked
        if len(env_ids) == 0:
            return
        if log:
            self._log_episodes(env_ids)
        if placement is not None:
            self._reset_envs(env_ids, *placement)
            return
        m, dr, g = len(env_ids), self.cfg.domain_rand, self.generator
        if self.curriculum is not None:
            if log:  # finished episodes move their envs' levels (not the initial reset)
                self.curriculum.update(env_ids, self.sim.coverage[env_ids])
                self.extras["log"]["Curriculum/mean_level"] = self.curriculum.mean_level()
            scene_ids = self.curriculum.sample(env_ids)
        elif dr.randomize_scene:
            scene_ids = self.scene_sampler(m, g)
        else:
            scene_ids = env_ids % len(self.scenes)
        self._reset_envs(env_ids, scene_ids, *self.draw_yaw_scale(m, dr, g))

    def draw_yaw_scale(self, m: int, dr, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """(yaws, scales) [m] drawn as the ``DomainRandCfg`` ``dr`` says (0 and 1 where it does not randomize)."""
        yaw = torch.zeros(m, device=self.device)
        if dr.randomize_yaw:
            yaw = dr.yaw_range[0] + torch.rand(m, generator=generator, device=self.device) * (
                dr.yaw_range[1] - dr.yaw_range[0])
        scale = torch.ones(m, device=self.device)
        if dr.randomize_scale:
            scale = dr.scale_range[0] + torch.rand(m, generator=generator, device=self.device) * (
                dr.scale_range[1] - dr.scale_range[0])
        return yaw, scale

    def _reset_envs(self, env_ids: torch.Tensor, scene_ids: torch.Tensor, yaw: torch.Tensor,
                    scale: torch.Tensor) -> None:
        """``reset_idx``'s reset of the simulator and the histories, with the scenes, yaws and scales [M] given."""
        if not (len(scene_ids) == len(yaw) == len(scale) == len(env_ids)):
            raise ValueError(f"reset placement: {len(env_ids)} envs but {len(scene_ids)} scene ids, {len(yaw)} yaws "
                             f"and {len(scale)} scales")
        self.sim.reset(env_ids, scene_ids=scene_ids.to(torch.int32), yaw=yaw, scale=scale)
        if self.orbit:
            self._update_orbit_frame(env_ids)
        # index_fill_ takes the value as a scalar argument: ``x[ids] = 0`` would copy it to the device and wait
        for buf in (self.episode_length_buf, self.coverage_sum, self.episode_steps, self.collision_count,
                    self.pose_history, *(self.episode_sums[name] for name in self.reward_names)):
            buf.index_fill_(0, env_ids, 0)
        self.prev_coverage[env_ids] = self.sim.coverage[env_ids]
        self.pose_history[env_ids, 0] = self._pose_features(self.sim.poses[env_ids])
        if self.orbit_obs is not None:
            self.pose_world.index_fill_(0, env_ids, 0)
            self.pose_world[env_ids, 0] = self.sim.poses[env_ids]

    def _log_episodes(self, env_ids: torch.Tensor) -> None:
        """Per finished episode: final coverage (the task's CR, ``sim.coverage_metric``) and scanned coverage, AUC
        (mean coverage over its steps), collisions, length, and the reward terms' sums. rsl-rl averages each key over
        all episodes that ended during the iteration."""
        length = self.episode_steps[env_ids].clamp(min=1).float()
        log = self.extras["log"]
        log["Episode/coverage"] = self.sim.coverage[env_ids].clone()
        log["Episode/scanned_coverage"] = self.sim.scanned_coverage[env_ids].clone()
        log["Episode/surface_coverage"] = self.sim.surface_coverage[env_ids].clone()
        log["Episode/auc"] = self.coverage_sum[env_ids] / length
        log["Episode/collisions"] = self.collision_count[env_ids].clone()
        log["Episode/length"] = length
        self._log_episode_rewards(env_ids)

    # --- observations ------------------------------------------------------------------------------------------------
    def compute_observations(self) -> None:
        self._obs_index ^= 1
        obs = self._obs_bufs[self._obs_index]
        if "grid" in obs.keys():
            if self.orbit_obs is not None:
                self.orbit_obs.grid_into(obs["grid"])
            else:
                obs["grid"][:, 0].copy_(self.sim.occupancy_prob)
                if self.cfg.observations.grid_states:
                    self.sim.voxel_states_into(obs["grid"][:, GRID_CHANNELS:])
        if "frames" in obs.keys():
            self.sim.frames_into(obs["frames"])
        if PRIVILEGED_GROUP in obs.keys():
            self.sim.uncovered_into(obs[PRIVILEGED_GROUP])
        if "poses" in obs.keys():
            if self.orbit_obs is not None:
                self.orbit_obs.poses_into(obs["poses"], self.pose_world, self.pose_history[..., 5])
            else:
                obs["poses"].copy_(self.pose_history)

    def get_observations(self) -> TensorDict:
        return self._obs_bufs[self._obs_index]

    # --- reward terms (used when their scale in cfg.rewards.scales is non-zero) ---------------------------------------
    def _reward_coverage(self) -> torch.Tensor:
        """Coverage increase of this step (the paper's r^CR)."""
        return self.sim.coverage - self.prev_coverage

    def _reward_remaining_coverage(self) -> torch.Tensor:
        """Coverage increase of this step / the share uncovered before it (at least ``rewards.remaining_floor``)."""
        left = (1.0 - self.prev_coverage).clamp(min=self.cfg.rewards.remaining_floor)
        return self._reward_coverage() / left

    def _reward_collision(self) -> torch.Tensor:
        """1 on a colliding move (mesh, box or ground)."""
        return self.sim.collided.float()

    def _reward_step(self) -> torch.Tensor:
        """1 for every step past ``rewards.step_penalty_after`` (path efficiency)."""
        return (self.episode_steps > self.cfg.rewards.step_penalty_after).float()

    def _reward_action_bound(self) -> torch.Tensor:
        """sum_i min(max(|a_i| - 1, 0), ACTION_EXCESS_MAX)^2 of the policy's raw action (before clamping; NaN and
        +-inf count 0): with a negative scale it keeps a Gaussian's mean inside the box, where samples still differ
        after clamping."""
        return self.action_excess

    def _reward_completion(self) -> torch.Tensor:
        """1 when the coverage reaches ``rewards.completion_coverage``."""
        return (self.sim.coverage >= self.cfg.rewards.completion_coverage).float()
