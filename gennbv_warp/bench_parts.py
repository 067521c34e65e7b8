"""The step's kernels taken apart for ``python -m gennbv_warp.bench --parts``: the free-space walks without their
atomics, the hit marking without the fine surface voxels, both in the casts' 4 x 8 tile order, the collision test
split over 8 threads a segment, and the grey cast without the frame ring. Each runs over the simulator's own buffers
at its current view, against the step's own ``integrate_walks``, ``integrate_hits`` and ``cast`` of the same run
(profile before changing a kernel: docs/performance.md)."""

from __future__ import annotations

import numpy as np
import warp as wp

from .kernels import camera, collision, coverage
from .kernels import occupancy as occ
from .kernels.grid import Grid

wp.set_module_options({"enable_backward": False})


@wp.kernel
def walks_no_atomics(cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32), blocks: occ.RayBlocks,
                     grid: Grid, sink: wp.array3d(dtype=wp.int32)):
    """The same walks adding nothing: the cells they pass summed in a register, one store a thread."""
    n, a, b = wp.tid()
    s, cf, c_end = occ.block_traversal(cams, depth, blocks, grid, n, a, b)
    acc = int(0)
    w = occ.walk_start(s, grid.res)
    for _it in range(3 * grid.res + 3):
        w, passed = occ.walk_next(w, s)
        acc += passed
        if w.state != occ.WALKING:
            break
    sink[n, a, b] = acc + w.lin


@wp.kernel
def walks_tiled(active: wp.array(dtype=wp.int32), cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32),
                blocks: occ.RayBlocks, grid: Grid, log_odds: wp.array2d(dtype=wp.int32)):
    """``integrate_walks`` in 4 x 8 tiles of blocks (dim (N, ``camera.cast_threads(r, r, True)``)): a warp's 32 walks
    are a 4 x 8 tile of blocks (``camera.tile_pixel``) rather than 32 blocks of one row, so their lengths and cells
    are more alike (the same sums)."""
    n, t = wp.tid()
    a, b = camera.tile_pixel(t, blocks.rays_res)
    if active[n] != 0:
        occ.walk_block(cams, depth, blocks, grid, n, a, b, log_odds)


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


COLLIDE_PIECES = 8  # threads a segment of a move in the split collision part


@wp.kernel
def collide_pieces(active: wp.array(dtype=wp.int32), target: wp.array2d(dtype=wp.float32),
                   placement: collision.EnvPlacement, mesh_ids: wp.array(dtype=wp.uint64),
                   rule: collision.CollisionRule, via: wp.array2d(dtype=wp.vec3), num_via: int,
                   poses: wp.array2d(dtype=wp.float32), pieces: int, hit: wp.array(dtype=wp.int32)):
    """``collision.collide``'s test over (N, (num_via + 1) pieces) threads: thread (n, m) sweeps the sphere along
    piece m % pieces of segment m // pieces of env n's move, the last piece also tests the segment's end against the
    pose box and the ground, and a collision raises hit[n]. The sphere trace restarts at each piece: the same
    guarantee, other sample points. 4096 moves are 4096 threads: the step's kernel is one long chain of BVH queries
    a thread, at low occupancy."""
    n, m = wp.tid()
    if active[n] == 0:
        return
    s = m // pieces
    a = wp.vec3(poses[n, 0], poses[n, 1], poses[n, 2])
    if s > 0:
        a = via[n, s - 1]
    b = wp.vec3(target[n, 0], target[n, 1], target[n, 2])
    if s < num_via:
        b = via[n, s]
    k = m - s * pieces
    pa = a + (b - a) * (float(k) / float(pieces))
    pb = a + (b - a) * (float(k + 1) / float(pieces))
    c = collision.sweep_hits(mesh_ids, placement, n, pa, pb, rule)
    if k == pieces - 1 and collision.outside_rule_box(b, rule) != 0:
        c = 1
    if c != 0:
        wp.atomic_max(hit, n, 1)


@wp.kernel
def apply_moves(active: wp.array(dtype=wp.int32), target: wp.array2d(dtype=wp.float32), reject: int,
                hit: wp.array(dtype=wp.int32), poses: wp.array2d(dtype=wp.float32),
                collided: wp.array(dtype=wp.int32)):
    """After ``collide_pieces``: collided[n] = hit[n] (hit cleared for the next step) and the move applied as
    ``collision.collide`` does (a non-finite target collides and is never stored)."""
    n = wp.tid()
    if active[n] == 0:
        return
    c = hit[n]
    hit[n] = 0
    if collision.target_finite(target, n) == 0:
        collided[n] = 1
        return
    collision.store_move(target, n, c, reject, poses, collided)


