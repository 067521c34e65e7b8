"""Element access within one env's row of an [N, M] array whose rows are contiguous (our own buffers and the
16-byte group views of ``coverage.update_cells_x4``): the row's address once, then a 32-bit index an element.

Warp's own indexing multiplies each index by the array's runtime strides in 64 bits, and a 16-byte vector load or
store first tests the address's alignment at run time: over a grid update that is most of the instructions
(docs/performance.md, row 32). On CUDA the 16-byte groups load and store as one ``int4`` / ``float4`` access; the
caller guarantees 16-byte aligned rows of groups (``simulator._groups_of_4_fit``).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func_native("""
    const char* row = (const char*)a.data + (size_t)n * a.strides[0];
#if defined(__CUDA_ARCH__)
    const int4 g = reinterpret_cast<const int4*>(row)[q];
    return wp::vec4i(g.x, g.y, g.z, g.w);
#else
    const int32_t* g = reinterpret_cast<const int32_t*>(row) + 4 * q;
    return wp::vec4i(g[0], g[1], g[2], g[3]);
#endif
""")
def load_group(a: wp.array2d(dtype=wp.vec4i), n: int, q: int) -> wp.vec4i:
    """a[n, q], the rows contiguous 16-byte aligned groups."""
    ...


@wp.func_native("""
    char* row = (char*)a.data + (size_t)n * a.strides[0];
#if defined(__CUDA_ARCH__)
    reinterpret_cast<int4*>(row)[q] = make_int4(v[0], v[1], v[2], v[3]);
#else
    int32_t* g = reinterpret_cast<int32_t*>(row) + 4 * q;
    g[0] = v[0]; g[1] = v[1]; g[2] = v[2]; g[3] = v[3];
#endif
""")
def store_group(a: wp.array2d(dtype=wp.vec4i), n: int, q: int, v: wp.vec4i):
    """a[n, q] = v, the rows contiguous 16-byte aligned groups."""
    ...


@wp.func_native("""
    char* row = (char*)a.data + (size_t)n * a.strides[0];
#if defined(__CUDA_ARCH__)
    reinterpret_cast<float4*>(row)[q] = make_float4(v[0], v[1], v[2], v[3]);
#else
    float* g = reinterpret_cast<float*>(row) + 4 * q;
    g[0] = v[0]; g[1] = v[1]; g[2] = v[2]; g[3] = v[3];
#endif
""")
def store_group_f(a: wp.array2d(dtype=wp.vec4), n: int, q: int, v: wp.vec4):
    """a[n, q] = v for float groups (``store_group``'s; Warp's native functions take one type each)."""
    ...


@wp.func_native("""
    return reinterpret_cast<const int32_t*>((const char*)a.data + (size_t)n * a.strides[0])[m];
""")
def row_at(a: wp.array2d(dtype=wp.int32), n: int, m: int) -> int:
    """a[n, m], the rows contiguous."""
    ...


@wp.func_native("""
    return reinterpret_cast<const float*>(a.data)[i];
""")
def table_at(a: wp.array(dtype=wp.float32), i: int) -> float:
    """a[i] of a contiguous table."""
    ...
