"""Ground truth and coverage: ground-truth cells at reset, clamp + classify + coverage count after each update.

Bit sets are int32 words: bit b of word w is element 32 w + b. Per-env counts use launches of dim (N, chunks), each
thread looping over a strided share of its env's elements, so no counter sees more than ``chunks`` atomic adds. The
marks of a view set bits with atomics whose old value nobody waits for (``mark_bit``); ``update_cells`` counts the
bits anew after each view (popcounts over a few hundred words an env), so the casts that mark them never stall on
an atomic's round trip.
"""

import warp as wp

from .fine_lookup import FineLookup, fine_voxel_index
from .grid import Grid, grid_coords
from .placement import EnvPlacement
from .rows import load_group, row_at, store_group, table_at

wp.set_module_options({"enable_backward": False})

# update_cells_x4 at 4096 envs x 64 threads is one wave of an H100 only at <= 32 registers a thread (full occupancy;
# docs/performance.md, row 32)
UPDATE_CELLS_MAX_REGISTERS = 32


@wp.struct
class ScanMarks:
    """The scanned cells (scanned coverage): the per-env bit set [N, words] of the grid cells some depth point has
    fallen in since the reset, ``scan_bits`` (any cell; ``update_cells`` counts those that are ground truth)."""

    scan_bits: wp.array2d(dtype=wp.int32)


@wp.struct
class SurfaceMarks:
    """The seen fine surface voxels (surface coverage): with ``mark`` != 0, the fine voxel of each hit of env n
    (``fine``, of scene ``scene_ids[n]``) sets its bit in ``seen_bits`` [N, words]; ``mark`` = 0 marks nothing (the
    benchmark's bare DDA)."""

    mark: int
    scene_ids: wp.array(dtype=wp.int32)
    fine: FineLookup
    seen_bits: wp.array2d(dtype=wp.int32)


@wp.struct
class CoverageCounts:
    """Per-env coverage state, all [N]: the count of ground-truth cells ``gt``; the counts of the current update
    (``update_cells``) of seen fine voxels ``seen``, occupied ground-truth cells ``occ`` and scanned ground-truth
    cells ``scan``; the three CRs ``occupancy``, ``scanned`` and ``surface``."""

    gt: wp.array(dtype=wp.int32)
    seen: wp.array(dtype=wp.int32)
    occ: wp.array(dtype=wp.int32)
    scan: wp.array(dtype=wp.int32)
    occupancy: wp.array(dtype=wp.float32)
    scanned: wp.array(dtype=wp.float32)
    surface: wp.array(dtype=wp.float32)


@wp.struct
class OccupancyProb:
    """Optional output of ``update_cells``: with ``write`` != 0, ``prob`` [N, R^3] (any row stride) = ``lut``[L -
    l_min], the sigmoid of the log-odds tabulated over [l_min, l_max]."""

    write: int
    lut: wp.array(dtype=wp.float32)
    prob: wp.array2d(dtype=wp.float32)


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return __popc((unsigned int)x);
#else
    return __builtin_popcount((unsigned int)x);
