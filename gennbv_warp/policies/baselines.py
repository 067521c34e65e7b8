"""The paper's rule-based baselines (Appendix B): ``random``, ``random_hemisphere`` and ``uniform_hemisphere``.

Each is a batched torch pose generator behind the :class:`~gennbv_warp.policies.base.NBVPolicy` interface: ``act``
returns world poses [N, 5] (x, y, z metres; pitch, yaw radians) for all envs at once.

- ``random``: poses uniform in the task's 5D action box (positions in the pose box shrunk by the collision radius,
  pitch in [-pi/2, pi/2], yaw the whole circle). Poses whose move from the current pose would collide (the
  simulator's test: the collision sphere swept along the straight segment touches the mesh; this includes an end
  sphere intersecting the mesh and a segment crossing it) are resampled, in bounded, batched retries.
- ``random_hemisphere``: area-uniform points on a hemisphere centred on the scene's ground centre (the scene origin
  moved by the env transform), elevation limited to [10, 80] degrees so that the camera stays off the ground, heading
  at the centre. Points whose straight path from the current pose would come too close to the building are redrawn.
- ``uniform_hemisphere``: the same hemisphere, evenly spaced: 5 rings x 6 azimuths for 30 views, 4 x 5 for 20 (in
  general ``round(sqrt(5 V / 6))`` rings), rings evenly spaced in elevation over [10, 80] degrees. Each ring is
  walked in the opposite direction to the previous one and offset by half an azimuth step, so a ring change is a
  short move along the sphere rather than a jump across it. Rings go from the lowest up by default
  (``top_first=False``): the low rings see the walls, most of a house's surface, first.

The paper's hemisphere is "by-design safe" (Sec. 3.4): its radius exceeds the test objects. A fixed 9 m around our
15 x 15 x 8 m houses cuts through them, so by default both get a per-env radius: the smallest that keeps the
collision radius plus a standoff (``standoff``, metres) from the mesh at every view (and, for the uniform schedule,
along every move between consecutive views), inside the pose box (``safe_views``). ``radius=9`` keeps the paper's
fixed radius. Either way a move that would come within the collision radius plus the standoff of the mesh, or end
outside the action box (where the task would clamp it onto an untested move), is replaced by a free one, so the
simulator rejects none.
"""

from __future__ import annotations

import math
import numbers

import torch
import warp as wp

from gennbv_warp.kernels import collision, queries
from gennbv_warp.kernels.placement import env_placement

from .safe_views import DEFAULT_STANDOFF, footprint_centers

ELEVATION_RANGE = (math.radians(10.0), math.radians(80.0))
LAYOUTS = {30: (5, 6), 20: (4, 5)}  # views -> (rings, azimuths per ring), paper Appendix B


# ----------------------------------------------------------------------------------------------------------------------
# Geometry helpers (pure torch, batched)


