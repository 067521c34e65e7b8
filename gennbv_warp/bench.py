"""Benchmark of the simulator step: per-kernel times, the whole step, and the yardstick (a bare ray cast and a bare
per-ray atomic DDA over the same rays, same run, same device).

    python -m gennbv_warp.bench [--device D] [--num_envs N] [--res R] [--json FILE] [--integrate_res r]
                                [--integrate_max_block B] [--parts]
                                [--grid_res G] [--graph/--no-graph] [--iters I] [--scenes S] [--primitives]
                                [--per_ray_reference/--no-per_ray_reference] [--obs_grid/--no-obs_grid]
                                [--color gray|rgb] [--bvh sah|median|lbvh|cubql] [--bvh_leaf_size L]
                                [--cast_tiles/--no-cast_tiles] [--collision_pieces P]
                                [--fuse_hit_marking/--no-fuse_hit_marking] [--cast_max_registers C]
                                [--walk_max_registers C]

``--integrate_res`` defaults to SimCfg's (32, blocks of at most 8 x 8 px at larger res; 0 = every pixel). With
``--per_ray_reference`` (default) a strided integration is checked against the per-ray one (``coverage_delta``).
With ``--obs_grid`` (default) the occupancy probability is written into a task-like observation buffer
[N, 4, R, R, R] bound with ``Simulator.bind_occupancy_prob`` (not counted in the simulator's bytes per env).
``--color rgb`` times the RGB camera (``SimCfg.color``: RGB image and RGB frames; the houses' palettes). ``--bvh``
and ``--bvh_leaf_size`` pick how the scenes' BVHs are built (``SimCfg.bvh_constructor``, ``bvh_leaf_size``; the bare
cast queries the same meshes). ``--no-cast_tiles`` runs the casts' threads row-major instead of in 4 x 8 pixel tiles
(``SimCfg.cast_tiles``; the bare cast in the same order). ``--collision_pieces`` sets the threads a segment of a move
in the collision test (``SimCfg.collision_pieces``; 1: one thread a move). ``--fuse_hit_marking`` has the cast mark
its hits (``SimCfg.fuse_hit_marking``; no ``integrate_hits`` launch); ``--cast_max_registers`` and
``--walk_max_registers`` cap the casts' (the bare cast's too) and the walks' (the bare DDA's too) registers a thread
on CUDA (``SimCfg.cast_max_registers``, ``walk_max_registers``; 0: no cap).

Cameras sit 9-12 m from the scene centre, aimed at it. The step alternates between two such pose sets, so every
step moves every camera (and the collision check sweeps a real move).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time

import numpy as np
import torch
import warp as wp

# before the kernel modules load: no greeting or per-module compile lines in the report
if hasattr(wp, "LOG_WARNING"):
    wp.config.log_level = wp.LOG_WARNING
else:
    wp.config.quiet = True

from .bench_parts import collision_threads, part_launches, same_collisions, same_walks  # noqa: E402
from .cli import UsageError, check_device, check_output_file, quiet_startup, require_at_least, run_cli  # noqa: E402
from .kernels import camera, occupancy  # noqa: E402
from .kernels.register_cap import register_capped  # noqa: E402
from .scenes import Scene, scene_from_trimesh  # noqa: E402
from .sim_config import BVH_CONSTRUCTORS  # noqa: E402
from .simulator import COLLISION_LAUNCHES, SimCfg, Simulator  # noqa: E402


def primitive_house(seed: int) -> Scene:
    """A house-like stand-in from merged trimesh primitives (body, roof, wing, chimney, tank), ~10 k triangles."""
    import trimesh

    rng = np.random.default_rng(seed)
    w, d, h = rng.uniform(7, 10), rng.uniform(5, 8), rng.uniform(3, 5)
    body = trimesh.creation.box(extents=(w, d, h)).apply_translation((0, 0, h / 2))
    roof = trimesh.creation.cylinder(radius=d / 2, height=w, sections=3)  # a triangular prism
    roof.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, (0, 1, 0)))
    roof.apply_translation((0, 0, h + d / 4))
    wing = trimesh.creation.box(extents=(w / 2, d / 2, h * 0.7)).apply_translation((w / 4, d * 0.7, h * 0.35))
    chimney = trimesh.creation.box(extents=(0.6, 0.6, 2.0)).apply_translation((-w / 4, 0, h + d / 4 + 0.5))
    tank = trimesh.creation.icosphere(subdivisions=4, radius=1.0).apply_translation((-w / 2 - 1.5, -d / 4, 1.0))
    boxes = [body, roof, wing, chimney]
    for _ in range(3):
        boxes = [b.subdivide() for b in boxes]
    mesh = trimesh.util.concatenate(boxes + [tank])
    mesh.apply_translation((-mesh.bounds[:, :2].mean(0)[0], -mesh.bounds[:, :2].mean(0)[1], 0))
    albedo = rng.uniform(0.3, 0.9, len(mesh.faces)).astype(np.float32)
    return scene_from_trimesh(mesh, f"primitive-house-{seed}", face_albedo=albedo, source=f"bench:{seed}")


def build_scenes(count: int, primitives: bool) -> tuple[list[Scene], str]:
    if not primitives:
        try:
            from .scenes import house_scene
        except ImportError:
            house_scene = None
        if house_scene is not None:
            return [house_scene(i) for i in range(count)], "procedural houses"
    return [primitive_house(i) for i in range(count)], "merged primitives"


def aimed_poses(sim: Simulator, rng: np.random.Generator, dist=(9.0, 12.0)) -> torch.Tensor:
    """[N, 5] cameras dist metres from each env's scene centre (placed by its transform), aimed at it."""
    n = sim.num_envs
    centres = np.stack([s.bounds.mean(0) for s in sim.scenes])[sim.scene_ids.cpu().numpy()]
    centres = centres * sim.env_scale.cpu().numpy()[:, None] + sim.env_translation.cpu().numpy()
    az = rng.uniform(-math.pi, math.pi, n)
    el = rng.uniform(math.radians(10), math.radians(60), n)
    r = rng.uniform(*dist, n)
    cam = centres + r[:, None] * np.c_[np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
    v = centres - cam
    pitch = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]))
    yaw = np.arctan2(v[:, 1], v[:, 0])
    return torch.as_tensor(np.c_[cam, pitch, yaw], dtype=torch.float32, device=sim.torch_device)


