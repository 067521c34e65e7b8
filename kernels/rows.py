"""Element access within one env's row of an array whose rows are contiguous (our own buffers: the grid and the
16-byte group views of ``coverage.update_cells_x4``, the cameras, the images), and in contiguous tables (the pool's
per-scene and per-face arrays): the row's address once, then a 32-bit index an element.

Warp's own indexing wraps a negative index and multiplies each index by the array's runtime strides in 64 bits, and
a 16-byte vector load or store first tests the address's alignment at run time: over a grid update that is most of
the instructions (docs/performance.md, row 32), and in a cast's shading and marking a seventh of them (row 35). On
CUDA the 16-byte groups load and store as one ``int4`` / ``float4`` access; the caller guarantees 16-byte aligned
rows of groups (``simulator._groups_of_4_fit``).

Warp's native functions take one type each, so each access is one C++ body (typed by ``decltype(a.data)``, the
array's element pointer) registered once a type: Warp picks the overload by the arguments' types.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

_ROW = "reinterpret_cast<decltype(a.data)>((char*)a.data + (size_t)n * a.strides[0])"
_ROW_AT = f"\n    return {_ROW}[m];\n"  # element m of row n
_STORE_AT = f"\n    {_ROW}[m] = v;\n"  # element m of row n (of an image: a pixel i W + j, or (c H + i) W + j) = v
_TABLE_AT = "\n    return a.data[i];\n"  # element i of a 1D table


def _store_group(vec4: str, scalar: str) -> str:
    """The body of ``store_group`` for groups of ``scalar``, stored as one CUDA ``vec4`` (int4, float4)."""
    return f"""
    char* row = (char*)a.data + (size_t)n * a.strides[0];
#if defined(__CUDA_ARCH__)
    reinterpret_cast<{vec4}*>(row)[q] = make_{vec4}(v[0], v[1], v[2], v[3]);
#else
    {scalar}* g = reinterpret_cast<{scalar}*>(row) + 4 * q;
    g[0] = v[0]; g[1] = v[1]; g[2] = v[2]; g[3] = v[3];
#endif
"""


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


@wp.func_native(_store_group("int4", "int32_t"))
def store_group(a: wp.array2d(dtype=wp.vec4i), n: int, q: int, v: wp.vec4i):
    """a[n, q] = v, the rows contiguous 16-byte aligned groups (int and float groups)."""
    ...


@wp.func_native(_store_group("float4", "float"))
def store_group(a: wp.array2d(dtype=wp.vec4), n: int, q: int, v: wp.vec4):  # noqa: F811 (an overload)
    ...


@wp.func_native(_ROW_AT)
def row_at(a: wp.array2d(dtype=wp.int32), n: int, m: int) -> int:
    """a[n, m], the rows contiguous (ints, and the vec3 rows of ``camera.place_camera``'s camera frames)."""
    ...


@wp.func_native(_ROW_AT)
def row_at(a: wp.array2d(dtype=wp.vec3), n: int, m: int) -> wp.vec3:  # noqa: F811
    ...


@wp.func_native(_STORE_AT)
def store_pixel(a: wp.array3d(dtype=wp.float32), n: int, m: int, v: float):
    """Element m of a[n] flattened = v: pixel m = i W + j of an [N, H, W] image, or (c H + i) W + j of an
    [N, C, H, W] one, the rows contiguous."""
    ...


@wp.func_native(_STORE_AT)
def store_pixel(a: wp.array4d(dtype=wp.float32), n: int, m: int, v: float):  # noqa: F811
    ...


@wp.func_native(_TABLE_AT)
def table_at(a: wp.array(dtype=wp.float32), i: int) -> float:
    """a[i] of a contiguous table (float, int, uint64, vec3 and vec3i tables)."""
    ...


@wp.func_native(_TABLE_AT)
def table_at(a: wp.array(dtype=wp.int32), i: int) -> int:  # noqa: F811
    ...


@wp.func_native(_TABLE_AT)
def table_at(a: wp.array(dtype=wp.uint64), i: int) -> wp.uint64:  # noqa: F811
    ...


@wp.func_native(_TABLE_AT)
def table_at(a: wp.array(dtype=wp.vec3), i: int) -> wp.vec3:  # noqa: F811
    ...


@wp.func_native(_TABLE_AT)
def table_at(a: wp.array(dtype=wp.vec3i), i: int) -> wp.vec3i:  # noqa: F811
    ...