def look_at(position: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(pitch [...], yaw [...]) radians that point the optical axis from ``position`` [..., 3] at ``target``
    [..., 3]."""
    d = target - position
    yaw = torch.atan2(d[..., 1], d[..., 0])
    pitch = torch.atan2(d[..., 2], torch.linalg.norm(d[..., :2], dim=-1))
    return pitch, yaw


def hemisphere_poses(center: torch.Tensor, radius, elevation: torch.Tensor, azimuth: torch.Tensor):
    """Poses [..., 5] on the sphere of ``radius`` metres (a float, or a tensor broadcasting with ``elevation``)
    around ``center`` [..., 3] at ``elevation`` / ``azimuth`` [...] (radians), each looking at the centre:
    pitch = -elevation, yaw = azimuth + pi (wrapped to [-pi, pi))."""
    ce = torch.cos(elevation)
    offset = torch.stack([ce * torch.cos(azimuth), ce * torch.sin(azimuth), torch.sin(elevation)], -1)
    radius = torch.as_tensor(radius, dtype=offset.dtype, device=offset.device)
    pos = center + radius.unsqueeze(-1) * offset
    yaw = torch.remainder(azimuth + math.pi, 2 * math.pi)
    yaw = torch.where(yaw >= math.pi, yaw - 2 * math.pi, yaw)
    return torch.cat([pos, (-elevation).unsqueeze(-1), yaw.unsqueeze(-1)], -1)


def uniform_hemisphere_layout(views: int) -> tuple[int, int]:
    """(rings, azimuths per ring) for a budget of ``views``: the paper's 5 x 6 for 30 and 4 x 5 for 20, otherwise
    ``round(sqrt(5 V / 6))`` rings of ``ceil(V / rings)`` azimuths (the last ring may be cut short)."""
    if views in LAYOUTS:
        return LAYOUTS[views]
    rings = max(1, round(math.sqrt(5 * views / 6)))
    return rings, math.ceil(views / rings)


def uniform_hemisphere_schedule(views: int, elevation_range=ELEVATION_RANGE, top_first: bool = True
                                ) -> tuple[torch.Tensor, torch.Tensor]:
    """(elevation [V], azimuth [V]) radians of the ``uniform_hemisphere`` views in visiting order: rings from the
    highest elevation down (``top_first``, else from the lowest up), alternating direction, every other ring offset
    by half an azimuth step."""
    rings, per_ring = uniform_hemisphere_layout(views)
    lo, hi = elevation_range
    if not top_first:
        lo, hi = hi, lo
    elev = torch.linspace(hi, lo, rings, dtype=torch.float64) if rings > 1 else torch.tensor([hi], dtype=torch.float64)
    step = 2 * math.pi / per_ring
    el, az = [], []
    for r in range(rings):
        a = torch.arange(per_ring, dtype=torch.float64) * step + (step / 2 if r % 2 else 0.0)
        if r % 2:
            a = a.flip(0)
        el.append(elev[r].expand(per_ring))
        az.append(a)
    el, az = torch.cat(el)[:views], torch.cat(az)[:views]
    return el.float(), az.float()


def pose_box(env) -> tuple[torch.Tensor, torch.Tensor]:
    """(lo [5], hi [5]): the task's action box in pose units (x, y, z metres; pitch, yaw radians), i.e. the poses
    that actions in [-1, 1] map to (``env.action_lo/hi``: the simulator's pose box shrunk by the collision radius
    plus a margin, pitch in [-pi/2, pi/2], yaw the whole circle)."""
    return env.action_lo.float(), env.action_hi.float()


def sample_box_poses(lo: torch.Tensor, hi: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    """[n, 5] poses uniform in the 5D box [lo, hi] (positions metres, pitch and yaw radians)."""
    u = torch.rand(n, 5, generator=generator, device=lo.device)
    return lo + u * (hi - lo)


# ----------------------------------------------------------------------------------------------------------------------
# Collision-free sampling


class CollisionQuery:
    """Batched "does this move collide?" against each env's scene mesh (``kernels/queries.move_collides``).

    Args:
        mesh_ids: [S] uint64 warp mesh ids, one per scene (scene frame).
        env_scene: [N] int scene index per env; env_t [N, 3] metres; env_yaw [N] radians; env_scale [N].
        radius: the collision sphere radius, metres; substep: the sphere-tracing floor step in radii.
        pose_lo, pose_hi: [3] the position box; leaving it collides, as ending below z = radius does.
        pieces: the sphere traces a segment is split into. 1 (one sweep a move) by default, while the step sweeps
            ``SimCfg.collision_pieces`` (8): both find any approach under 0.968 r and none over r, so they differ only
            on moves passing 0.968-1 r from a mesh, and the baselines' stored results stay those of one sweep.
    """

    def __init__(self, mesh_ids: wp.array, env_scene, env_t, env_yaw, env_scale, radius: float, device,
                 substep: float = 0.5, pose_lo=(-1e9, -1e9, -1e9), pose_hi=(1e9, 1e9, 1e9),
                 pieces: int = 1):
        self.device = wp.get_device(device)
        self.mesh_ids = mesh_ids
        self._torch_device = wp.device_to_torch(self.device)
        dev = self._torch_device
        self.env_scene = wp.from_torch(torch.as_tensor(env_scene, device=dev).to(torch.int32).contiguous())
        self.env_t = wp.from_torch(torch.as_tensor(env_t, device=dev).float().reshape(-1, 3).contiguous(),
                                   dtype=wp.vec3)
        self.env_yaw = wp.from_torch(torch.as_tensor(env_yaw, device=dev).float().reshape(-1).contiguous())
        self.env_scale = wp.from_torch(torch.as_tensor(env_scale, device=dev).float().reshape(-1).contiguous())
        self.placement = env_placement(self.env_scene, self.env_yaw, self.env_t, self.env_scale)
        self.rule = collision.collision_rule(radius, substep, [float(v) for v in pose_lo[:3]],
                                             [float(v) for v in pose_hi[:3]], pieces)
        self._out: dict[int, torch.Tensor] = {}

    @property
    def radius(self) -> float:
        """The swept sphere's radius, metres: read from the kernel's rule, which is fixed at construction."""
        return float(self.rule.radius)

    @classmethod
    def from_sim(cls, sim, radius: float | None = None, pose_lo=None, pose_hi=None) -> "CollisionQuery":
        """Reads the scene meshes, env scene ids and env transforms of a :class:`~gennbv_warp.simulator.Simulator`;
        the radius and the position box are the simulator's unless given."""
        t, yaw, scale = env_transforms(sim)
        c = sim.cfg
        return cls(sim_mesh_ids(sim), sim.scene_ids, t, yaw, scale,
                   c.collision_radius if radius is None else radius, sim.device, substep=c.collision_substep,
                   pose_lo=c.pose_lo if pose_lo is None else pose_lo, pose_hi=c.pose_hi if pose_hi is None else pose_hi)

    def __call__(self, start: torch.Tensor, end: torch.Tensor, env_ids: torch.Tensor) -> torch.Tensor:
        """bool [M]: the move ``start`` [M, 3] -> ``end`` [M, 3] (world metres) of env ``env_ids`` [M] collides: the
        simulator's own test (the sphere of ``radius`` swept along the segment touches the mesh, or ``end`` leaves
        the box or lies below z = radius)."""
        m = len(env_ids)
        out = self._out.get(m)
        if out is None:
            out = self._out[m] = torch.zeros(m, dtype=torch.int32, device=self._torch_device)
        wp.launch(
            queries.move_collides,
            dim=m,
            inputs=[
                self.mesh_ids, self.placement, wp.from_torch(env_ids.to(torch.int32).contiguous()),
                wp.from_torch(start.float().contiguous(), dtype=wp.vec3),
                wp.from_torch(end.float().contiguous(), dtype=wp.vec3), self.rule,
            ],
            outputs=[wp.from_torch(out)],
            device=self.device,
        )
        return out.bool()


def sample_free_poses(query: CollisionQuery, lo, hi, current: torch.Tensor, env_ids: torch.Tensor,
                      generator: torch.Generator, retries: int = 32) -> torch.Tensor:
    """[M, 5] ``random`` poses in the 5D box [lo, hi] for envs ``env_ids`` [M] currently at ``current`` [M, 5]; the
    ones whose move would collide are resampled (``resample_colliding``)."""
    return resample_colliding(query, current, env_ids, lambda: sample_box_poses(lo, hi, len(env_ids), generator),
                              retries)


def resample_colliding(query: CollisionQuery, current: torch.Tensor, env_ids: torch.Tensor, draw,
                       retries: int = 32) -> torch.Tensor:
    """[M, 5] poses from ``draw()`` for envs ``env_ids`` [M] currently at ``current`` [M, 5]; the ones whose move
    would collide are drawn again, all at once, up to ``retries`` rounds (after that the last draw stands and the
    simulator rejects it)."""
    poses = draw()
    for _ in range(retries):
        bad = query(current[:, :3], poses[:, :3], env_ids)
        if not bool(bad.any()):
            break
        poses = torch.where(bad[:, None], draw(), poses)
    return poses


# ----------------------------------------------------------------------------------------------------------------------
# Simulator accessors (the env transforms and the scene meshes of a Simulator)


def env_transforms(sim) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(translation [N, 3] metres, yaw [N] radians, scale [N]) of every env of ``sim``."""
    return sim.env_translation, sim.env_yaw, sim.env_scale


def sim_mesh_ids(sim) -> wp.array:
    """[S] uint64 warp mesh ids of ``sim``'s scenes."""
    return sim.pool.mesh_ids


def scene_centers(sim) -> torch.Tensor:
    """[N, 3] world position of the centre of each env's scene footprint on the ground (the env's transform applied
    to ``footprint_centers``)."""
    t, yaw, scale = env_transforms(sim)
    c = footprint_centers(sim.scenes).to(t.device)[sim.scene_ids.long()] * scale.float()[:, None]
    cos, sin = torch.cos(yaw.float()), torch.sin(yaw.float())
    return torch.stack([cos * c[:, 0] - sin * c[:, 1], sin * c[:, 0] + cos * c[:, 1], c[:, 2]], 1) + t.float()


# ----------------------------------------------------------------------------------------------------------------------
# Policies


def check_option(policy: str, option: str, value, low: float = 0.0, strict: bool = True, integer: bool = False,
                 allow_none: bool = False):
    """``value`` (a float; an int where ``integer``) if it is a finite number above ``low`` (``strict``) or at least
    ``low``, or None where ``allow_none``; else a one-line ``ValueError`` naming the policy and the option."""
    if value is None and allow_none:
        return None
    number = float(value) if isinstance(value, numbers.Real) and not isinstance(value, bool) else math.nan
    ok = math.isfinite(number) and (number > low if strict else number >= low)
    if ok and integer and number != int(number):
        ok = False
    if not ok:
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"{policy}: {option} must be {kind} {'>' if strict else '>='} {low:g}"
                         f"{' (or None)' if allow_none else ''}, got {value!r}")
    return int(number) if integer else number


