"""``SimCfg``: the simulator's configuration (sensing, mapping, collision, optional buffers).

A config module: it imports the standard library only, so that task configs and tools that never build a simulator
(``gennbv_warp.tasks.config``, ``gennbv_warp.bench_update``) load without Warp. ``gennbv_warp.simulator`` re-exports
``SimCfg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


COVERAGE_METRICS = ("occupancy", "scanned")
COLORS = ("gray", "rgb")
BVH_CONSTRUCTORS = ("sah", "median", "lbvh", "cubql")


@dataclass
class SimCfg:
    """Sensing and mapping configuration. Metres, radians (except ``fov_deg``)."""

    res: int = 64  # camera image is res x res
    fov_deg: float = 90.0  # vertical field of view
    far: float = 40.0  # depth of a miss; hits beyond are misses
    obs_res: int = 64  # frames (policy input) are obs_res x obs_res box-filtered images
    # "gray": the grey image (Lambert x the faces' grey albedo) and grey frames [N, K, obs, obs]; "rgb": also the RGB
    # image ``Simulator.rgb`` [N, 3, res, res] (Lambert x the scenes' face / vertex / texture colour), and the frames
    # are RGB [N, 3 K, obs, obs] (slot k is channels 3 k .. 3 k + 2).
    color: str = "gray"
    num_frames: int = 2  # K frames kept, slot 0 the newest
    grid_res: int = 20  # R cells per axis
    grid_lo: tuple = (-10.0, -10.0, 0.0)
    grid_hi: tuple = (10.0, 10.0, 10.0)
    logodds_unit: float = 0.05  # nats per int32 log-odds unit
    c_free: int = -1  # added to each cell a ray passes before its end cell
    c_occ: int = 20  # added to the end cell (the paper's ratio 20)
    l_min: int = -100
    l_max: int = 100
    occ_threshold: float = 0.5  # occupied: probability > threshold
    # What ``Simulator.coverage`` (the CR of rewards, completion and greedy) means: "occupancy" = occupied
    # ground-truth cells / ground-truth cells (the paper's text; a cell later carved free by passing rays is lost),
    # "scanned" = ground-truth cells some depth point has fallen in since the reset / ground-truth cells (GenNBV's
    # released code). Both are always computed: ``occupancy_coverage`` and ``scanned_coverage``.
    coverage_metric: str = "occupancy"
    integrate_misses: bool = True  # a miss marks free cells until it leaves the grid
    # Free-space integration: None traverses every pixel's ray; an int r traverses a strided grid of
    # rays_res() = min(res, max(r, ceil(res / integrate_max_block))) rays per axis, each standing for its pixel block
    # (every hit pixel still adds c_occ to its end cell). Default: 32 (2 x 2 px blocks at 64^2; coverage within
    # ~0.3 point of per-ray), and blocks of at most 8 x 8 px at larger res (400^2: 50^2 rays). Smaller res: every pixel.
    integrate_res: int | None = 32
    integrate_max_block: int | None = 8  # pixels per block side at most (None: no limit)
    integrate_weight_free: bool = True  # with integrate_res: a traversed ray's c_free counts for its pixel block
    collision_radius: float = 0.5
    collision_substep: float = 0.5  # sphere-tracing floor step, in radii
    pose_lo: tuple = (-10.0, -10.0, 0.0)  # leaving [pose_lo, pose_hi] or z < radius collides
    pose_hi: tuple = (10.0, 10.0, 10.0)
    reject_colliding: bool = False  # True: a colliding env stays at its previous pose and renders from there
    # Points a move passes through on its way (``Simulator.step(poses, via=...)``, [N, K, 3] world metres): the sphere
    # is swept along the polyline, each point must lie in the pose box; 0: straight moves. Without ``via`` a step
    # fills them along the straight segment (the same collisions as K = 0).
    move_waypoints: int = 0
    # Threads a segment of a move in the step's collision test: each sweeps the sphere along its own piece of the
    # segment (``collision.collide_pieces``, then ``apply_moves``): 4096 moves 0.26 -> 0.09 ms on an H100
    # (docs/performance.md, row 19-gpu). 1: one thread a move (``collision.collide``). The same guarantee, other
    # sample points: only a move passing 0.968-1 r from the mesh may be decided otherwise.
    collision_pieces: int = 8
    initial_pose: tuple = (0.0, 0.0, 9.5, -math.pi / 2, 0.0)  # top-down above the centre
    light_pos: tuple = (20.0, 10.0, 30.0)
    ambient: float = 0.15
    use_graph: bool = True  # on CUDA, replay the step as a captured graph
    # How the scenes' BVHs are built (``wp.Mesh``'s ``bvh_constructor`` and ``bvh_leaf_size``): None = the fastest
    # for the device ("cubql", built with cuBQL, on CUDA with Warp >= 1.18, else Warp's "lbvh"; Warp's "sah" on the
    # CPU; ``pool.resolve_bvh_constructor``); "sah" and "median" build on the host and upload the tree, "lbvh" on the
    # device. Only the queries' speed depends on it, not their hits.
    bvh_constructor: str | None = None
    bvh_leaf_size: int | None = None  # triangles per BVH leaf (None: Warp's default for the constructor)
    # The casts' threads in 4 x 8 pixel tiles, so that a warp's 32 rays span 8 columns of 4 rows rather than 32
    # columns of one row (``camera.cast_pixel``; False: row-major): only the speed changes, not the images. On an H100
    # the step 4.20 -> 3.82 ms at 4096 envs x 64^2, 5.03 -> 4.29 at 256 x 400^2 (docs/performance.md, row 18-gpu).
    cast_tiles: bool = True
    # The cast marks its own hits (``kernels.cast_marked``: a warp's threads with the same end cell or fine voxel
    # share one atomic) instead of a second kernel, ``occupancy.integrate_hits``, reading the depth back: the same
    # grid, bits and counts (docs/performance.md, row 23).
    fuse_hit_marking: bool = True
    # Registers a thread the casts (and the benchmark's bare cast) and the free-space walks (and its bare DDA) are
    # compiled with on CUDA at most (``kernels.register_cap``; None: as many as the compiler takes, 71-87 and 56):
    # a few spill, and more warps wait on their BVH walks and atomics at once. Only the speed changes (row 23).
    cast_max_registers: int | None = 64
    walk_max_registers: int | None = 32
    # Optional per-env buffers, allocated at construction and kept current by every reset / step (off: no memory,
    # no step work, and the view raises): ``Simulator.hits`` (the world points of the pixels, 12 B a pixel) and
    # ``Simulator.occupancy_prob`` (sigmoid of the log-odds, 4 B a cell; ``bind_occupancy_prob`` writes it into a
    # caller's buffer instead, with or without this flag).
    store_hits: bool = False
    store_occupancy_prob: bool = False

    def validate(self) -> None:
        if self.res < 1 or self.obs_res < 1 or self.grid_res < 1 or self.num_frames < 1:
            raise ValueError("res, obs_res, grid_res and num_frames must be >= 1")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"fov_deg must be in (0, 180), got {self.fov_deg}")
        if type(self.collision_pieces) is not int or self.collision_pieces < 1:
            raise ValueError(f"collision_pieces must be an int >= 1 (threads a segment of a move), got "
                             f"{self.collision_pieces!r}")
        for name in ("cast_max_registers", "walk_max_registers"):
            cap = getattr(self, name)
            if cap is not None and (type(cap) is not int or not 16 <= cap <= 255):
                raise ValueError(f"{name} must be None or an int in [16, 255] (CUDA's registers a thread), got {cap!r}")
        if self.move_waypoints < 0:
            raise ValueError(f"move_waypoints must be >= 0, got {self.move_waypoints}")
        if self.integrate_res is not None and self.integrate_res < 1:
            raise ValueError(f"integrate_res must be >= 1 or None, got {self.integrate_res}")
        if self.integrate_max_block is not None and self.integrate_max_block < 1:
            raise ValueError(f"integrate_max_block must be >= 1 or None, got {self.integrate_max_block}")
        if not 0.0 < self.occ_threshold < 1.0:
            raise ValueError(f"occ_threshold must be in (0, 1), got {self.occ_threshold}")
        if self.coverage_metric not in COVERAGE_METRICS:
            raise ValueError(f"coverage_metric must be one of {COVERAGE_METRICS}, got {self.coverage_metric!r}")
        if self.color not in COLORS:
            raise ValueError(f"color must be one of {COLORS}, got {self.color!r}")
        if self.bvh_constructor is not None and self.bvh_constructor not in BVH_CONSTRUCTORS:
            raise ValueError(f"bvh_constructor must be None or one of {BVH_CONSTRUCTORS}, got {self.bvh_constructor!r}")
        if self.bvh_leaf_size is not None and self.bvh_leaf_size < 1:
            raise ValueError(f"bvh_leaf_size must be >= 1 or None, got {self.bvh_leaf_size}")
        if self.l_min > 0 or self.l_max < 0:
            raise ValueError("need l_min <= 0 <= l_max")
        if any(h <= l for l, h in zip(self.grid_lo, self.grid_hi)):
            raise ValueError(f"grid_hi {self.grid_hi} must exceed grid_lo {self.grid_lo}")
        if self.collision_radius <= 0.0 or not 0.0 < self.collision_substep <= 1.0:
            raise ValueError("collision_radius must be > 0 and collision_substep in (0, 1]")

    def rays_res(self) -> int:
        """Rays traversed per image axis by the integration (``res`` = every pixel), see ``integrate_res``."""
        if self.integrate_res is None:
            return self.res
        r = self.integrate_res
        if self.integrate_max_block is not None:
            r = max(r, -(-self.res // self.integrate_max_block))
        return min(self.res, r)
