"""The step's kernels taken apart for ``python -m gennbv_warp.bench --parts``: the free-space walks without their
atomics, the hit marking without the fine surface voxels, both in the casts' 4 x 8 tile order, the collision test
the step does not run (one thread a move, or a thread a piece of a segment: ``SimCfg.collision_pieces``), and the
grey cast in the other thread order (``SimCfg.cast_tiles``) and without the frame ring, the grey cast with the hits
marked in it (``SimCfg.fuse_hit_marking``; also without the fine voxels) or without, and the casts (the bare one
too) and the walks compiled with other caps on their registers (more warps resident against spills:
``SimCfg.cast_max_registers``, ``walk_max_registers``). Each runs over the simulator's own buffers at its current
view, against the step's own launches of the same run (profile before changing a kernel: docs/performance.md)."""

from __future__ import annotations

import numpy as np
import warp as wp

from .kernels import camera, cast_marked, collision, coverage
from .kernels import occupancy as occ
from .kernels.grid import Grid
from .kernels.register_cap import register_capped
from .simulator import COLLISION_LAUNCHES

wp.set_module_options({"enable_backward": False})


@wp.kernel
def walks_no_atomics(cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32), blocks: occ.RayBlocks,
                     grid: Grid, sink: wp.array2d(dtype=wp.int32)):
    """The same walks adding nothing: the cells they pass summed in a register, one store a thread."""
    n, k = occ.env_block(wp.tid(), blocks)
    s, cf, c_end = occ.block_traversal(cams, depth, blocks, grid, n, k)
    acc = int(0)
    w = occ.walk_start(s, grid.res)
    while w.state == occ.WALKING:
        passed = w.lin
        w = occ.walk_next(w, s)
        if w.state != occ.AT_LAST:
            acc += passed
    sink[n, k] = acc + w.lin


@wp.kernel
def walks_tiled(active: wp.array(dtype=wp.int32), cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32),
                blocks: occ.RayBlocks, grid: Grid, log_odds: wp.array2d(dtype=wp.int32)):
    """``integrate_walks`` in 4 x 8 tiles of blocks (dim (N, ``camera.cast_threads(r, r, True)``)): a warp's 32 walks
    are a 4 x 8 tile of blocks (``camera.tile_pixel``) rather than 32 blocks of one row, so their lengths and cells
    are more alike (the same sums)."""
    n, t = wp.tid()
    rr = blocks.rays_res
    a, b, inside = camera.cast_pixel(t, rr, rr, 1)
    if active[n] != 0 and inside:
        occ.walk_block(cams, depth, blocks, grid, n, a * rr + b, log_odds)


@wp.kernel
def hits_tiled(active: wp.array(dtype=wp.int32), cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32),
               blocks: occ.RayBlocks, grid: Grid, log_odds: wp.array2d(dtype=wp.int32), scan: coverage.ScanMarks,
               seen: coverage.SurfaceMarks):
    """``integrate_hits`` in 4 x 8 tiles of blocks, as ``walks_tiled`` (the same marks and sums)."""
    n, t = wp.tid()
    rr = blocks.rays_res
    a, b, inside = camera.cast_pixel(t, rr, rr, 1)
    if active[n] != 0 and inside:
        h = depth.shape[1]
        r0, r1, q0, q1 = occ.block_rows_cols(h, depth.shape[2], rr, a, b)
        occ.block_hits(cams, depth, n, r0, r1, q0, q1, blocks.far, rr < h, grid, log_odds, scan, seen)


def collision_threads(pieces: int) -> str:
    """How the collision test of ``pieces`` (``SimCfg.collision_pieces``) is spread, in words."""
    return "one thread a move" if pieces == 1 else f"{pieces} threads a segment"