class _Seeded:
    """A policy drawing from its own generator, seeded with ``seed`` when first used and again by ``reseed``
    (``evaluate`` calls it once at its start, so each evaluation of one policy object draws the same numbers)."""

    def __init__(self, seed: int = 0):
        self.seed = int(seed)
        self.generator: torch.Generator | None = None

    def reseed(self) -> None:
        """Start the draws again from ``seed``: the next ``reset`` makes a fresh generator."""
        self.generator = None

    def _gen(self, device) -> torch.Generator:
        device = torch.device(device)
        if self.generator is None or self.generator.device != device:
            self.generator = torch.Generator(device=device)
            self.generator.manual_seed(self.seed)
        return self.generator


class RandomPolicy(_Seeded):
    """``random``: collision-free uniform poses in the 5D box (see the module docstring)."""

    name = "random"

    def __init__(self, seed: int = 0, retries: int = 32):
        super().__init__(seed)
        self.retries = check_option(self.name, "retries", retries, low=1, strict=False, integer=True)
        self.query: CollisionQuery | None = None

    def reset(self, env) -> None:
        self.query = CollisionQuery.from_sim(env.sim)
        self.lo, self.hi = pose_box(env)
        self._env_ids = torch.arange(env.sim.num_envs, device=env.sim.poses.device)
        self._gen(env.sim.poses.device)

    def act(self, env, obs) -> torch.Tensor:
        return sample_free_poses(self.query, self.lo, self.hi, env.sim.poses, self._env_ids, self.generator,
                                 self.retries)


