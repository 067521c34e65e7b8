"""Fine ground-truth surface voxels: the hit -> voxel lookup over every scene's brick map (4^3 voxels a brick,
built by ``gennbv_warp.pool.ScenePool``), O(1) per hit. A voxel's index is its seen bit in the surface coverage."""

import warp as wp

from .grid import divide
from .rows import table_at

wp.set_module_options({"enable_backward": False})


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return __popcll((unsigned long long)x);
#else
    return __builtin_popcountll((unsigned long long)x);
#endif
""")
def popcount64(x: wp.uint64) -> int:
    """Set bits of the 64-bit word x."""
    ...


@wp.struct
class FineLookup:
    """The fine ground-truth voxels of every scene as brick maps (built by ``gennbv_warp.pool.ScenePool``; see its
    docstring): per scene s the lattice ``origin[s]`` (metres), voxel ``size[s]`` and ``dims[s]``, and the brick map
    ``brick_dims``, ``brick_table`` (from ``brick_table_offset[s]``), ``brick_mask`` / ``brick_base`` (from
    ``brick_offset[s]``)."""

    origin: wp.array(dtype=wp.vec3)
    size: wp.array(dtype=wp.float32)
    inv_size: wp.array(dtype=wp.float32)  # ``grid.exact_reciprocal(size)``
    dims: wp.array(dtype=wp.vec3i)
    brick_dims: wp.array(dtype=wp.vec3i)
    brick_table: wp.array(dtype=wp.int32)
    brick_table_offset: wp.array(dtype=wp.int32)
    brick_mask: wp.array(dtype=wp.uint64)
    brick_base: wp.array(dtype=wp.int32)
    brick_offset: wp.array(dtype=wp.int32)


@wp.func
def brick_find(c: wp.vec3i, scene: int, fl: FineLookup):
    """Index of the fine ground-truth voxel c (lattice coordinates) of the scene, or -1 (see ScenePool)."""
    dims = table_at(fl.dims, scene)
    if c[0] < 0 or c[1] < 0 or c[2] < 0 or c[0] >= dims[0] or c[1] >= dims[1] or c[2] >= dims[2]:
        return -1
    bd = table_at(fl.brick_dims, scene)
    brick = (c[0] >> 2) + bd[0] * ((c[1] >> 2) + bd[1] * (c[2] >> 2))
    b = table_at(fl.brick_table, table_at(fl.brick_table_offset, scene) + brick)
    if b < 0:
        return -1
    bit = wp.uint64((c[0] & 3) + 4 * ((c[1] & 3) + 4 * (c[2] & 3)))  # c >= 0 here
    k = table_at(fl.brick_offset, scene) + b  # the occupied brick's mask and base
    m = table_at(fl.brick_mask, k)
    if ((m >> bit) & wp.uint64(1)) == wp.uint64(0):
        return -1
    return table_at(fl.brick_base, k) + popcount64(m & ((wp.uint64(1) << bit) - wp.uint64(1)))


@wp.func
def fine_voxel_index(p: wp.vec3, scene: int, fl: FineLookup):
    """Index of the fine ground-truth voxel holding scene point p, or -1. A point within 1e-3 voxel of a voxel
    face also finds the voxel across it (axis-aligned faces of the mesh lie on voxel faces, where float rounding
    decides the side): the voxel itself first, then across each near face, then across all of them."""
    rel = p - table_at(fl.origin, scene)
    size = table_at(fl.size, scene)
    inv = table_at(fl.inv_size, scene)
    g = wp.vec3(divide(rel[0], size, inv), divide(rel[1], size, inv), divide(rel[2], size, inv))
    c = wp.vec3i(int(wp.floor(g[0])), int(wp.floor(g[1])), int(wp.floor(g[2])))
    f = brick_find(c, scene, fl)
    if f >= 0:
        return f
    eps = 1.0e-3
    flip = wp.vec3i(0, 0, 0)
    for a in range(3):
        fr = g[a] - float(c[a])
        if fr < eps:
            flip[a] = -1
        elif fr > 1.0 - eps:
            flip[a] = 1
    if flip[0] == 0 and flip[1] == 0 and flip[2] == 0:
        return -1
    for a in range(4):
        q = c
        if a < 3:
            if flip[a] == 0:
                continue
            q[a] = q[a] + flip[a]
        else:
            q = c + flip
        f = brick_find(q, scene, fl)
        if f >= 0:
            return f
    return -1