def other_collision(sim) -> tuple[str, object]:
    """(name, callable) of the collision test the step does not run: the one-thread-a-move ``collide`` beside
    ``collide_pieces`` + ``apply_moves`` (``SimCfg.collision_pieces``), or those with ``collision.COLLISION_PIECES``
    beside ``collide``. It runs from ``sim``'s current poses, restored before each run, as the bench does for the
    step's test, whose restore time it subtracts."""
    cfg = sim.cfg
    pieces = 1 if cfg.collision_pieces > 1 else collision.COLLISION_PIECES
    other = collision.collision_rule(cfg.collision_radius, cfg.collision_substep, cfg.pose_lo, cfg.pose_hi, pieces)
    hit = wp.zeros(sim.num_envs, dtype=wp.int32, device=sim.device) if pieces > 1 else None
    cmds = [c for _, c in sim._collision_commands(other, hit)]
    start = wp.clone(sim._poses)

    def run():
        wp.copy(sim._poses, start)
        for c in cmds:
            c.launch()
    run.start = start
    return f"collide: {collision_threads(pieces)}", run


def same_collisions(sim, run) -> float:
    """The share of the moves on which ``other_collision``'s ``run`` decides as the step's test, both from the poses
    it restores (the sphere traces sample other points: a move passing 0.97-1 r from the mesh may differ). The poses
    are left at the step's outcome."""
    run()
    other = sim._collided.numpy().copy()
    wp.copy(sim._poses, run.start)
    for name, cmd in sim._step_cmds:
        if name in COLLISION_LAUNCHES:
            cmd.launch()
    return float((sim._collided.numpy() == other).mean())


def cast_launch(sim, images: camera.Images, tiles: bool):
    """The step's grey cast into ``images``, its threads in 4 x 8 pixel tiles or row-major (``tiles``)."""
    n, res = sim.num_envs, sim.cfg.res
    images.pixel_tiles = int(tiles)
    return wp.launch(camera.cast_gray, (n, camera.cast_threads(res, res, tiles)), sim._cast_inputs(sim._ones, images),
                     device=sim.device, record_cmd=True).launch


# the register caps tried besides the step's (``SimCfg.cast_max_registers``, ``walk_max_registers``): sm_90 with
# 256-thread blocks holds 3 blocks an SM at <= 80 registers, 4 at <= 64, 5 at <= 48, 6 at <= 40, 8 at <= 32
PART_REGISTER_CAPS = {"cast + hit marking": (None, 56), "cast": (None,), "bare cast": (None,),
                      "integrate_walks": (None, 48, 32)}


def register_variants(sim) -> dict:
    """{name: launch} of the grey cast the step does not run (with its hits marked in it, or without), and of the
    casts (the bare one into a scratch image) and walks at other register caps (``PART_REGISTER_CAPS``)."""
    n, res, pool, cfg = sim.num_envs, sim.cfg.res, sim.pool, sim.cfg
    dim = (n, camera.cast_threads(res, res, cfg.cast_tiles))
    base = sim._cast_inputs(sim._ones, sim._images[sim._ring.newest])
    marked, plain = (cast_marked.cast_gray_marked, base + [sim._hit_marks]), (camera.cast_gray, base)
    scratch = wp.zeros((n, res, res), dtype=wp.float32, device=sim.device)
    bare = (camera.cast_depth, [sim._cams, sim._scene_ids, pool.mesh_ids, float(cfg.far), int(cfg.cast_tiles),
                                scratch])
    rr = sim._rays_res
    walks = (occ.integrate_walks, [sim._ones, sim._cams, sim._depth, sim._ray_blocks, sim._grid, sim._log_odds_2d])
    kernels = {"cast + hit marking": marked, "cast": plain, "bare cast": bare, "integrate_walks": walks}
    step_cast = "cast + hit marking" if cfg.fuse_hit_marking else "cast"
    out = {}
    for name, (kernel, inputs) in kernels.items():
        step_cap = cfg.walk_max_registers if name == "integrate_walks" else cfg.cast_max_registers
        in_step = name in (step_cast, "integrate_walks", "bare cast")  # the bench times these at the step's cap
        for cap in dict.fromkeys(PART_REGISTER_CAPS[name] + (() if in_step else (step_cap,))):
            if in_step and cap == step_cap:
                continue
            launch = wp.launch(register_capped(kernel, cap), n * rr * rr if name == "integrate_walks" else dim,
                               inputs, device=sim.device, record_cmd=True).launch
            out[f"{name}: {'any number of' if cap is None else f'<= {cap}'} registers"] = launch
    return out


