"""Simulator: N environments sensing and mapping at once (ray cast, log-odds grid, coverage, collision).

Every buffer is allocated in ``__init__`` and a step is a fixed list of recorded Warp launches over all envs (one
list, and on CUDA optionally one graph, for each slot of the frame ring the step's frame may go into):
collide_pieces -> apply_moves (which also places the cameras; or collide -> place_cameras) -> cast -> [downsample]
-> [integrate_hits] -> integrate_walks -> update_cells -> update_envs (integrate_hits only with
``SimCfg.fuse_hit_marking`` off; by default the cast marks its own hits).
Frames, units and the views are specified in docs/architecture.md.
"""

from __future__ import annotations

import copy
import math
from typing import Sequence

import numpy as np
import torch
import warp as wp

from .kernels import camera, cast_marked, collision, coverage, occupancy, orbit_grid
from .env_ids import env_indices
from .frame_ring import FrameRing
from .kernels.grid import Grid, exact_reciprocal
from .kernels.placement import env_placement
from .kernels.register_cap import register_capped
from .pool import ScenePool, resolve_bvh_constructor, warp_device
from .scenes import Scene
from .sim_config import COVERAGE_METRICS, SimCfg  # noqa: F401  (re-exported)


_ASPECT = 1.0  # image width / height: the images are res x res
COLLISION_LAUNCHES = ("collide", "collide_pieces", "apply_moves")  # the step's launches before the cast


def _vec3(t) -> wp.vec3:
    return wp.vec3(*[float(x) for x in t])


def grid_struct(cfg: SimCfg, l_occ: int = 0) -> Grid:
    """The grid's geometry and log-odds rule as the kernels take it (``kernels.grid.Grid``); ``l_occ`` is the
    occupied threshold in log-odds units (the simulator derives it from ``cfg.occ_threshold``)."""
    g = Grid()
    g.lo = _vec3(cfg.grid_lo)
    g.cell = _vec3((np.asarray(cfg.grid_hi, np.float64) - np.asarray(cfg.grid_lo, np.float64)) / cfg.grid_res)
    g.inv_cell = _vec3([exact_reciprocal(c) for c in g.cell])
    g.res, g.c_free, g.c_occ = int(cfg.grid_res), int(cfg.c_free), int(cfg.c_occ)
    g.l_min, g.l_max, g.l_occ = int(cfg.l_min), int(cfg.l_max), int(l_occ)
    return g


def _no_colors(device) -> camera.SceneColors:
    """A SceneColors of 1-element stand-ins, for grey simulators (``cast_gray`` reads no colour)."""
    c = camera.SceneColors()
    i32 = wp.zeros(1, dtype=wp.int32, device=device)
    c.mode = c.face_offset = c.corner_offset = c.face_texture = c.tex_offset = i32
    c.face_rgb, c.corner_rgb = wp.zeros(1, dtype=wp.vec3, device=device), wp.zeros(1, dtype=wp.vec3, device=device)
    c.corner_uv = wp.zeros(1, dtype=wp.vec2, device=device)
    c.tex_size = wp.ones(1, dtype=wp.vec2i, device=device)
    c.texels = wp.zeros(3, dtype=wp.uint8, device=device)
    return c


def _groups_of_4_fit(a: wp.array) -> bool:
    """Whether the rows of the 2D 4-byte array ``a`` can be read as 16-byte groups of 4 elements."""
    return a.shape[1] % 4 == 0 and a.strides[1] == 4 and a.strides[0] % 16 == 0 and a.ptr % 16 == 0