def _band_views(elevation_range, rings: int = 6, azimuths: int = 24) -> tuple[torch.Tensor, torch.Tensor]:
    """(elevation [P], azimuth [P]) radians of a grid over the band: the views a random hemisphere draws from."""
    el = torch.linspace(*elevation_range, rings)
    az = torch.arange(azimuths, dtype=torch.float32) * (2 * math.pi / azimuths)
    return el.repeat_interleave(azimuths), az.repeat(rings)


class _Hemisphere:
    """The radius, the centre and the clearance query shared by the two hemisphere baselines.

    ``radius=None``: per env, the smallest radius whose views keep the collision radius plus ``standoff`` metres from
    the mesh inside the pose box (:func:`~gennbv_warp.policies.safe_views.safe_hemisphere_radius`; envs whose box
    cannot hold one get the box's radius, with one warning, counted in ``unsafe``); a float: that fixed radius."""

    name = "hemisphere"
    owner: str | None = None  # the policy this hemisphere samples for (info_gain's candidates): its warning names it

    def __init__(self, radius: float | None, standoff: float, elevation_range):
        # metres; None: the safe radius. NaN or infinity would leave the cameras standing still
        self.radius = check_option(self.name, "radius", radius, allow_none=True)
        if radius is not None:
            self.name = f"{type(self).name} (r = {radius:g} m)"
        self.standoff = check_option(self.name, "standoff", standoff, strict=False)
        self.elevation_range = elevation_range
        self.unsafe = None

    def _reset_hemisphere(self, env, elevation: torch.Tensor, azimuth: torch.Tensor, chords: bool) -> None:
        from .safe_views import clearance_query, safe_hemisphere_radius

        self.center = scene_centers(env.sim)
        self.query = clearance_query(env, self.standoff)
        n, dev = len(self.center), self.center.device
        if self.radius is None:
            lo, hi = pose_box(env)
            safe = safe_hemisphere_radius(self.query, env.sim, self.center, elevation.to(dev), azimuth.to(dev),
                                          lo, hi, self.elevation_range, chords)
            safe.warn_once(self.owner or self.name)
            self.env_radius, self.unsafe = safe.radius, safe.unsafe
        else:
            self.env_radius = torch.full((n,), self.radius, device=dev)
            self.unsafe = torch.zeros(n, dtype=torch.bool, device=dev)