def _sync(device) -> None:
    wp.synchronize_device(device)
    if device.is_cuda:
        torch.cuda.synchronize(wp.device_to_torch(device))


def timed(fns: dict, device, iters: int, rounds: int = 3) -> dict:
    """Milliseconds per call of each fn: the best of ``rounds`` rounds of ``iters`` calls (synchronized around each
    round, after a warm-up call). Rounds interleave the fns, so load on a shared machine hits them alike."""
    for fn in fns.values():
        fn()
    best = {k: float("inf") for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            _sync(device)
            t0 = time.perf_counter()
            for _ in range(iters):
                fn()
            _sync(device)
            best[k] = min(best[k], (time.perf_counter() - t0) * 1e3 / iters)
    return best


def coverage_delta(scenes, cfg: SimCfg, device: str, num_envs: int, views: int = 5, seed: int = 1) -> float:
    """Mean |coverage(integrate_res) - coverage(every pixel)| over envs after ``views`` aimed views."""
    sims = [Simulator(scenes, num_envs, cfg, device),
            Simulator(scenes, num_envs, dataclasses.replace(cfg, integrate_res=None), device)]
    rng = np.random.default_rng(seed)
    for _ in range(views):
        p = aimed_poses(sims[0], rng)
        for s in sims:
            s.step(p)
    return float((sims[0].coverage - sims[1].coverage).abs().mean())


def run(args) -> dict:
    device = wp.get_device(args.device)
    print(f"[bench] building {args.scenes} scenes ...", flush=True)
    scenes, kind = build_scenes(args.scenes, args.primitives)
    tris = [s.num_triangles for s in scenes]
    cfg = SimCfg(res=args.res, grid_res=args.grid_res, use_graph=args.graph, color=args.color,
                 bvh_constructor=args.bvh, bvh_leaf_size=args.bvh_leaf_size, move_waypoints=args.move_waypoints,
                 cast_tiles=args.cast_tiles, collision_pieces=args.collision_pieces,
                 fuse_hit_marking=args.fuse_hit_marking, cast_max_registers=args.cast_max_registers or None,
                 walk_max_registers=args.walk_max_registers or None)
    if args.integrate_res is not None:
        cfg = dataclasses.replace(cfg, integrate_res=args.integrate_res or None)
    if args.integrate_max_block is not None:
        cfg = dataclasses.replace(cfg, integrate_max_block=args.integrate_max_block or None)
    rays_res = cfg.rays_res()
    print(f"[bench] {kind}: {len(scenes)} scenes, {np.mean(tris):.0f} triangles on average; "
          f"{args.num_envs} envs at {args.res}^2 on {device} ...", flush=True)
    sim = Simulator(scenes, args.num_envs, cfg, str(device))
    bytes_core = sim.bytes_per_env()
    obs_grid = None
    if args.obs_grid:  # the task's grid observation: the step writes the probability into channel 0
        g = cfg.grid_res
        obs_grid = torch.zeros((args.num_envs, 4, g, g, g), dtype=torch.float32, device=sim.torch_device)
        sim.bind_occupancy_prob(obs_grid[:, 0])
    if not args.graph:
        sim.release_graph()
    rng = np.random.default_rng(0)
    pa, pb = aimed_poses(sim, rng), aimed_poses(sim, rng)
    sim.step(pb)
    cams_b = wp.clone(sim._cams)
    sim.step(pa)
    cams_a = wp.clone(sim._cams)
    hit_fraction = float((sim.depth < cfg.far).float().mean())
    collided_fraction = float(sim.collided.float().mean())  # of the moves pb -> pa: equal across --bvh runs

    # the yardstick: a bare depth-only cast and a bare per-ray atomic DDA over the same rays (both pose sets)
    n, r = args.num_envs, args.res
    grid = wp.zeros((n, cfg.grid_res**3), dtype=wp.int32, device=device)
    casts, ddas = [], []
    per_ray = occupancy.RayBlocks()  # every pixel's ray traversed
    per_ray.rays_res, per_ray.far = r, float(cfg.far)
    per_ray.integrate_misses, per_ray.weight_free = int(cfg.integrate_misses), 0
    per_ray.rays = occupancy.block_rays(r, r, r, device)
    for cams in (cams_b, cams_a):
        depth = wp.zeros((n, r, r), dtype=wp.float32, device=device)
        bare_cast = register_capped(camera.cast_depth, cfg.cast_max_registers)  # the step's casts' budget
        casts.append(wp.launch(bare_cast, (n, camera.cast_threads(r, r, cfg.cast_tiles)), [
            cams, sim._scene_ids, sim.pool.mesh_ids, float(cfg.far), int(cfg.cast_tiles), depth], device=device,
            record_cmd=True))
        casts[-1].launch()
        bare_dda = register_capped(occupancy.integrate_walks, cfg.walk_max_registers)
        ddas.append(wp.launch(bare_dda, n * r * r, [sim._ones, cams, depth, per_ray, sim._grid, grid],
                              device=device, record_cmd=True))

    def two(cmds):
        return lambda: [c.launch() for c in cmds]

    # the whole step alternates between the two pose sets; each kernel runs on its own at pose set a (the collision
    # launches sweep a -> b from a restored pose buffer: their times are less that of the restoring copy)
    def two_steps():
        sim.step(pb)
        sim.step(pa)

    print(f"[bench] timing ({args.iters} iterations, best of 3 rounds) ...", flush=True)
    t = timed({"step": two_steps, "cast": two(casts), "dda": two(ddas)}, device, max(1, args.iters // 2))
    step_ms, bare_cast_ms, bare_dda_ms = t["step"] / 2.0, t["cast"] / 2.0, t["dda"] / 2.0
    sim._target_t.copy_(pb)
    pa_wp = wp.from_torch(pa.contiguous())
    moves = [(k, c) for k, c in sim._step_cmds if k in COLLISION_LAUNCHES]

    def restored(cmd):
        return lambda: (wp.copy(sim._poses, pa_wp), cmd.launch())

    kernels = timed({"restore": lambda: wp.copy(sim._poses, pa_wp), **{k: restored(c) for k, c in moves}}, device,
                    args.iters)
    restore_ms = kernels.pop("restore")
    kernels = {k: max(ms - restore_ms, 0.0) for k, ms in kernels.items()}
    for _, c in moves:  # the whole test once: apply_moves clears the flags collide_pieces raised
        c.launch()
    wp.copy(sim._poses, pa_wp)  # and the cameras of pose set a again (apply_moves placed them at the moves' ends)
    wp.launch(camera.place_cameras, n, [sim._ones, sim._poses, *sim._rig()], device=device)
    kernels.update(timed({k: c.launch for k, c in sim._step_cmds if k not in COLLISION_LAUNCHES}, device, args.iters))
    del casts, ddas, grid
    parts, same, same_moves = {}, {}, {}
    if args.parts:  # last: they add to the simulator's grid and coverage bits
        launches = part_launches(sim)
        parts = timed(launches, device, args.iters)
        same = same_walks(sim, launches)
        for k in [k for k in parts if k.startswith("collide:")]:  # restores the poses first, as the step's test above
            parts[k] = max(parts[k] - restore_ms, 0.0)
            same_moves[k] = same_collisions(sim, launches[k])

    cov_delta = None
    if rays_res < r and args.per_ray_reference and args.coverage_envs > 0:
        print(f"[bench] coverage of the strided integration vs every pixel ({min(n, args.coverage_envs)} envs) ...",
              flush=True)
        cov_delta = coverage_delta(sim.pool, cfg, str(device), min(args.num_envs, args.coverage_envs))

    rays = n * r * r
    yardstick_ms = bare_cast_ms + bare_dda_ms
    out = {
        "device": str(device),
        "device_name": device.name if device.is_cuda else "cpu",
        "num_envs": n,
        "res": r,
        "obs_res": cfg.obs_res,
        "color": cfg.color,
        "bvh_constructor": sim.pool.bvh[0] or "default",
        "bvh_leaf_size": cfg.bvh_leaf_size or "default",
        "cast_tiles": cfg.cast_tiles,
        "collision_pieces": cfg.collision_pieces,
        "fuse_hit_marking": cfg.fuse_hit_marking,
        "cast_max_registers": cfg.cast_max_registers,
        "walk_max_registers": cfg.walk_max_registers,
        "grid_res": cfg.grid_res,
        "integrate_res": rays_res,
        "integrate_max_block": cfg.integrate_max_block,
        "graph": bool(sim._graphs is not None),
        "scenes": kind,
        "num_scenes": len(scenes),
        "mean_triangles": float(np.mean(tris)),
        "hit_fraction": hit_fraction,
        "collided_fraction": collided_fraction,
        "kernels": kernels,
        "parts": parts,
        "parts_same_grid": same,
        "parts_same_collisions": same_moves,
        "step_ms": step_ms,
        "bare_cast_ms": bare_cast_ms,
        "bare_dda_ms": bare_dda_ms,
        "step_to_cast_ratio": step_ms / bare_cast_ms,
        "yardstick_env_steps_per_s": n / yardstick_ms * 1e3,
        "step_to_yardstick_throughput": yardstick_ms / step_ms,
        "rays_per_s": rays / step_ms * 1e3,
        "env_steps_per_s": n / step_ms * 1e3,
        "bytes_per_env": sim.bytes_per_env(),
        "bytes_per_env_core": bytes_core,
        "bytes_per_env_buffers": sim.bytes_per_env_by_buffer(),
        "obs_grid_bytes_per_env": (obs_grid[0].numel() * 4) if obs_grid is not None else 0,
        "coverage_delta": cov_delta,
    }
    out["targets"] = {name: ok for name, ok in targets(out)}
    return out


def report(out: dict) -> str:
    n, r = out["num_envs"], out["res"]
    lines = [f"gennbv-warp bench: {out['device_name']}, {n} envs, {r}^2 rays/env, {out['color']}, "
             f"BVH {out['bvh_constructor']}/leaf {out['bvh_leaf_size']} (integrate "
             f"{out['integrate_res'] or r}^2), casts {'in 4 x 8 tiles' if out.get('cast_tiles') else 'row-major'}, "
             f"collision {collision_threads(out.get('collision_pieces', 1))}, "
             f"{'hits marked in the cast' if out.get('fuse_hit_marking') else 'hits marked by integrate_hits'}, "
             f"at most {out.get('cast_max_registers') or 'any number of'} registers a cast (the bare one too) and "
             f"{out.get('walk_max_registers') or 'any number of'} a walk (the bare DDA too), "
             f"grid {out['grid_res']}^3, graph {'on' if out['graph'] else 'off'}, "
             f"{out['scenes']} (~{out['mean_triangles']:.0f} tris), {100 * out['hit_fraction']:.0f}% rays hit, "
             f"{100 * out['collided_fraction']:.1f}% moves collided",
             f"{'kernel':<16}{'ms':>10}{'rays/s':>14}{'env-steps/s':>14}"]
    rows = list(out["kernels"].items()) + [("STEP", out["step_ms"]), ("bare cast", out["bare_cast_ms"]),
                                           ("bare DDA", out["bare_dda_ms"])]
    for name, ms in rows:
        rate = (f"{n * r * r / ms * 1e3:>14.3g}{n / ms * 1e3:>14.3g}" if ms > 0 else f"{'-':>14}{'-':>14}")
        lines.append(f"{name:<16}{ms:>10.3f}{rate}")
    if out.get("parts"):
        lines.append("parts (alone, same buffers): " + ", ".join(f"{k} {ms:.3f}" for k, ms in out["parts"].items())
                     + " ms")
        if out.get("parts_same_grid"):
            lines.append("  the step's free-space grid from: " + ", ".join(
                f"{k.split(': ')[1]} {'yes' if ok else 'NO'}" for k, ok in out["parts_same_grid"].items()))
        for k, share in out.get("parts_same_collisions", {}).items():
            lines.append(f"  {k}: the step's collision outcome on {100 * share:.2f} % of the moves")
    lines.append(f"step / bare cast = {out['step_to_cast_ratio']:.2f}; step throughput = "
                 f"{out['step_to_yardstick_throughput']:.2f} x the cast+DDA yardstick "
                 f"({out['yardstick_env_steps_per_s']:.3g} env-steps/s)")
    lines.append(f"memory: {out['bytes_per_env'] / 1024:.1f} KiB per env ({out['bytes_per_env']:.0f} B; before "
                 f"binding the grid observation {out['bytes_per_env_core']:.0f} B)")
    lines.append("  by buffer (B/env): " + ", ".join(f"{k} {v:.0f}" for k, v in out["bytes_per_env_buffers"].items()
                                                     if v >= 64) + ", others < 64 each")
    if out["obs_grid_bytes_per_env"]:
        lines.append(f"  (the caller's bound grid observation, not counted: {out['obs_grid_bytes_per_env']} B/env)")
    if out["coverage_delta"] is not None:
        lines.append(f"coverage, integrate_res {out['integrate_res']} vs every pixel: mean |delta| = "
                     f"{100 * out['coverage_delta']:.2f} points")
    for name, ok in targets(out):
        lines.append(f"target {name}: {'met' if ok else 'MISSED'}")
    return "\n".join(lines)


def targets(out: dict) -> list[tuple[str, bool]]:
    """The performance targets (docs/performance.md) that apply to this run's configuration."""
    t = []
    if out["device"] == "cpu":
        t.append(("CPU step <= 1.5 x bare cast", out["step_to_cast_ratio"] <= 1.5))
    else:
        if out["res"] == 64 and out["num_envs"] >= 4096:
            t.append((">= 1 M env-steps/s at 64^2", out["env_steps_per_s"] >= 1e6))
            t.append(("step <= 1.5 x bare cast", out["step_to_cast_ratio"] <= 1.5))
        if out["res"] >= 400:
            t.append((">= 60 k env-steps/s at 400^2", out["env_steps_per_s"] >= 6e4))
    if out["coverage_delta"] is not None:
        t.append(("coverage within 1 point of per-ray", out["coverage_delta"] <= 0.01))
    if out["res"] == 64 and out["grid_res"] == 20 and out["color"] == "gray":  # RGB frames are 3 x the grey ones
        t.append(("<= 100 KB per env (simulator buffers)", out["bytes_per_env"] <= 100_000))
    return t


def check_args(args: argparse.Namespace) -> None:
    """``UsageError`` for a count or size out of range, a device this machine lacks, or a ``--json`` path whose
    folder does not exist or that cannot be written, before any scene is built (``SimCfg`` checks its own)."""
    check_device(args.device)
    require_at_least(args, 1, "num_envs", "res", "grid_res", "iters", "scenes", "coverage_envs", "collision_pieces")
    require_at_least(args, 0, "integrate_res", "integrate_max_block", "move_waypoints", "cast_max_registers",
                     "walk_max_registers")
    check_output_file("--json", args.json, new_folders=False)  # the JSON is written into an existing folder


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gennbv_warp.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu",
                    help="cuda, cuda:<i> or cpu (default: cuda where there is one)")
    ap.add_argument("--num_envs", type=int, default=None, help="default: 4096 on CUDA, 64 on CPU")
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--integrate_res", type=int, default=None,
                    help="integrate a strided integrate_res^2 subset of the rays (default: SimCfg's rule, 32 or blocks "
                         "of at most 8 x 8 px; 0: every pixel)")
    ap.add_argument("--integrate_max_block", type=int, default=None,
                    help="largest pixel block side of the integration (default: SimCfg's 8; 0: no limit)")
    ap.add_argument("--grid_res", type=int, default=20)
    ap.add_argument("--graph", action=argparse.BooleanOptionalAction, default=True, help="CUDA graph (CUDA only)")
    ap.add_argument("--obs_grid", action=argparse.BooleanOptionalAction, default=True,
                    help="write the grid observation (occupancy probability) into a bound task-like buffer")
    ap.add_argument("--per_ray_reference", action=argparse.BooleanOptionalAction, default=True,
                    help="check a strided integration's coverage against the per-ray one (coverage_delta)")
    ap.add_argument("--iters", type=int, default=None, help="timed repetitions (default: 50 on CUDA, 4 on CPU)")
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--color", choices=("gray", "rgb"), default="gray", help="SimCfg.color: the camera's images")
    ap.add_argument("--bvh", choices=BVH_CONSTRUCTORS, default=None,
                    help="SimCfg.bvh_constructor (default: the device's, cubql on CUDA, sah on the CPU)")
    ap.add_argument("--bvh_leaf_size", type=int, default=None, help="SimCfg.bvh_leaf_size (default: Warp's)")
    ap.add_argument("--cast_tiles", action=argparse.BooleanOptionalAction, default=SimCfg.cast_tiles,
                    help="SimCfg.cast_tiles: the casts' threads (the bare cast's too) in 4 x 8 pixel tiles (or not: "
                         "row-major)")
    ap.add_argument("--collision_pieces", type=int, default=SimCfg.collision_pieces,
                    help="SimCfg.collision_pieces: threads a segment of a move in the collision test (1: one a move)")
    ap.add_argument("--fuse_hit_marking", action=argparse.BooleanOptionalAction, default=SimCfg.fuse_hit_marking,
                    help="SimCfg.fuse_hit_marking: the cast marks its hits (no integrate_hits launch)")
    ap.add_argument("--cast_max_registers", type=int, default=SimCfg.cast_max_registers,
                    help="SimCfg.cast_max_registers: the casts' (the bare cast's too) registers a thread at most on CUDA "
                         "(0: no cap)")
    ap.add_argument("--walk_max_registers", type=int, default=SimCfg.walk_max_registers,
                    help="SimCfg.walk_max_registers: the walks' (the bare DDA's too) registers a thread at most on "
                         "CUDA (0: no cap)")
    ap.add_argument("--primitives", action="store_true", help="merged trimesh primitives instead of houses")
    ap.add_argument("--move_waypoints", type=int, default=0,
                    help="SimCfg.move_waypoints: points a move is swept through (along its segment here)")
    ap.add_argument("--parts", action="store_true",
                    help="also time the variants of bench_parts: the collision test and the cast order the step does "
                         "not use, the cast without the frame ring, integrate's parts without atomics / fine voxels")
    ap.add_argument("--coverage_envs", type=int, default=256, help="envs for the integrate_res coverage check")
    ap.add_argument("--json", default=None, help="write the results to this file")
    args = ap.parse_args(argv)
    check_args(args)
    quiet_startup()
    cuda = wp.get_device(args.device).is_cuda
    if args.num_envs is None:
        args.num_envs = 4096 if cuda else 64
    if args.iters is None:
        args.iters = 50 if cuda else 4
    out = run(args)
    print(report(out))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
        print(f"[bench] wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "python -m gennbv_warp.bench"))
