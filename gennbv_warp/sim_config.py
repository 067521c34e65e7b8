"""``SimCfg``: the simulator's configuration (sensing, mapping, collision, optional buffers).

A config module: it imports the standard library only, so that task configs and tools that never build a simulator
(``gennbv_warp.tasks.config``, ``gennbv_warp.bench_update``) load without Warp. ``gennbv_warp.simulator`` re-exports
``SimCfg``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass


COVERAGE_METRICS = ("occupancy", "scanned")
COLORS = ("gray", "rgb")
BVH_CONSTRUCTORS = ("sah", "median", "lbvh", "cubql")


class SimCfgError(ValueError):
    """A ``SimCfg`` field the simulator cannot use: ``field``, its ``value`` and the ``rule`` it breaks (the command
    lines show it as ``sim.<field>=<value>: must be <rule>``)."""

    def __init__(self, field: str, value, rule: str):
        super().__init__(f"SimCfg.{field} must be {rule}, got {value!r}")
        self.field, self.value, self.rule = field, value, rule


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_finite(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _finite_vector(size: int):
    return lambda v: (not isinstance(v, (str, bytes)) and hasattr(v, "__len__") and len(v) == size
                      and all(_is_finite(x) for x in v))


# Each kind of field: (the rule as shown, its test); the fields of each kind (the choices' are checked as ranges).
_TYPE_RULES = {
    "int": ("an int", _is_int),
    "int or None": ("an int or None", lambda v: v is None or _is_int(v)),
    "number": ("a finite number", _is_finite),
    "bool": ("True or False", lambda v: isinstance(v, bool)),
    "vec3": ("3 finite numbers", _finite_vector(3)),
    "vec5": ("5 finite numbers", _finite_vector(5)),
}
_TYPES = (
    (("res", "obs_res", "num_frames", "grid_res", "c_free", "c_occ", "l_min", "l_max", "move_waypoints"), "int"),
    (("integrate_res", "integrate_max_block", "bvh_leaf_size", "cast_max_registers", "walk_max_registers"),
     "int or None"),
    (("fov_deg", "far", "logodds_unit", "occ_threshold", "collision_radius", "collision_substep", "ambient"),
     "number"),
    (("integrate_misses", "integrate_weight_free", "reject_colliding", "use_graph", "cast_tiles", "fuse_hit_marking",
      "store_hits", "store_occupancy_prob"), "bool"),
    (("grid_lo", "grid_hi", "pose_lo", "pose_hi", "light_pos"), "vec3"),
    (("initial_pose",), "vec5"),
)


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
    grid_res: int = 20  # R cells per axis, <= 1024 (a walk keeps its cells left in 10 bits an axis)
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
        """Raise ``SimCfgError`` (a ValueError naming the field, its value and the rule) for the first field of the
        wrong type (``_TYPES``) or out of range (``_ranges``): each would otherwise be taken silently (no coverage,
        every move colliding) or fail deep in Warp."""
        for names, kind in _TYPES:
            rule, ok = _TYPE_RULES[kind]
            for name in names:
                if not ok(getattr(self, name)):
                    raise SimCfgError(name, getattr(self, name), rule)
        for name, rule, ok in self._ranges():
            if not ok(getattr(self, name)):
                raise SimCfgError(name, getattr(self, name), rule)

    def _ranges(self):
        """(field, rule as shown, test of its value), in order, for fields of the right type (``_TYPES``): a
        generator, so that a rule built from other fields (l_max's level, pose_hi's z) comes after their checks. NaN
        fails every test (each is written ``x > 0``, not ``not x <= 0``)."""
        lo, plo = list(self.grid_lo), list(self.pose_lo)
        regs = "None or an int in [16, 255] (CUDA's registers a thread)"
        yield from ((name, ">= 1", lambda v: v >= 1) for name in ("res", "obs_res", "grid_res", "num_frames"))
        yield "grid_res", "<= 1024 (a walk counts its cells left in 10 bits an axis)", lambda v: v <= 1024
        yield "fov_deg", "in (0, 180)", lambda v: 0.0 < v < 180.0
        yield "far", "> 0", lambda v: v > 0.0
        yield "logodds_unit", "> 0", lambda v: v > 0.0
        yield "c_free", "< 0 (or 0: rays carve no free space)", lambda v: v <= 0
        yield "c_occ", "> 0", lambda v: v > 0
        yield "occ_threshold", "in [0.5, 1) (below 0.5 an unseen cell would count as occupied)", \
            lambda v: 0.5 <= v < 1.0
        yield "l_min", "<= 0", lambda v: v <= 0
        level = self.occupied_level()
        yield "l_max", f"> floor(logit(occ_threshold) / logodds_unit) = {level} (else no cell is ever occupied)", \
            lambda v: v > level
        yield "grid_hi", f"> grid_lo {lo} in each axis", lambda v: all(h > l for l, h in zip(lo, v))
        yield "pose_hi", f">= pose_lo {plo} in each axis", lambda v: all(h >= l for l, h in zip(plo, v))
        yield "collision_radius", "> 0", lambda v: v > 0.0
        yield "pose_hi", f"at z >= collision_radius {self.collision_radius} (else every move ends below it)", \
            lambda v: v[2] >= self.collision_radius
        yield "collision_substep", "in (0, 1]", lambda v: 0.0 < v <= 1.0
        yield "collision_pieces", "an int >= 1 (threads a segment of a move)", lambda v: _is_int(v) and v >= 1
        yield "move_waypoints", ">= 0", lambda v: v >= 0
        yield "ambient", "in [0, 1]", lambda v: 0.0 <= v <= 1.0
        yield from ((name, ">= 1 or None", lambda v: v is None or v >= 1)
                    for name in ("integrate_res", "integrate_max_block", "bvh_leaf_size"))
        yield from ((name, regs, lambda v: v is None or 16 <= v <= 255)
                    for name in ("cast_max_registers", "walk_max_registers"))
        yield "coverage_metric", f"one of {COVERAGE_METRICS}", lambda v: v in COVERAGE_METRICS
        yield "color", f"one of {COLORS}", lambda v: v in COLORS
        yield "bvh_constructor", f"None or one of {BVH_CONSTRUCTORS}", lambda v: v is None or v in BVH_CONSTRUCTORS

    def occupied_level(self) -> int:
        """The log-odds level (in units) a cell must exceed to be occupied: floor(logit(occ_threshold) /
        logodds_unit) (+ 1e-9: a quotient a rounding error below a whole level counts as that level)."""
        p = self.occ_threshold
        return int(math.floor(math.log(p / (1.0 - p)) / self.logodds_unit + 1e-9))

    def rays_res(self) -> int:
        """Rays traversed per image axis by the integration (``res`` = every pixel), see ``integrate_res``."""
        if self.integrate_res is None:
            return self.res
        r = self.integrate_res
        if self.integrate_max_block is not None:
            r = max(r, -(-self.res // self.integrate_max_block))
        return min(self.res, r)