#endif
""")
def popcount32(x: wp.int32) -> int:
    """Set bits of the 32-bit word x."""
    ...


@wp.func
def mark_bit(bits: wp.array2d(dtype=wp.int32), n: int, k: int):
    """Set bit k of env n (the old word is not read back: ``update_cells`` counts the bits)."""
    wp.atomic_or(bits, n, k >> 5, int(1) << (k & 31))


@wp.func
def set_bit(bits: wp.array2d(dtype=wp.int32), n: int, k: int, count: wp.array(dtype=wp.int32)):
    """Set bit k of env n; count it in count[n] if it was not set yet."""
    word = k >> 5
    bit = int(1) << (k & 31)
    if (bits[n, word] & bit) == 0:
        old = wp.atomic_or(bits, n, word, bit)
        if (old & bit) == 0:
            wp.atomic_add(count, n, 1)


@wp.func
def mark_scanned(scan: ScanMarks, n: int, k: int):
    """A depth point fell in grid cell k of env n: set its scanned bit."""
    mark_bit(scan.scan_bits, n, k)


@wp.func
def mark_seen(seen: SurfaceMarks, n: int, p_s: wp.vec3, prev: int):
    """Mark the fine voxel of env n's scene-frame hit point p_s as seen, unless it is ``prev`` (the previous hit's
    voxel) or none; returns the voxel to pass as ``prev`` next (p_s's, or ``prev`` when p_s has none)."""
    k = fine_voxel_index(p_s, seen.scene_ids[n], seen.fine)
    if k >= 0 and k != prev:
        mark_bit(seen.seen_bits, n, k)
        return k
    return prev


@wp.kernel
def mark_gt(
    active: wp.array(dtype=wp.int32),
    placement: EnvPlacement,
    surf_points: wp.array(dtype=wp.vec3),
    surf_offset: wp.array(dtype=wp.int32),
    grid: Grid,
    chunks: int,
    gt_bits: wp.array2d(dtype=wp.int32),
    gt_count: wp.array(dtype=wp.int32),
):
    """dim (N, chunks): mark the grid cells holding the env's scene surface points, placed by its transform
    world = t + s Rz(yaw) p; gt_count[n] counts the distinct cells (zero on entry)."""
    n, c = wp.tid()
    if active[n] == 0:
        return
    sc = placement.scene[n]
    cy = wp.cos(placement.yaw[n])
    sy = wp.sin(placement.yaw[n])
    s = placement.scale[n]
    t = placement.translation[n]
    res = grid.res
    for p in range(surf_offset[sc] + c, surf_offset[sc + 1], chunks):
        q = surf_points[p]
        x = t + s * wp.vec3(cy * q[0] - sy * q[1], sy * q[0] + cy * q[1], q[2])
        g = grid_coords(grid, x)
        ix = int(wp.floor(g[0]))
        iy = int(wp.floor(g[1]))
        iz = int(wp.floor(g[2]))
        if ix >= 0 and iy >= 0 and iz >= 0 and ix < res and iy < res and iz < res:
            set_bit(gt_bits, n, ix + res * (iy + res * iz), gt_count)


@wp.func
def occupied_gt(lv: int, gt: int, grid: Grid):
    """1 if a cell holding lv (clamped) is an occupied ground-truth cell; ``gt``: its ground-truth bit as masked out
    of its word (nonzero: set)."""
    return wp.where(lv > grid.l_occ and gt != 0, 1, 0)


@wp.func
def update_cell(log_odds: wp.array2d(dtype=wp.int32), gt_bits: wp.array2d(dtype=wp.int32), grid: Grid,
                out: OccupancyProb, n: int, m: int, v: int):
    """Cell m of env n, holding v: clamped to [l_min, l_max] (written back if it changes), its probability written
    (``out.write``); returns 1 if it is an occupied ground-truth cell, else 0."""
    lv = wp.clamp(v, grid.l_min, grid.l_max)
    if lv != v:
        log_odds[n, m] = lv
    if out.write != 0:
        out.prob[n, m] = out.lut[lv - grid.l_min]
    return occupied_gt(lv, gt_bits[n, m >> 5] & (int(1) << (m & 31)), grid)


@wp.func
def count_bits(gt_bits: wp.array2d(dtype=wp.int32), scan_bits: wp.array2d(dtype=wp.int32),
               seen_bits: wp.array2d(dtype=wp.int32), chunks: int, counts: CoverageCounts, n: int, c: int):
    """Thread c of env n's share of the bit counts: scanned ground-truth cells into ``counts.scan``, seen fine
    voxels into ``counts.seen``."""
    scanned = int(0)
    for w in range(c, scan_bits.shape[1], chunks):
        scanned += popcount32(row_at(scan_bits, n, w) & row_at(gt_bits, n, w))
    if scanned > 0:
        wp.atomic_add(counts.scan, n, scanned)
    seen = int(0)
    for w in range(c, seen_bits.shape[1], chunks):
        seen += popcount32(row_at(seen_bits, n, w))
    if seen > 0:
        wp.atomic_add(counts.seen, n, seen)


@wp.kernel
def update_cells(
    active: wp.array(dtype=wp.int32),
    log_odds: wp.array2d(dtype=wp.int32),
    gt_bits: wp.array2d(dtype=wp.int32),
    scan_bits: wp.array2d(dtype=wp.int32),
    seen_bits: wp.array2d(dtype=wp.int32),
    grid: Grid,
    chunks: int,
    counts: CoverageCounts,
    out: OccupancyProb,
):
    """dim (N, chunks), grid viewed as [N, R^3]: clamp the log-odds to [l_min, l_max]; count occupied (L > l_occ)
    ground-truth cells into ``counts.occ``, scanned ground-truth cells into ``counts.scan`` and seen fine voxels into
    ``counts.seen`` (all zero on entry); optionally write the occupancy probability (``out``, e.g. into a channel of
    the caller's observation buffer)."""
    n, c = wp.tid()
    if active[n] == 0:
        return
    cnt = int(0)
    for m in range(c, log_odds.shape[1], chunks):
        cnt += update_cell(log_odds, gt_bits, grid, out, n, m, log_odds[n, m])
    if cnt > 0:
        wp.atomic_add(counts.occ, n, cnt)
    count_bits(gt_bits, scan_bits, seen_bits, chunks, counts, n, c)


@wp.struct
class OccupancyProb4:
    """``OccupancyProb`` for ``update_cells_x4``: ``prob`` viewed as [N, R^3 / 4] groups of 4 cells."""

    write: int
    lut: wp.array(dtype=wp.float32)
    prob: wp.array2d(dtype=wp.vec4)


@wp.kernel
def update_cells_x4(
    active: wp.array(dtype=wp.int32),
    log_odds4: wp.array2d(dtype=wp.vec4i),
    gt_bits: wp.array2d(dtype=wp.int32),
    scan_bits: wp.array2d(dtype=wp.int32),
    seen_bits: wp.array2d(dtype=wp.int32),
    grid: Grid,
    chunks: int,
    counts: CoverageCounts,
    out: OccupancyProb4,
):
    """``update_cells`` over groups of 4 cells, the grid viewed as [N, R^3 / 4] (R^3 a multiple of 4, rows 16-byte
    aligned): one 16-byte load, and one store of the probabilities, a group; the same clamp, probabilities and
    counts. Group q's ground-truth bits are bits 4 (q % 8) .. + 3 of word q / 8."""
    n, c = wp.tid()
    if active[n] == 0:
        return
    lo = grid.l_min
    hi = grid.l_max
    cnt = int(0)
    for q in range(c, log_odds4.shape[1], chunks):
        v = load_group(log_odds4, n, q)
        lv = wp.vec4i(wp.clamp(v[0], lo, hi), wp.clamp(v[1], lo, hi), wp.clamp(v[2], lo, hi), wp.clamp(v[3], lo, hi))
        if lv[0] != v[0] or lv[1] != v[1] or lv[2] != v[2] or lv[3] != v[3]:
            store_group(log_odds4, n, q, lv)
        if out.write != 0:
            lut = out.lut
            store_group(out.prob, n, q, wp.vec4(table_at(lut, lv[0] - lo), table_at(lut, lv[1] - lo),
                                                table_at(lut, lv[2] - lo), table_at(lut, lv[3] - lo)))
        g = row_at(gt_bits, n, q >> 3) >> ((q & 7) * 4)
        cnt += occupied_gt(lv[0], g & 1, grid) + occupied_gt(lv[1], g & 2, grid)
        cnt += occupied_gt(lv[2], g & 4, grid) + occupied_gt(lv[3], g & 8, grid)
    if cnt > 0:
        wp.atomic_add(counts.occ, n, cnt)
    count_bits(gt_bits, scan_bits, seen_bits, chunks, counts, n, c)


@wp.kernel
def update_envs(
    active: wp.array(dtype=wp.int32),
    scene_ids: wp.array(dtype=wp.int32),
    fine_offset: wp.array(dtype=wp.int32),
    counts: CoverageCounts,
):
    """dim N: coverage = occupied ground-truth cells / ground-truth cells (the paper's CR as its text defines it);
    scanned coverage = ground-truth cells a depth point has fallen in since the reset / ground-truth cells (the CR
    of GenNBV's released code); surface coverage = seen fine voxels / fine voxels of the scene. Zeroes the counts of
    ``update_cells`` for the next update."""
    n = wp.tid()
    if active[n] == 0:
        return
    g = counts.gt[n]
    cov = float(0.0)
    scov = float(0.0)
    if g > 0:
        cov = float(counts.occ[n]) / float(g)
        scov = float(counts.scan[n]) / float(g)
    counts.occupancy[n] = cov
    counts.scanned[n] = scov
    counts.occ[n] = 0
    counts.scan[n] = 0
    sc = scene_ids[n]
    nf = fine_offset[sc + 1] - fine_offset[sc]
    sf = float(0.0)
    if nf > 0:
        sf = float(counts.seen[n]) / float(nf)
    counts.surface[n] = sf
    counts.seen[n] = 0


@wp.kernel
def clear_bits(active: wp.array(dtype=wp.int32), bits: wp.array2d(dtype=wp.int32)):
    """Zero row n of a per-env bit set (or any int32 [N, M] buffer) for masked envs."""
    n, m = wp.tid()
    if active[n] != 0:
        bits[n, m] = 0


@wp.kernel
def clear_envs(
    active: wp.array(dtype=wp.int32),
    counts: CoverageCounts,
    collided: wp.array(dtype=wp.int32),
):
    """dim N: zero the per-env counts, ratios and collision flag of masked envs."""
    n = wp.tid()
    if active[n] != 0:
        counts.gt[n] = 0
        counts.seen[n] = 0
        counts.occ[n] = 0
        counts.scan[n] = 0
        collided[n] = 0
        counts.occupancy[n] = 0.0
        counts.scanned[n] = 0.0
        counts.surface[n] = 0.0


@wp.kernel
def uncovered_cells(
    gt_bits: wp.array2d(dtype=wp.int32),
    scan_bits: wp.array2d(dtype=wp.int32),
    log_odds: wp.array2d(dtype=wp.int32),
    grid: Grid,
    scanned: int,
    out: wp.array3d(dtype=wp.uint8),
):
    """dim (N, R^3), a privileged view of the ground truth: ``out[n, 0, m]`` = 1 for a ground-truth cell m of env n
    that the coverage has not counted yet (no depth point in it with ``scanned`` != 0, else not occupied:
    ``occupied_gt``), ``out[n, 1, m]`` = 1 for a ground-truth cell."""
    n, m = wp.tid()
    bit = int(1) << (m & 31)
    gt = gt_bits[n, m >> 5] & bit
    covered = occupied_gt(log_odds[n, m], gt, grid) != 0
    if scanned != 0:
        covered = (scan_bits[n, m >> 5] & bit) != 0
    out[n, 0, m] = wp.uint8(wp.where(gt != 0 and not covered, 1, 0))
    out[n, 1, m] = wp.uint8(wp.where(gt != 0, 1, 0))