class RandomHemispherePolicy(_Seeded, _Hemisphere):
    """``random_hemisphere``: area-uniform points on the band ``elevation_range`` of the hemisphere around each env's
    scene centre (radius: see :class:`_Hemisphere`), heading at the centre. The simulator sweeps the camera along the
    straight path between views, so a random jump across the hemisphere can cut through the building: each step draws
    ``retries`` points at once and takes the first whose move keeps the collision radius plus ``standoff`` from the
    mesh; an env with none free stays where it is."""

    name = "random_hemisphere"

    def __init__(self, seed: int = 0, radius: float | None = None, standoff: float = DEFAULT_STANDOFF,
                 elevation_range=ELEVATION_RANGE, retries: int = 32):
        _Seeded.__init__(self, seed)
        _Hemisphere.__init__(self, radius, standoff, elevation_range)
        self.retries = check_option(self.name, "retries", retries, low=1, strict=False, integer=True)

    def reset(self, env) -> None:
        self._reset_hemisphere(env, *_band_views(self.elevation_range), chords=False)
        self._env_ids = torch.arange(len(self.center), device=self.center.device).repeat_interleave(self.retries)
        self._gen(self.center.device)

    def sample(self, count: int = 1) -> torch.Tensor:
        """[N, count, 5] area-uniform hemisphere poses (z = sin(elevation) uniform on the band)."""
        n = len(self.center)
        u = torch.rand(n, count, 2, generator=self.generator, device=self.center.device)
        s_lo, s_hi = (math.sin(e) for e in self.elevation_range)
        elevation = torch.asin(s_lo + u[..., 0] * (s_hi - s_lo))  # uniform in area on the band
        azimuth = (u[..., 1] * 2 - 1) * math.pi
        return hemisphere_poses(self.center[:, None], self.env_radius[:, None], elevation, azimuth)

    def act(self, env, obs) -> torch.Tensor:
        from .safe_views import first_free_pose

        return first_free_pose(self.query, env.sim.poses, self.sample(self.retries), self._env_ids)


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


