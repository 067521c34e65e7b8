"""The step's kernels taken apart for ``python -m gennbv_warp.bench --parts``: the free-space walks without their
atomics, the hit marking without the fine surface voxels, and the grey cast without the frame ring. Each runs over
the simulator's own buffers at its current view, against the step's own ``integrate_walks``, ``integrate_hits`` and
``cast`` of the same run (profile before changing a kernel: docs/performance.md)."""

from __future__ import annotations

import warp as wp

from .kernels import camera, coverage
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
    }
    if sim.cfg.color == "gray":  # the grey cast writing a full-size grey image instead of shifting the frame ring
        im, no_ring = sim._images, camera.Images()
        no_ring.depth, no_ring.rgb, no_ring.frames, no_ring.hits = im.depth, im.rgb, im.frames, im.hits
        no_ring.gray = sim._gray if sim._gray is not None else wp.zeros((n, res, res), dtype=wp.float32, device=dev)
        no_ring.image_in_frames, no_ring.write_hits = 0, im.write_hits
        parts["cast: no frame ring"] = launch(camera.cast_gray, (n, res, res), [
            sim._ones, sim._cams, sim._scene_ids, sim.pool.mesh_ids, sim.pool.face_albedo, sim.pool.face_offset,
            sim._colors, float(sim.cfg.far), float(sim.cfg.ambient), no_ring])
    return parts
