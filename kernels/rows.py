"""Element access within one env's row of an array whose rows are contiguous (our own buffers: the grid and the
16-byte group views of ``coverage.update_cells_x4``, the cameras, the images), and in contiguous tables (the pool's
per-scene and per-face arrays): the row's address once, then a 32-bit index an element.

Warp's own indexing wraps a negative index and multiplies each index by the array's runtime strides in 64 bits, and
a 16-byte vector load or store first tests the address's alignment at run time: over a grid update that is most of
the instructions (docs/performance.md, row 32), and in a cast's shading and marking a seventh of them (row 35). On
CUDA the 16-byte groups load and store as one ``int4`` / ``float4`` access; the caller guarantees 16-byte aligned
rows of groups (``simulator._groups_of_4_fit``). Warp's native functions take one type each, so each type has its own.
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


@wp.func_native("""
    const float* p = reinterpret_cast<const float*>((const char*)a.data + (size_t)n * a.strides[0]) + 3 * k;
    return wp::vec3(p[0], p[1], p[2]);
""")
def vec3_at(a: wp.array2d(dtype=wp.vec3), n: int, k: int) -> wp.vec3:
    """a[n, k], the rows contiguous (a camera frame row of ``camera.place_camera``)."""
    ...


@wp.func_native("""
    reinterpret_cast<float*>((char*)a.data + (size_t)n * a.strides[0])[m] = v;
""")
def store_pixel(a: wp.array3d(dtype=wp.float32), n: int, m: int, v: float):
    """Element m of a[n] flattened = v: pixel m = i W + j of an [N, H, W] image, the rows contiguous."""
    ...


@wp.func_native("""
    reinterpret_cast<float*>((char*)a.data + (size_t)n * a.strides[0])[m] = v;
""")
def store_channel_pixel(a: wp.array4d(dtype=wp.float32), n: int, m: int, v: float):
    """Element m of a[n] flattened = v: pixel (c H + i) W + j of an [N, C, H, W] image (``store_pixel``'s for 4D
    arrays; Warp's native functions take one type each)."""
    ...


@wp.func_native("""
    return reinterpret_cast<const int32_t*>(a.data)[i];
""")
def int_at(a: wp.array(dtype=wp.int32), i: int) -> int:
    """a[i] of a contiguous int table (``table_at``'s)."""
    ...


@wp.func_native("""
    return reinterpret_cast<const uint64_t*>(a.data)[i];
""")
def uint64_at(a: wp.array(dtype=wp.uint64), i: int) -> wp.uint64:
    """a[i] of a contiguous uint64 table (``table_at``'s)."""
    ...


@wp.func_native("""
    return reinterpret_cast<const wp::vec3*>(a.data)[i];
""")
def vec3_of(a: wp.array(dtype=wp.vec3), i: int) -> wp.vec3:
    """a[i] of a contiguous vec3 table (``table_at``'s)."""
    ...


@wp.func_native("""
    return reinterpret_cast<const wp::vec3i*>(a.data)[i];
""")
def vec3i_of(a: wp.array(dtype=wp.vec3i), i: int) -> wp.vec3i:
    """a[i] of a contiguous vec3i table (``table_at``'s)."""
    ...