def split_collision(sim):
    """A callable running ``collide_pieces`` then ``apply_moves`` on ``sim``'s move from its current poses (restored
    before each run, as the bench does for ``collide``, whose restore time it subtracts)."""
    n, cfg, dev = sim.num_envs, sim.cfg, sim.device
    hit = wp.zeros(n, dtype=wp.int32, device=dev)
    start = wp.clone(sim._poses)
    segments = int(cfg.move_waypoints) + 1
    pieces = wp.launch(collide_pieces, dim=(n, segments * COLLIDE_PIECES), inputs=[
        sim._ones, sim._target, sim._placement, sim.pool.mesh_ids, sim._collision_rule, sim._via,
        int(cfg.move_waypoints), sim._poses, COLLIDE_PIECES, hit], device=dev, record_cmd=True)
    apply = wp.launch(apply_moves, dim=n, inputs=[sim._ones, sim._target, int(cfg.reject_colliding), hit, sim._poses,
                                                  sim._collided], device=dev, record_cmd=True)

    def run():
        wp.copy(sim._poses, start)
        pieces.launch()
        apply.launch()
    run.start = start
    return run


def same_collisions(sim, run) -> float:
    """The share of the moves on which ``split_collision``'s ``run`` decides as the step's ``collide``, both from
    the poses it restores (the sphere traces sample other points: a move passing 0.97-1 r from the mesh may differ).
    The poses are left at the step's outcome."""
    run()
    split = sim._collided.numpy().copy()
    wp.copy(sim._poses, run.start)
    dict(sim._step_cmds)["collide"].launch()
    return float((sim._collided.numpy() == split).mean())


def part_launches(sim) -> dict:
    """{name: launch} of the parts for ``sim`` (a Simulator after a step). The marking adds to its grid and coverage
    bits: time them, then reset the simulator before using its state."""
    n, rr, res, dev = sim.num_envs, sim._rays_res, sim.cfg.res, sim.device
    grid_args = [sim._ones, sim._cams, sim._depth, sim._ray_blocks, sim._grid]
    no_seen = coverage.SurfaceMarks()
    no_seen.mark = 0
    sink = wp.zeros((n, rr, rr), dtype=wp.int32, device=dev)

    def launch(kernel, dim, inputs):
        return wp.launch(kernel, dim=dim, inputs=inputs, device=dev, record_cmd=True).launch

    parts = {
        "integrate_hits: no fine voxels": launch(occ.integrate_hits, (n, rr, rr), grid_args + [
            sim._log_odds_2d, sim._scan_marks, no_seen]),
        "integrate_walks: no atomics": launch(walks_no_atomics, (n, rr, rr), grid_args[1:] + [sink]),
        "integrate_hits: 4 x 8 tiles": launch(hits_tiled, (n, camera.cast_threads(rr, rr, True)), grid_args + [
            sim._log_odds_2d, sim._scan_marks, sim._surface_marks]),
        "integrate_walks: 4 x 8 tiles": launch(walks_tiled, (n, camera.cast_threads(rr, rr, True)),
                                               grid_args + [sim._log_odds_2d]),
    }
    parts[f"collide: {COLLIDE_PIECES} threads a segment"] = split_collision(sim)
    if sim.cfg.color != "gray":
        return parts
    # the grey cast writing a full-size grey image instead of shifting the frame ring
    im, no_ring = sim._images, camera.Images()
    no_ring.depth, no_ring.rgb, no_ring.frames, no_ring.hits = im.depth, im.rgb, im.frames, im.hits
    no_ring.gray = sim._gray if sim._gray is not None else wp.zeros((n, res, res), dtype=wp.float32, device=dev)
    no_ring.image_in_frames, no_ring.write_hits, no_ring.pixel_tiles = 0, im.write_hits, im.pixel_tiles
    threads = camera.cast_threads(res, res, sim.cfg.cast_tiles)
    parts["cast: no frame ring"] = launch(camera.cast_gray, (n, threads), [
        sim._ones, sim._cams, sim._scene_ids, sim.pool.mesh_ids, sim.pool.face_albedo, sim.pool.face_normal,
        sim.pool.face_offset, sim._colors, float(sim.cfg.far), float(sim.cfg.ambient), no_ring])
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