def _groups_of_4(a: wp.array, dtype) -> wp.array:
    """The [N, M] array ``a`` viewed as [N, M / 4] of the 4-vector ``dtype`` (no copy; ``_groups_of_4_fit``)."""
    return wp.array(ptr=a.ptr, dtype=dtype, shape=(a.shape[0], a.shape[1] // 4), strides=(a.strides[0], 16),
                    device=a.device)


class Simulator:
    """N environments, each a placed scene of the pool with its own camera, frames, grid and coverage.

    Args:
        scenes: the scenes (uploaded once), or a ``ScenePool`` to share with another simulator.
        num_envs: N.
        cfg: ``SimCfg``.
        device: Warp device ("cpu", "cuda", "cuda:0"), or a ``torch.device``.

    Attributes are zero-copy torch views on ``self.device`` (see docs/architecture.md): ``poses``, ``depth``,
    ``gray``, ``rgb`` (``cfg.color = "rgb"`` only: [N, 3, H, W]; these two are a frame-ring slot when res == obs_res,
    so read them anew after each step), ``log_odds``, ``occupancy_coverage``,
    ``scanned_coverage``, ``coverage`` (one of the two, per ``cfg.coverage_metric``), ``surface_coverage``,
    ``collided``, ``scene_ids``; ``frames`` ([N, K, H, W] grey, or with ``cfg.color = "rgb"`` [N, 3 K, H, W]: slot
    k is channels 3 k .. 3 k + 2) is put in order on access, or by ``frames_into``. The optional views ``hits`` and
    ``occupancy_prob`` exist when asked for in the config (``store_hits``, ``store_occupancy_prob``: allocated here,
    kept current by every ``reset``/``step``); ``bind_occupancy_prob`` makes the step write the probability into a
    caller's buffer instead. ``gt_mask`` and ``voxel_class`` are computed from the state on access.
    """

    def __init__(self, scenes: Sequence[Scene] | ScenePool, num_envs: int, cfg: SimCfg | None = None,
                 device: str = "cpu"):
        # a copy: the buffers are sized from it, so a later change to the caller's cfg must not show here
        self.cfg = cfg = SimCfg() if cfg is None else copy.deepcopy(cfg)
        cfg.validate()
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.device = warp_device(device)
        if isinstance(scenes, ScenePool):
            if scenes.device != self.device:
                raise ValueError(f"ScenePool is on {scenes.device}, simulator on {self.device}")
            bvh = (resolve_bvh_constructor(cfg.bvh_constructor, self.device), cfg.bvh_leaf_size)
            if (cfg.bvh_constructor, cfg.bvh_leaf_size) != (None, None) and bvh != scenes.bvh:
                raise ValueError(f"SimCfg's BVH (constructor, leaf size) {bvh} differs from the shared ScenePool's "
                                 f"{scenes.bvh}")
            self.pool = scenes
        else:
            self.pool = ScenePool(scenes, self.device, cfg.bvh_constructor, cfg.bvh_leaf_size)
        self.num_envs = n = int(num_envs)
        self.torch_device = torch.device(wp.device_to_torch(self.device))
        self._cuda = self.device.is_cuda
        self._chunks = 64 if self._cuda else 4

        r, o, k, gr = cfg.res, cfg.obs_res, cfg.num_frames, cfg.grid_res
        self._image_in_frames = cfg.res == cfg.obs_res
        self._rgb_mode = cfg.color == "rgb"
        ch = 3 if self._rgb_mode else 1  # channels of a frame
        self._tan_half = math.tan(math.radians(cfg.fov_deg) / 2.0)
        self._rays_res = cfg.rays_res()
        self._l_occ = cfg.occupied_level()
        self._grid = grid_struct(cfg, self._l_occ)

        self._per_env: dict[str, wp.array] = {}
        f32, i32 = wp.float32, wp.int32
        self._poses = self._alloc("poses", (5,), f32)
        self._target = self._alloc("target", (5,), f32)
        self._scene_ids = self._alloc("scene_ids", (), i32)
        self._env_yaw = self._alloc("env_yaw", (), f32)
        self._env_trans = self._alloc("env_trans", (), wp.vec3)
        self._env_scale = self._alloc("env_scale", (), f32)
        self._cams = self._alloc("cams", (9,), wp.vec3)  # camera frames, see kernels.camera.place_cameras
        self._depth = self._alloc("depth", (r, r), f32)
        self._frames = self._alloc("frames", (k * ch, o, o), f32)  # the frame ring (frame_ring)
        gray_in_frames = self._image_in_frames and not self._rgb_mode
        self._gray = self._alloc("gray", (r, r), f32) if not gray_in_frames else None
        self._rgb = self._alloc("rgb", (3, r, r), f32) if self._rgb_mode and not self._image_in_frames else None
        self._log_odds = self._alloc("log_odds", (gr, gr, gr), i32)
        self._gt_bits = self._alloc("gt_bits", ((gr**3 + 31) // 32,), i32)
        self._scan_bits = self._alloc("scan_bits", ((gr**3 + 31) // 32,), i32)
        self._seen_bits = self._alloc("seen_bits", ((self.pool.max_fine + 31) // 32 or 1,), i32)
        self._gt_count = self._alloc("gt_count", (), i32)
        self._seen_count = self._alloc("seen_count", (), i32)
        self._occ_count = self._alloc("occ_count", (), i32)
        self._scan_count = self._alloc("scan_count", (), i32)
        self._occupancy_coverage = self._alloc("occupancy_coverage", (), f32)
        self._scanned_coverage = self._alloc("scanned_coverage", (), f32)
        self._surface_coverage = self._alloc("surface_coverage", (), f32)
        self._collided = self._alloc("collided", (), i32)
        # collide_pieces' per-env flag, cleared by apply_moves (none for the one-thread collide)
        self._move_hit = self._alloc("move_hit", (), i32) if cfg.collision_pieces > 1 else None
        kv = cfg.move_waypoints  # the moves' waypoints (none: a 1 x 1 placeholder the collide kernel never reads)
        self._via = self._alloc("via", (kv,), wp.vec3) if kv else wp.zeros((1, 1), dtype=wp.vec3, device=self.device)
        self._mask = self._alloc("mask", (), i32)
        self._ones = self._alloc("ones", (), i32)
        self._ones.fill_(1)
        self._scene_ids.assign(np.arange(n, dtype=np.int32) % len(self.pool))
        self._env_scale.fill_(1.0)
        # flattened [N, M] views for the per-env clears and counts
        self._log_odds_2d = self._log_odds.reshape((n, gr**3))
        self._frames_2d = self._frames.reshape((n, k * ch * o * o))
        self._ring = FrameRing(self._frames, k, ch)
        self._hits = self._alloc("hits", (r, r), wp.vec3) if cfg.store_hits else None
        self._hits_t = wp.to_torch(self._hits) if cfg.store_hits else None
        self._kernel_args()
        self._occupancy_prob_t = None
        self._uncovered_views = {}  # uncovered_into: the Warp view of each output buffer, by its data pointer
        if cfg.store_occupancy_prob:
            self._set_occupancy_prob(wp.to_torch(self._alloc("occupancy_prob", (gr, gr, gr), f32)))

        t = wp.to_torch
        self.poses = t(self._poses)
        self._target_t = t(self._target)
        self.via = t(self._via) if kv else None  # [N, K, 3] the step's waypoints (see step)
        if kv:  # straight-segment waypoints for a step given none: fractions k / (K + 1), and a scratch difference
            frac = torch.arange(1, kv + 1, dtype=torch.float32, device=self.torch_device) / (kv + 1)
            self._via_frac = frac[None, :, None]
            self._via_delta = torch.zeros(n, 1, 3, dtype=torch.float32, device=self.torch_device)
        self.scene_ids = t(self._scene_ids)
        self.env_yaw = t(self._env_yaw)
        self.env_translation = t(self._env_trans)
        self.env_scale = t(self._env_scale)
        self.depth = t(self._depth)
        # the newest image for each slot of the ring that may hold it (the same view for all when it has its own)
        slots = [self._ring.slot_view(e) for e in range(k)]
        self._gray_views = [v[:, 0] for v in slots] if gray_in_frames else [t(self._gray)] * k
        self._rgb_views = [None] * k
        if self._rgb_mode:
            self._rgb_views = slots if self._image_in_frames else [t(self._rgb)] * k
        self.log_odds = t(self._log_odds)
        self.occupancy_coverage = t(self._occupancy_coverage)
        self.scanned_coverage = t(self._scanned_coverage)
        self.coverage = self.scanned_coverage if cfg.coverage_metric == "scanned" else self.occupancy_coverage
        self.surface_coverage = t(self._surface_coverage)
        self.collided = t(self._collided)
        self.gt_count = t(self._gt_count)
        self._mask_t = t(self._mask)
        self._all_ids = torch.arange(n, device=self.torch_device)
        self._initial_pose = torch.tensor(cfg.initial_pose, dtype=torch.float32, device=self.torch_device)

        self._graphs = None
        self._build_commands()
        self.reset()

    # ------------------------------------------------------------------ buffers and launches
    def _kernel_args(self) -> None:
        """The kernels' argument structs over the buffers (the optional outputs off until set)."""
        cfg, dev = self.cfg, self.device
        self._placement = env_placement(self._scene_ids, self._env_yaw, self._env_trans, self._env_scale)
        self._collision_rule = collision.collision_rule(cfg.collision_radius, cfg.collision_substep, cfg.pose_lo,
                                                        cfg.pose_hi, cfg.collision_pieces)
        im = camera.Images()
        im.depth, im.frames = self._depth, self._frames
        im.gray = self._gray if self._gray is not None else wp.zeros((1, 1, 1), dtype=wp.float32, device=dev)
        im.rgb = self._rgb if self._rgb is not None else wp.zeros((1, 1, 1, 1), dtype=wp.float32, device=dev)
        im.hits = self._hits if self._hits is not None else wp.zeros((1, 1, 1), dtype=wp.vec3, device=dev)
        im.image_in_frames = int(self._image_in_frames)
        im.write_hits = int(self._hits is not None)
        im.pixel_tiles = int(self.cfg.cast_tiles)
        self._images = []  # one for each slot of the ring the newest frame may go into
        for e in range(cfg.num_frames):
            self._images.append(camera.struct_copy(im, camera.Images))
            self._images[-1].frame_first = self._ring.first(e)
        self._colors = self.pool.colors if self._rgb_mode else _no_colors(dev)
        blocks = self._ray_blocks = occupancy.RayBlocks()
        blocks.rays_res, blocks.far = self._rays_res, float(cfg.far)
        blocks.integrate_misses, blocks.weight_free = int(cfg.integrate_misses), int(cfg.integrate_weight_free)
        blocks.rays = occupancy.block_rays(cfg.res, cfg.res, self._rays_res, dev)
        scan = self._scan_marks = coverage.ScanMarks()
        scan.scan_bits = self._scan_bits
        seen = self._surface_marks = coverage.SurfaceMarks()
        seen.mark, seen.scene_ids, seen.fine = 1, self._scene_ids, self.pool.fine_lookup
        seen.seen_bits = self._seen_bits
        marks = self._hit_marks = cast_marked.HitMarks()
        marks.grid, marks.log_odds, marks.add_occ = self._grid, self._log_odds_2d, int(self._rays_res < cfg.res)
        marks.scan, marks.seen = scan, seen
        c = self._counts = coverage.CoverageCounts()
        c.gt, c.seen, c.occ, c.scan = self._gt_count, self._seen_count, self._occ_count, self._scan_count
        c.occupancy, c.scanned, c.surface = self._occupancy_coverage, self._scanned_coverage, self._surface_coverage
        lut = np.arange(cfg.l_min, cfg.l_max + 1, dtype=np.float64) * cfg.logodds_unit
        prob = self._prob_out = coverage.OccupancyProb()
        prob.write, prob.prob = 0, wp.zeros((1, 1), dtype=wp.float32, device=dev)
        self._no_prob4 = wp.zeros((1, 1), dtype=wp.vec4, device=dev)  # update_cells_x4's when none is written
        prob.lut = wp.array((1.0 / (1.0 + np.exp(-lut))).astype(np.float32), device=dev)

    def _alloc(self, name: str, shape: tuple, dtype) -> wp.array:
        a = wp.zeros((self.num_envs, *shape), dtype=dtype, device=self.device)
        self._per_env[name] = a
        return a

    def bytes_per_env(self) -> float:
        """Device bytes of all per-env buffers allocated so far, divided by N (the pool is shared, not counted)."""
        return sum(a.capacity for a in self._per_env.values()) / self.num_envs

    def bytes_per_env_by_buffer(self) -> dict[str, float]:
        """``bytes_per_env`` broken down by buffer name (largest first)."""
        b = {k: a.capacity / self.num_envs for k, a in self._per_env.items()}
        return dict(sorted(b.items(), key=lambda kv: -kv[1]))

    def _launch(self, kernel, dim, inputs):
        return wp.launch(kernel, dim=dim, inputs=inputs, device=self.device, record_cmd=True)

    def _render_commands(self, active: wp.array, images: camera.Images, place: bool = True) -> list:
        """(name, Launch) of place_cameras (with ``place``; ``apply_moves`` places them in the step), cast,
        downsample, integrate_hits, integrate_walks, update_cells, update_envs for the envs in ``active``, the images
        into ``images`` (its ``frame_first``: the newest frame's slot)."""
        cfg, n, pool = self.cfg, self.num_envs, self.pool
        res = cfg.res
        fused = cfg.fuse_hit_marking
        if fused:
            cast = cast_marked.cast_rgb_marked if self._rgb_mode else cast_marked.cast_gray_marked
        else:
            cast = camera.cast_rgb if self._rgb_mode else camera.cast_gray
        cast = register_capped(cast, cfg.cast_max_registers)
        cmds = []
        if place:
            cmds.append(("place_cameras", self._launch(camera.place_cameras, n, [active, self._poses, *self._rig()])))
        cmds.append(("cast", self._launch(cast, (n, camera.cast_threads(res, res, cfg.cast_tiles)),
                                          self._cast_inputs(active, images) + ([self._hit_marks] if fused else []))))
        if not self._image_in_frames:
            image = self._rgb if self._rgb_mode else self._gray.reshape((n, 1, res, res))
            cmds.append(("downsample", self._launch(camera.downsample, (n, cfg.obs_res, cfg.obs_res),
                                                    [active, image, self._frames, images.frame_first])))
        rr = self._rays_res
        grid_args = [active, self._cams, self._depth, self._ray_blocks, self._grid, self._log_odds_2d]
        marks = [self._scan_marks, self._surface_marks]
        if not fused:
            cmds.append(("integrate_hits", self._launch(occupancy.integrate_hits, (n, rr, rr), grid_args + marks)))
        walks = register_capped(occupancy.integrate_walks, cfg.walk_max_registers)
        cmds.append(("integrate_walks", self._launch(walks, n * rr * rr, grid_args)))
        cmds.append(("update_cells", self._update_cells_launch(active)))
        cmds.append(("update_envs", self._launch(coverage.update_envs, n, [
            active, self._scene_ids, pool.fine_offset, self._counts])))
        return cmds

    def _update_cells_launch(self, active: wp.array):
        """``coverage.update_cells_x4`` (16-byte groups of 4 cells) when R^3 is a multiple of 4 and the probability
        buffer's rows are 16-byte aligned, else ``update_cells``: the same clamp, probabilities and counts."""
        n, prob = self.num_envs, self._prob_out
        counts = [self._gt_bits, self._scan_bits, self._seen_bits, self._grid, self._chunks, self._counts]
        if not _groups_of_4_fit(self._log_odds_2d) or (prob.write and not _groups_of_4_fit(prob.prob)):
            return self._launch(coverage.update_cells, (n, self._chunks), [active, self._log_odds_2d, *counts, prob])
        out4 = coverage.OccupancyProb4()  # views into buffers the simulator (or the bound tensor) owns
        out4.write, out4.lut = prob.write, prob.lut
        out4.prob = _groups_of_4(prob.prob, wp.vec4) if prob.write else self._no_prob4
        update = register_capped(coverage.update_cells_x4, coverage.UPDATE_CELLS_MAX_REGISTERS)
        return self._launch(update, (n, self._chunks), [
            active, _groups_of_4(self._log_odds_2d, wp.vec4i), *counts, out4])

    def _cast_inputs(self, active: wp.array, images: camera.Images) -> list:
        """The arguments of ``camera.cast_gray`` / ``cast_rgb`` writing into ``images`` (the marked casts take
        ``self._hit_marks`` after them)."""
        pool, cfg = self.pool, self.cfg
        return [active, self._cams, self._scene_ids, pool.mesh_ids, pool.face_albedo, pool.face_normal,
                pool.face_offset, self._colors, float(cfg.far), float(cfg.ambient), images]

    def _collision_commands(self, rule: collision.CollisionRule, hit: wp.array | None) -> list:
        """(name, Launch) of the move's test under ``rule``: ``collide_pieces`` (a thread a piece, raising ``hit``)
        then ``apply_moves``, or with ``hit`` None the one-thread-a-move ``collide``."""
        cfg, n, pool = self.cfg, self.num_envs, self.pool
        kv, reject = int(cfg.move_waypoints), int(cfg.reject_colliding)
        if hit is None:
            return [("collide", self._launch(collision.collide, n, [
                self._ones, self._target, self._placement, pool.mesh_ids, rule, reject, self._via, kv, self._poses,
                self._collided]))]
        return [("collide_pieces", self._launch(collision.collide_pieces, (n, (kv + 1) * rule.pieces), [
                    self._ones, self._target, self._placement, pool.mesh_ids, rule, self._via, kv, self._poses, hit])),
                ("apply_moves", self._launch(collision.apply_moves, n, [
                    self._ones, self._target, reject, hit, self._poses, self._collided, *self._rig()]))]

    def _rig(self) -> list:
        """The arguments after the poses of ``camera.place_camera``: how a pose becomes a camera frame."""
        return [self._placement, self._tan_half, _ASPECT, _vec3(self.cfg.light_pos), self._cams]

    def _build_commands(self) -> None:
        """The step's and the reset's launches, one list of each for every slot of the ring the frame goes into."""
        cfg, n, pool = self.cfg, self.num_envs, self.pool
        moves = self._collision_commands(self._collision_rule, self._move_hit)
        placed = self._move_hit is not None  # apply_moves places the cameras; collide does not
        self._step_cmds_of = [moves + self._render_commands(self._ones, im, not placed) for im in self._images]
        m = self._mask
        clears = [
            ("clear_envs", self._launch(coverage.clear_envs, n, [m, self._counts, self._collided])),
            ("clear_grid", self._launch(occupancy.clear_grid, self._log_odds_2d.shape, [m, self._log_odds_2d])),
            ("clear_gt", self._launch(coverage.clear_bits, self._gt_bits.shape, [m, self._gt_bits])),
            ("clear_seen", self._launch(coverage.clear_bits, self._seen_bits.shape, [m, self._seen_bits])),
            ("clear_scan", self._launch(coverage.clear_bits, self._scan_bits.shape, [m, self._scan_bits])),
            ("clear_frames", self._launch(camera.clear_frames, self._frames_2d.shape, [m, self._frames_2d])),
            ("mark_gt", self._launch(coverage.mark_gt, (n, 4 * self._chunks), [
                m, self._placement, pool.surf_points, pool.surf_offset, self._grid, 4 * self._chunks, self._gt_bits,
                self._gt_count])),
        ]
        self._reset_cmds_of = [clears + self._render_commands(m, im) for im in self._images]
        if self._graphs is not None or (self._cuda and cfg.use_graph):
            self.capture_graph()

    @property
    def _step_cmds(self) -> list:
        """(name, Launch) of the step, the frame into the ring's slot that is now the newest."""
        return self._step_cmds_of[self._ring.newest]

    def capture_graph(self) -> None:
        """Capture the step's launches as graphs (``wp.ScopedCapture``, one for each slot the frame goes into)
        replayed by ``step``. Called automatically on CUDA when ``cfg.use_graph``; on CPU it is optional (Warp replays
        CPU graphs too)."""
        self._graphs = []
        for cmds in self._step_cmds_of:
            with wp.ScopedCapture(device=self.device, force_module_load=False) as cap:
                for _, cmd in cmds:
                    cmd.launch()
            self._graphs.append(cap.graph)

    def release_graph(self) -> None:
        """Go back to launching the step's kernels one by one."""
        self._graphs = None

    # ------------------------------------------------------------------ optional and derived views
    def _refresh_derived(self) -> None:
        """Recompute the optional views from the current state (after binding or after load_state)."""
        if self._hits is not None:
            wp.launch(camera.backproject, self._depth.shape, [self._cams, self._depth, self._hits], device=self.device)
        if self._occupancy_prob_t is not None:
            for name, cmd in self._step_cmds:
                if name in ("update_cells", "update_envs"):
                    cmd.launch()

    @property
    def hits(self) -> torch.Tensor:
        """[N, H, W, 3] f32 world points of the pixels (the scanned points where depth < far); needs
        ``SimCfg.store_hits``."""
        if self._hits_t is None:
            raise AttributeError("Simulator.hits is off: build the simulator with SimCfg(store_hits=True)")
        return self._hits_t

    @property
    def rgb(self) -> torch.Tensor:
        """[N, 3, H, W] f32 in [0, 1]: the RGB image (surface colour x Lambert, 0 on a miss); needs
        ``SimCfg.color = "rgb"``. At res == obs_res it is the newest frame, ``frames[:, :3]``: a view of the ring
        slot the last step wrote, so read it anew after a step."""
        rgb = self._rgb_views[self._ring.newest]
        if rgb is None:
            raise AttributeError('Simulator.rgb is off: build the simulator with SimCfg(color="rgb")')
        return rgb

    @property
    def frames(self) -> torch.Tensor:
        """[N, K, H, W] grey (or [N, 3 K, H, W] RGB) frames, slot 0 the newest (RGB: channels 3 k .. 3 k + 2 are
        slot k). A new tensor: the ring writes each frame once (``frame_ring``), so the order is made here; in a
        loop, ``frames_into`` fills a buffer of the caller's without allocating."""
        return self._ring.frames_into(torch.empty_like(self._ring.buffer))

    def frames_into(self, out: torch.Tensor) -> torch.Tensor:
        """Copy ``frames`` into ``out`` (the same shape, on ``self.device``; e.g. the policy's observation) without
        allocating; returns ``out``."""
        return self._ring.frames_into(out)

    @property
    def gray(self) -> torch.Tensor:
        """[N, H, W] f32: the grey image (albedo x Lambert, 0 on a miss); at res == obs_res in grey mode the newest
        frame, ``frames[:, 0]``: a view of the ring slot the last step wrote, so read it anew after a step."""
        return self._gray_views[self._ring.newest]

    @property
    def voxel_class(self) -> torch.Tensor:
        """[N, R, R, R] i32: 0 unknown, 1 free, 2 occupied. Derived from ``log_odds`` on each access (a new tensor,
        not a view: no buffer of its own and no work in the step)."""
        lo = self.log_odds
        return torch.where(lo > self._l_occ, 2, (lo != 0).to(torch.int32)).to(torch.int32)

    def voxel_states_into(self, out: torch.Tensor) -> torch.Tensor:
        """``voxel_class`` one-hot into ``out`` [N, 3, R, R, R] (any float dtype and strides, e.g. channels of an
        observation buffer): channel 0 unknown, 1 free, 2 occupied; in place, no allocation. Returns ``out``."""
        lo = self.log_odds
        unknown, free, occupied = out.unbind(1)
        torch.eq(lo, 0, out=unknown)
        torch.gt(lo, self._l_occ, out=occupied)
        free.fill_(1.0).sub_(unknown).sub_(occupied)
        return out

    def uncovered_into(self, out: torch.Tensor) -> torch.Tensor:
        """The ground truth's cells still to cover into ``out`` [N, 2, R, R, R] uint8 (contiguous, e.g. a critic's
        privileged observation): channel 0 the ground-truth cells the task's coverage has not counted yet, 1 every
        ground-truth cell (``kernels.coverage.uncovered_cells``). In place; the Warp view of each ``out`` is made once.
        Returns ``out``."""
        n, r = self.num_envs, int(self.cfg.grid_res)
        view = self._uncovered_views.get(out.data_ptr())
        if view is None:
            if out.dtype != torch.uint8 or not out.is_contiguous() or tuple(out.shape) != (n, 2, r, r, r):
                raise ValueError(f"uncovered_into needs a contiguous uint8 buffer of shape {[n, 2, r, r, r]}, got "
                                 f"{out.dtype} {list(out.shape)}")
            view = self._uncovered_views[out.data_ptr()] = wp.from_torch(out.view(n, 2, -1))
        wp.launch(coverage.uncovered_cells, dim=(n, r**3), device=self.device,
                  inputs=[self._gt_bits, self._scan_bits, self._log_odds_2d, self._grid,
                          int(self.cfg.coverage_metric == "scanned")], outputs=[view])
        return out

    def grid_view(self) -> orbit_grid.GridView:
        """The world grid as ``kernels.orbit_grid`` reads it: its geometry, log-odds, probability table and the
        camera poses (views of this simulator's own buffers: build it once, it stays current)."""
        view = orbit_grid.GridView()
        view.grid, view.log_odds, view.prob_lut, view.poses = self._grid, self._log_odds_2d, self._prob_out.lut, \
            self._poses
        return view

    @property
    def occupancy_prob(self) -> torch.Tensor:
        """[N, R, R, R] f32: sigmoid(log_odds * logodds_unit), written by every step into the simulator's own buffer
        (``SimCfg.store_occupancy_prob``) or into the one bound with ``bind_occupancy_prob``."""
        if self._occupancy_prob_t is None:
            raise AttributeError("Simulator.occupancy_prob is off: build the simulator with "
                                 "SimCfg(store_occupancy_prob=True) or bind a buffer with bind_occupancy_prob")
        return self._occupancy_prob_t

    def _set_occupancy_prob(self, out: torch.Tensor) -> None:
        self._occupancy_prob_t = out
        self._prob_out.write = 1
        self._prob_out.prob = wp.from_torch(out.view(self.num_envs, -1), dtype=wp.float32)

    def bind_occupancy_prob(self, out: torch.Tensor) -> None:
        """Make every later ``reset`` / ``step`` write the occupancy probability straight into ``out`` (float32
        [N, R, R, R] on ``self.device`` whose [R, R, R] part is contiguous, any stride between envs, e.g. the
        channel view ``obs_grid[:, 0]`` of an observation buffer [N, C, R, R, R]) instead of a buffer of the
        simulator's own (which is freed and no longer counted in ``bytes_per_env``). ``out`` is filled with the
        current state at once, the step graph is re-captured, and ``occupancy_prob`` returns ``out`` from now on.
        Keep ``out`` alive while bound."""
        g = self.cfg.grid_res
        want = (self.num_envs, g, g, g)
        if not isinstance(out, torch.Tensor):
            raise TypeError(f"bind_occupancy_prob needs a torch.Tensor, got {type(out).__name__}")
        if tuple(out.shape) != want:
            raise ValueError(f"bind_occupancy_prob: out must have shape {list(want)} [N, R, R, R], "
                             f"got {list(out.shape)}")
        if out.dtype != torch.float32:
            raise ValueError(f"bind_occupancy_prob: out must be float32, got {out.dtype}")
        if out.device != self.torch_device:
            raise ValueError(f"bind_occupancy_prob: out is on {out.device}, the simulator on {self.torch_device}")
        try:
            out.view(self.num_envs, -1)
        except RuntimeError:
            raise ValueError("bind_occupancy_prob: out's [R, R, R] part must be contiguous (a channel view such as "
                             f"obs_grid[:, 0] is), got strides {out.stride()}") from None
        self._per_env.pop("occupancy_prob", None)
        self._set_occupancy_prob(out)
        self._build_commands()
        self._refresh_derived()

    @property
    def gt_mask(self) -> torch.Tensor:
        """[N, R, R, R] i32: 1 on ground-truth surface cells. Expanded from the bit set on each access (a new tensor:
        no buffer and no step work)."""
        g = self.cfg.grid_res
        cell = torch.arange(g**3, device=self.torch_device)  # bit k of word w is cell 32 w + k
        bits = wp.to_torch(self._gt_bits)[:, cell >> 5] >> (cell & 31)
        return (bits & 1).to(torch.int32).view(self.num_envs, g, g, g)

    @property
    def scenes(self) -> list[Scene]:
        return self.pool.scenes

    def seen_fine_voxels(self, env: int) -> np.ndarray:
        """Sorted fine voxel keys (of the env's scene lattice) hit since the env's reset. Host copy, for inspection."""
        bits = self._seen_bits.numpy()[env].view(np.uint32)
        idx = np.nonzero((bits[:, None] >> np.arange(32, dtype=np.uint32)) & 1)
        k = idx[0] * 32 + idx[1]
        keys = self.pool.fine_keys_ranked[int(self._scene_ids.numpy()[env])]
        return np.sort(keys[k[k < len(keys)]])

    # ------------------------------------------------------------------ reset / step
    def _ids(self, env_ids, num_envs: int | None = None, name: str = "env_ids") -> torch.Tensor:
        """``env_ids`` as 1-D long indices on the device (None = all; ``env_ids.env_indices``: integer indices or a
        bool mask of ``num_envs``, default N; indices in a tensor on the device checked there by an assert)."""
        if env_ids is None:
            return self._all_ids
        return env_indices(env_ids, self.num_envs if num_envs is None else num_envs, self.torch_device, name)

    def _per_env_values(self, value, ids, default, dtype, width=None, name="value") -> torch.Tensor:
        """``value`` (or ``default``: a scalar or a device tensor) broadcast to [len(ids)] or [len(ids), width];
        ValueError naming ``name`` where it does not broadcast."""
        shape = (len(ids),) if width is None else (len(ids), width)
        if value is None and not isinstance(default, torch.Tensor):  # a fill: no host-to-device copy
            return torch.full(shape, default, dtype=dtype, device=self.torch_device)
        v = torch.as_tensor(default if value is None else value, dtype=dtype, device=self.torch_device)
        try:
            return v.expand(shape) if v.shape != shape else v
        except RuntimeError:
            raise ValueError(f"reset: {name} of shape {list(v.shape)} does not broadcast to {list(shape)} "
                             f"({len(ids)} envs)") from None

    def _scene_id_values(self, scene_ids, ids) -> torch.Tensor:
        """The scene indices for ``ids``, checked: integers (ValueError), in range in a tensor on the simulator's
        device by an assert there (no wait for the device: a RuntimeError on the CPU, a device-side assert on CUDA),
        anything else on the host (ValueError)."""
        on_device = isinstance(scene_ids, torch.Tensor) and scene_ids.device == self.torch_device
        host = scene_ids if on_device else torch.as_tensor(scene_ids)
        if host.dtype == torch.bool or host.dtype.is_floating_point or host.dtype.is_complex:
            raise ValueError(f"scene_ids must be integer scene indices, got dtype {host.dtype}")
        if not on_device and host.numel() and (int(host.min()) < 0 or int(host.max()) >= len(self.pool)):
            raise ValueError(f"scene_ids must be in [0, {len(self.pool)})")
        sid = self._per_env_values(host, ids, 0, torch.int32, name="scene_ids")
        if on_device:
            torch._assert_async(((sid >= 0) & (sid < len(self.pool))).all(), "scene_ids out of range")
        return sid

    def reset(self, env_ids=None, scene_ids=None, yaw=None, scale=None, poses=None, translation=None) -> None:
        """Start new episodes in ``env_ids`` (long indices or a bool mask of N, None = all): clear grid, frames, seen
        flags and coverage; set the scene index (default: keep), yaw [rad] (default 0), scale (default 1),
        translation [3] (default 0), compute the ground-truth cells, set the pose [5] (default ``cfg.initial_pose``)
        and render + integrate the first view. Values broadcast over the envs; all are checked before any is set,
        so a refused reset (ValueError) leaves every env as it was."""
        ids = self._ids(env_ids)
        if ids.numel() == 0:
            return
        sid = None if scene_ids is None else self._scene_id_values(scene_ids, ids)
        values = ((self.env_yaw, self._per_env_values(yaw, ids, 0.0, torch.float32, name="yaw")),
                  (self.env_scale, self._per_env_values(scale, ids, 1.0, torch.float32, name="scale")),
                  (self.env_translation, self._per_env_values(translation, ids, 0.0, torch.float32, 3, "translation")),
                  (self.poses, self._per_env_values(poses, ids, self._initial_pose, torch.float32, 5, "poses")))
        if sid is not None:
            self.scene_ids[ids] = sid
        for dst, value in values:
            dst[ids] = value
        self._mask_t.zero_()
        self._mask_t.index_fill_(0, ids, 1)
        for _, cmd in self._reset_cmds_of[self._ring.newest]:  # the first view into the newest slot, as it is
            cmd.launch()

    def step(self, poses: torch.Tensor, via: torch.Tensor | None = None) -> None:
        """Move every env to ``poses`` [N, 5] (collision-checked), then cast, integrate, update coverage and the
        frames. With ``cfg.move_waypoints`` = K > 0 a move passes through ``via`` [N, K, 3] (world metres; None:
        along the straight segment). Launches only: no allocation, no host sync."""
        if tuple(poses.shape) != (self.num_envs, 5):
            raise ValueError(f"poses must be [{self.num_envs}, 5], got {tuple(poses.shape)}")
        k = self.cfg.move_waypoints
        if via is not None and (not k or tuple(via.shape) != (self.num_envs, k, 3)):
            raise ValueError(f"via must be [{self.num_envs}, {k}, 3] (SimCfg.move_waypoints = {k}), got "
                             f"{tuple(via.shape)}")
        if k:
            if via is None:  # along the segment from the current positions
                torch.sub(poses[:, None, :3], self.poses[:, None, :3], out=self._via_delta)
                torch.addcmul(self.poses[:, None, :3], self._via_frac, self._via_delta, out=self.via)
            else:
                self.via.copy_(via)
        self._target_t.copy_(poses)
        entry = self._ring.advance()
        if self._graphs is not None:
            wp.capture_launch(self._graphs[entry])
        else:
            for _, cmd in self._step_cmds_of[entry]:
                cmd.launch()

    def load_state(self, src: Simulator, src_env_ids) -> None:
        """Copy the per-env state (scene, transform, pose, grid, ground truth, seen flags, scanned cells, coverage,
        frames; depth, gray and rgb too when both have the same ``res``) of ``src``'s envs ``src_env_ids`` (len ==
        self.num_envs) into this simulator's envs. Both must hold the same scenes and equal obs_res, num_frames,
        color and grid config."""
        ids = self._ids(src_env_ids, src.num_envs, "src_env_ids")
        if ids.numel() != self.num_envs:
            raise ValueError(f"need {self.num_envs} source env ids, got {ids.numel()}")
        if src.pool is not self.pool and [s.name for s in src.pool.scenes] != [s.name for s in self.pool.scenes]:
            raise ValueError("load_state needs simulators over the same scenes (share the ScenePool)")
        keys = ("obs_res", "num_frames", "grid_res", "grid_lo", "grid_hi", "color")
        if any(tuple(np.atleast_1d(getattr(self.cfg, k))) != tuple(np.atleast_1d(getattr(src.cfg, k))) for k in keys):
            raise ValueError(f"load_state needs equal {keys} in both configs")
        if self._seen_bits.shape[1] != src._seen_bits.shape[1]:
            raise ValueError("load_state needs simulators over the same scenes (share the ScenePool)")
        ids = ids.to(src.torch_device)
        self._ring.load(src._ring, ids)
        names = ["poses", "scene_ids", "env_yaw", "env_trans", "env_scale", "cams", "log_odds", "gt_bits",
                 "seen_bits", "scan_bits", "gt_count", "occupancy_coverage", "scanned_coverage", "surface_coverage",
                 "collided"]
        if self.cfg.res == src.cfg.res:  # the images only when they have the same size
            names += ["depth", "gray", "rgb"]
        for name in names:
            if name in self._per_env and name in src._per_env:
                dst = wp.to_torch(self._per_env[name])
                dst.copy_(wp.to_torch(src._per_env[name])[ids])
        self._refresh_derived()