class UniformHemispherePolicy(_Hemisphere):
    """``uniform_hemisphere``: the fixed evenly spaced schedule of :func:`uniform_hemisphere_schedule` for ``views``
    views (default: the task's ``eval_views``), the same for every env, around each env's scene centre (radius: see
    :class:`_Hemisphere`; the safe radius also keeps the moves between consecutive scheduled views clear). Past the
    budget it starts the schedule again.

    With ``avoid_collisions`` (default), a scheduled view whose move would come within the collision radius plus
    ``standoff`` of the mesh (the first move, from the top-down start, or a building the box cannot hold a safe
    hemisphere around) is replaced by the first free point, still on the hemisphere and heading at the centre, of:
    its own meridian at the nearest elevations (steps of ``avoid_step`` radians, higher first), then the meridian
    half-way (in azimuth) from the current position to it the short way round, then the one half-way the long way
    round (a view straight across has two half-ways), likewise. If none is free the camera stays. The schedule
    advances either way, so the episode keeps its V views."""

    name = "uniform_hemisphere"

    def __init__(self, views: int | None = None, radius: float | None = None, standoff: float = DEFAULT_STANDOFF,
                 elevation_range=ELEVATION_RANGE, top_first: bool = False, avoid_collisions: bool = True,
                 avoid_step: float = math.radians(5.0)):
        super().__init__(radius, standoff, elevation_range)
        self.views = check_option(self.name, "views", views, low=1, strict=False, integer=True, allow_none=True)
        self.top_first = top_first
        self.avoid_collisions = avoid_collisions
        self.avoid_step = check_option(self.name, "avoid_step", avoid_step)
        self._top = math.radians(88.0)

    def reset(self, env) -> None:
        views = self.views or env.cfg.env.eval_views
        if not views:
            raise ValueError("uniform_hemisphere needs the view budget: pass views= or use an eval task (eval_views)")
        el, az = uniform_hemisphere_schedule(int(views), self.elevation_range, self.top_first)
        self._reset_hemisphere(env, el, az, chords=True)
        dev = self.center.device
        self.elevation, self.azimuth = el.to(dev), az.to(dev)
        self.step = 0
        if self.avoid_collisions:
            k = int(math.ceil((self._top - self.elevation_range[0]) / self.avoid_step))
            offs = [0.0] + [sgn * j * self.avoid_step for j in range(1, k + 1) for sgn in (1.0, -1.0)]
            self._offsets = torch.tensor(offs, dtype=torch.float32, device=dev)  # [C] elevation offsets, in order
            self._env_ids = torch.arange(len(self.center), device=dev).repeat_interleave(3 * len(offs))

    def act(self, env, obs) -> torch.Tensor:
        from .safe_views import first_free_pose

        v = self.step % len(self.elevation)
        self.step += 1
        n = len(self.center)
        if not self.avoid_collisions:
            return hemisphere_poses(self.center, self.env_radius, self.elevation[v].expand(n),
                                    self.azimuth[v].expand(n))
        c = len(self._offsets)
        # candidate meridians: the scheduled azimuth, then half-way from the current azimuth the short way round, then
        # the long way round
        rel = env.sim.poses[:, :2] - self.center[:, :2]
        az_now = torch.atan2(rel[:, 1], rel[:, 0])
        az_half = _wrap(az_now + 0.5 * _wrap(self.azimuth[v] - az_now))
        az = torch.stack([self.azimuth[v].expand(n), az_half, _wrap(az_half + math.pi)], 1)[:, :, None]
        az = az.expand(n, 3, c)  # [N, 3, C]
        el = self.elevation[v] + self._offsets
        valid = ((el >= self.elevation_range[0] - 1e-6) & (el <= self._top)).repeat(3)  # [3C]
        el = el.clamp(self.elevation_range[0], self._top).expand(n, 3, c)
        cand = hemisphere_poses(self.center[:, None, :], self.env_radius[:, None], el.reshape(n, 3 * c),
                                az.reshape(n, 3 * c))
        return first_free_pose(self.query, env.sim.poses, cand, self._env_ids, valid)