def part_launches(sim) -> dict:
    """{name: launch} of the parts for ``sim`` (a Simulator after a step). The marking adds to its grid and coverage
    bits: time them, then reset the simulator before using its state."""
    n, rr, res, dev = sim.num_envs, sim._rays_res, sim.cfg.res, sim.device
    grid_args = [sim._ones, sim._cams, sim._depth, sim._ray_blocks, sim._grid]
    no_seen = coverage.SurfaceMarks()
    no_seen.mark = 0
    sink = wp.zeros((n, rr * rr), dtype=wp.int32, device=dev)

    def launch(kernel, dim, inputs):
        return wp.launch(kernel, dim=dim, inputs=inputs, device=dev, record_cmd=True).launch

    parts = {
        "integrate_hits: no fine voxels": launch(occ.integrate_hits, (n, rr, rr), grid_args + [
            sim._log_odds_2d, sim._scan_marks, no_seen]),
        "integrate_walks: no atomics": launch(walks_no_atomics, n * rr * rr, grid_args[1:] + [sink]),
        "integrate_hits: 4 x 8 tiles": launch(hits_tiled, (n, camera.cast_threads(rr, rr, True)), grid_args + [
            sim._log_odds_2d, sim._scan_marks, sim._surface_marks]),
        "integrate_walks: 4 x 8 tiles": launch(walks_tiled, (n, camera.cast_threads(rr, rr, True)),
                                               grid_args + [sim._log_odds_2d]),
    }
    name, parts[name] = other_collision(sim)
    if sim.cfg.color != "gray":
        return parts
    # the grey cast in the other thread order, writing a full-size grey image instead of into the frame ring, and
    # the marked cast without the fine voxels
    images = sim._images[sim._ring.newest]
    tiles, no_ring = sim.cfg.cast_tiles, camera.struct_copy(images, camera.Images)
    no_ring.gray = sim._gray if sim._gray is not None else wp.zeros((n, res, res), dtype=wp.float32, device=dev)
    no_ring.image_in_frames = 0
    other_order = camera.struct_copy(images, camera.Images)
    parts["cast: row order" if tiles else "cast: 4 x 8 tiles"] = cast_launch(sim, other_order, not tiles)
    parts["cast: no frame ring"] = cast_launch(sim, no_ring, tiles)
    no_voxels = camera.struct_copy(sim._hit_marks, cast_marked.HitMarks)
    no_voxels.seen = coverage.SurfaceMarks()
    no_voxels.seen.mark = 0
    parts["cast + hit marking: no fine voxels"] = launch(
        register_capped(cast_marked.cast_gray_marked, sim.cfg.cast_max_registers),
        (n, camera.cast_threads(res, res, tiles)), sim._cast_inputs(sim._ones, images) + [no_voxels])
    if sim.device.is_cuda:  # the register caps are CUDA's (``__maxnreg__``)
        parts.update(register_variants(sim))
    return parts


def same_walks(sim, parts: dict) -> dict:
    """{name: True when the part gives the clamped grid of the step's ``integrate_walks``} for the walk variants
    that add to the grid (run once each from a cleared grid; the grid is left cleared: reset the simulator after).
    Clamped at l_min, as ``update_cells`` does: which adds to cells already at l_min the walks skip depends on the
    order the threads run in."""
    grid = sim._log_odds_2d

    def cleared_then(launch):
        grid.zero_()
        launch()
        return np.maximum(grid.numpy(), sim.cfg.l_min)

    want = cleared_then(dict(sim._step_cmds)["integrate_walks"].launch)
    out = {k: bool(np.array_equal(cleared_then(f), want)) for k, f in parts.items()
           if k.startswith("integrate_walks:") and "no atomics" not in k}
    grid.zero_()
    return out
