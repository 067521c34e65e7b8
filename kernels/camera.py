"""Pinhole camera: ray generation, batched ray casting into per-env placed meshes (depth, grey, RGB), frame
downsampling.

Frames (docs/architecture.md): a pose is (x, y, z, pitch, yaw); forward f = (cos p cos y, cos p sin y, sin p), right
r = (sin y, -cos y, 0), up u = r x f. The pixel (i, j) ray is d = f + a r + b u with d . f = 1, so a hit at ray
parameter t has depth t (metres along the optical axis). Env n places its scene with world = t_n + s_n Rz(yaw_n) p;
rays are moved into the scene frame, where a direction Rz(-yaw) d / s keeps the ray parameter equal to the depth.
Per env, ``place_cameras`` stores the camera frame once per step (cams [N, 9] vec3, see there), so the per-pixel
kernels need no trigonometry. A pixel's RGB is its surface colour (``SceneColors``: the face's, the vertex colours
interpolated at the hit's barycentric coordinates, or a bilinear texel) under the same Lambert shading as the grey.
"""

import warp as wp

from .placement import EnvPlacement, to_scene_dir, to_scene_point
from .rows import row_at, store_pixel, table_at

wp.set_module_options({"enable_backward": False})


@wp.func
def camera_position(poses: wp.array2d(dtype=wp.float32), n: int):
    return wp.vec3(poses[n, 0], poses[n, 1], poses[n, 2])


@wp.func
def camera_forward(pitch: float, yaw: float):
    cp = wp.cos(pitch)
    return wp.vec3(cp * wp.cos(yaw), cp * wp.sin(yaw), wp.sin(pitch))


@wp.func
def place_camera(poses: wp.array2d(dtype=wp.float32), n: int, placement: EnvPlacement, tan_half: float,
                 aspect: float, light_pos: wp.vec3, cams: wp.array2d(dtype=wp.vec3)):
    """The camera frame of env n, cams[n] = (o, f, r', u') in the world (rows 0-3), the same in the env's scene
    frame (rows 4-7, directions divided by the scale) and the light in the scene frame (row 8); r' and u' are
    r * tan_half * aspect and u * tan_half, so a pixel ray is f + a r' + b u' (see ``cam_ray``)."""
    o = camera_position(poses, n)
    yaw = poses[n, 4]
    f = camera_forward(poses[n, 3], yaw)
    r = wp.vec3(wp.sin(yaw), -wp.cos(yaw), 0.0)
    u = wp.cross(r, f) * tan_half
    r = r * (tan_half * aspect)
    ey = placement.yaw[n]
    es = placement.scale[n]
    et = placement.translation[n]
    cams[n, 0] = o
    cams[n, 1] = f
    cams[n, 2] = r
    cams[n, 3] = u
    cams[n, 4] = to_scene_point(o, ey, et, es)
    cams[n, 5] = to_scene_dir(f, ey, es)
    cams[n, 6] = to_scene_dir(r, ey, es)
    cams[n, 7] = to_scene_dir(u, ey, es)
    cams[n, 8] = to_scene_point(light_pos, ey, et, es)


@wp.kernel
def place_cameras(
    active: wp.array(dtype=wp.int32),
    poses: wp.array2d(dtype=wp.float32),
    placement: EnvPlacement,
    tan_half: float,
    aspect: float,
    light_pos: wp.vec3,
    cams: wp.array2d(dtype=wp.vec3),
):
    """dim N: ``place_camera`` for each active env."""
    n = wp.tid()
    if active[n] != 0:
        place_camera(poses, n, placement, tan_half, aspect, light_pos, cams)


@wp.func
def ray_through(cams: wp.array2d(dtype=wp.vec3), n: int, base: int, a: float, b: float):
    """Direction through image-plane point (a, b) in [-1, 1]^2 (a right, b up), d . f = 1; base 0: world frame, 4:
    scene frame."""
    return row_at(cams, n, base + 1) + a * row_at(cams, n, base + 2) + b * row_at(cams, n, base + 3)


@wp.func
def cam_ray(cams: wp.array2d(dtype=wp.vec3), n: int, base: int, i: int, j: int, h: int, w: int):
    """Direction of pixel (row i, col j) of an h x w image: ``ray_through`` its centre (``occupancy.block_rays``
    computes the same coordinates on the host)."""
    a = (float(j) + 0.5) / float(w) * 2.0 - 1.0
    b = 1.0 - (float(i) + 0.5) / float(h) * 2.0
    return ray_through(cams, n, base, a, b)


def cast_threads(h: int, w: int, tiles: bool = False) -> int:
    """Threads per env of a cast over an h x w image (its launch is (N, cast_threads)): h w in row-major order, or
    with ``tiles`` ceil(h / 4) x ceil(w / 8) tiles of 4 x 8 pixels, 32 threads a tile (``cast_pixel``)."""
    return -(-h // 4) * -(-w // 8) * 32 if tiles else h * w


@wp.func
def tile_pixel(t: int, w: int):
    """(row, col) of thread t of a launch in 4 x 8 pixel tiles: pixel t % 32 (row-major) of tile t // 32, ceil(w / 8)
    tiles to a row. A warp's 32 rays then span 8 columns of 4 rows instead of 32 columns of one row (half the image at
    64^2), so they may take more alike paths through the BVH. Edge tiles reach past the image (i >= h or j >= w)."""
    tw = (w + 7) // 8
    m = t // 32
    k = t - 32 * m
    return (m // tw) * 4 + k // 8, (m % tw) * 8 + k - 8 * (k // 8)


@wp.func
def cast_pixel(t: int, h: int, w: int, tiles: int):
    """(row, col, inside) of a cast's thread t over an h x w image: row-major (tiles 0), or in 4 x 8 pixel tiles
    (``tile_pixel``); inside is False for the threads of edge tiles past the image."""
    i = t // w
    j = t - w * i
    if tiles != 0:
        i, j = tile_pixel(t, w)
    return i, j, i < h and j < w


@wp.struct
class SceneColors:
    """The surface colours of all scenes of a pool (S scenes, ``scenes.SurfaceColor`` per scene). ``mode`` [S]:
    0 face, 1 vertex, 2 texture. ``face_rgb`` [sum F] (from ``face_offset`` [S]; grey scenes: the albedo). Vertex and
    texture scenes own faces ``corner_offset[s] + f`` of their mode's arrays: ``corner_rgb`` / ``corner_uv`` (3 a
    face, corner c at 3 f + c) and ``face_texture`` (a global texture index or -1). Texture t is ``tex_size[t]``
    (width, height) RGB texels, row-major from the top row, from ``texels[tex_offset[t]]`` (uint8, 3 a texel)."""

    mode: wp.array(dtype=wp.int32)
    face_offset: wp.array(dtype=wp.int32)
    face_rgb: wp.array(dtype=wp.vec3)
    corner_offset: wp.array(dtype=wp.int32)
    corner_rgb: wp.array(dtype=wp.vec3)
    corner_uv: wp.array(dtype=wp.vec2)
    face_texture: wp.array(dtype=wp.int32)
    tex_offset: wp.array(dtype=wp.int32)
    tex_size: wp.array(dtype=wp.vec2i)
    texels: wp.array(dtype=wp.uint8)


@wp.func
def _wrap(a: int, n: int):
    return ((a % n) + n) % n


@wp.func
def texel(colors: SceneColors, t: int, row: int, col: int):
    """Texel (row, col) of texture t, in [0, 1]."""
    w = colors.tex_size[t][0]
    k = colors.tex_offset[t] + 3 * (row * w + col)
    tx = colors.texels
    return wp.vec3(float(tx[k]), float(tx[k + 1]), float(tx[k + 2])) / 255.0


@wp.func
def texture_bilinear(colors: SceneColors, t: int, uv: wp.vec2):
    """Bilinear texel of texture t at uv (texel centres at (j + 0.5) / w, v = 1 at the top row; repeat wrap)."""
    w = colors.tex_size[t][0]
    h = colors.tex_size[t][1]
    x = uv[0] * float(w) - 0.5
    y = (1.0 - uv[1]) * float(h) - 0.5
    x0 = wp.floor(x)
    y0 = wp.floor(y)
    fx = x - x0
    fy = y - y0
    c0 = _wrap(int(x0), w)
    c1 = _wrap(int(x0) + 1, w)
    r0 = _wrap(int(y0), h)
    r1 = _wrap(int(y0) + 1, h)
    top = texel(colors, t, r0, c0) * (1.0 - fx) + texel(colors, t, r0, c1) * fx
    bottom = texel(colors, t, r1, c0) * (1.0 - fx) + texel(colors, t, r1, c1) * fx
    return top * (1.0 - fy) + bottom * fy


@wp.func
def surface_rgb(colors: SceneColors, sc: int, face: int, u: float, v: float):
    """Unshaded RGB of scene sc's face at barycentric (u, v): the point is u p0 + v p1 + (1 - u - v) p2."""
    c = colors.face_rgb[colors.face_offset[sc] + face]
    mode = colors.mode[sc]
    if mode != 0:
        f = colors.corner_offset[sc] + face
        w = 1.0 - u - v
        if mode == 1:
            c = u * colors.corner_rgb[3 * f] + v * colors.corner_rgb[3 * f + 1] + w * colors.corner_rgb[3 * f + 2]
        else:
            t = colors.face_texture[f]
            if t >= 0:
                uv = u * colors.corner_uv[3 * f] + v * colors.corner_uv[3 * f + 1] + w * colors.corner_uv[3 * f + 2]
                c = wp.cw_mul(c, texture_bilinear(colors, t, uv))
    return c


@wp.struct
class Images:
    """What ``cast_gray`` / ``cast_rgb`` write: ``depth`` [N, H, W] (metres, far on a miss); the grey value into
    ``gray`` [N, H, W]; ``cast_rgb`` also the RGB into ``rgb`` [N, 3, H, W]; with ``image_in_frames`` (res ==
    obs_res) the frame image (grey, or RGB) goes straight into the frame ring ``frames`` [N, K C, H, W] from channel
    ``frame_first`` on (the ring's newest slot, ``gennbv_warp.frame_ring``) instead of ``gray`` / ``rgb``, except
    that RGB leaves the grey in ``gray``; with ``write_hits`` the world point of each pixel into ``hits`` [N, H, W].
    ``pixel_tiles``: the threads' pixel order (``cast_pixel``, ``SimCfg.cast_tiles``). An unused array may be a
    1-element stand-in."""

    depth: wp.array3d(dtype=wp.float32)
    gray: wp.array3d(dtype=wp.float32)
    rgb: wp.array4d(dtype=wp.float32)
    frames: wp.array4d(dtype=wp.float32)
    frame_first: int
    hits: wp.array3d(dtype=wp.vec3)
    image_in_frames: int
    write_hits: int
    pixel_tiles: int


def struct_copy(value, struct):
    """A new instance of the ``@wp.struct`` type ``struct`` with ``value``'s fields, to change some (a struct's
    fields are packed when a launch is recorded, so each launch variant needs its own)."""
    out = struct()
    for name in struct.vars:
        setattr(out, name, getattr(value, name))
    return out


@wp.func
def lambert_gray(nrm: wp.vec3, d: wp.vec3, hit: wp.vec3, light: wp.vec3, albedo: float, ambient: float):
    """(shade, grey value) of a hit at ``hit`` seen along ``d`` on a face of normal ``nrm`` (turned to face the ray)
    and ``albedo``: shade = ambient + (1 - ambient) x Lambert towards the point light, grey = albedo x shade in
    [0, 1]."""
    if wp.dot(nrm, d) > 0.0:
        nrm = -nrm
    lam = wp.max(wp.dot(nrm, wp.normalize(light - hit)), 0.0)
    shade = ambient + (1.0 - ambient) * lam
    return shade, wp.clamp(albedo * shade, 0.0, 1.0)


@wp.func
def shaded_hit(cams: wp.array2d(dtype=wp.vec3), n: int, i: int, j: int, h: int, w: int, sc: int,
               mesh_ids: wp.array(dtype=wp.uint64), face_albedo: wp.array(dtype=wp.float32),
               face_normal: wp.array(dtype=wp.vec3), face_offset: wp.array(dtype=wp.int32), far: float,
               ambient: float):
    """Pixel (i, j)'s ray in scene sc's frame: (hit 0/1, depth, face, barycentric u, v, Lambert shade, grey value =
    shade x the face's albedo, the scene-frame hit point); a miss has depth ``far``, shade 0, grey 0 and the point
    at the origin. The face's normal comes from the pool's table (``pool.face_normals``), not from the query, which
    would load the face's three vertices."""
    o_s = row_at(cams, n, 4)
    d_s = cam_ray(cams, n, 4, i, j, h, w)
    q = wp.mesh_query_ray(mesh_ids[sc], o_s, d_s, far)
    if q.result:
        f = table_at(face_offset, sc) + q.face
        p_s = o_s + q.t * d_s
        shade, g = lambert_gray(table_at(face_normal, f), d_s, p_s, row_at(cams, n, 8), table_at(face_albedo, f),
                                ambient)
        return 1, q.t, int(q.face), q.u, q.v, shade, g, p_s
    return 0, far, -1, 0.0, 0.0, 0.0, 0.0, wp.vec3(0.0)


@wp.func
def store_hit_point(out: Images, cams: wp.array2d(dtype=wp.vec3), n: int, i: int, j: int, z: float):
    """With ``write_hits``: the world point at depth z of pixel (i, j)."""
    if out.write_hits != 0:
        out.hits[n, i, j] = cams[n, 0] + z * cam_ray(cams, n, 0, i, j, out.depth.shape[1], out.depth.shape[2])


@wp.func
def render_gray(out: Images, cams: wp.array2d(dtype=wp.vec3), n: int, i: int, j: int, sc: int,
                mesh_ids: wp.array(dtype=wp.uint64), face_albedo: wp.array(dtype=wp.float32),
                face_normal: wp.array(dtype=wp.vec3), face_offset: wp.array(dtype=wp.int32), far: float,
                ambient: float):
    """``cast_gray``'s pixel (i, j) of env n: depth and grey value into ``out``; returns the depth (``far``: a
    miss) and the scene-frame hit point."""
    h = out.depth.shape[1]
    w = out.depth.shape[2]
    hit, z, face, u, v, shade, g, p_s = shaded_hit(cams, n, i, j, h, w, sc, mesh_ids, face_albedo, face_normal,
                                              face_offset, far, ambient)
    p = i * w + j
    store_pixel(out.depth, n, p, z)
    if out.image_in_frames != 0:
        store_pixel(out.frames, n, out.frame_first * h * w + p, g)
    else:
        store_pixel(out.gray, n, p, g)
    store_hit_point(out, cams, n, i, j, z)
    return z, p_s


@wp.func
def render_rgb(out: Images, cams: wp.array2d(dtype=wp.vec3), n: int, i: int, j: int, sc: int,
               mesh_ids: wp.array(dtype=wp.uint64), face_albedo: wp.array(dtype=wp.float32),
               face_normal: wp.array(dtype=wp.vec3), face_offset: wp.array(dtype=wp.int32), colors: SceneColors,
               far: float, ambient: float):
    """``cast_rgb``'s pixel (i, j) of env n: depth, grey and RGB into ``out``; returns the depth (``far``: a
    miss) and the scene-frame hit point."""
    h = out.depth.shape[1]
    w = out.depth.shape[2]
    hit, z, face, u, v, shade, g, p_s = shaded_hit(cams, n, i, j, h, w, sc, mesh_ids, face_albedo, face_normal,
                                              face_offset, far, ambient)
    c = wp.vec3(0.0)
    if hit != 0:
        c = surface_rgb(colors, sc, face, u, v) * shade
        c = wp.vec3(wp.clamp(c[0], 0.0, 1.0), wp.clamp(c[1], 0.0, 1.0), wp.clamp(c[2], 0.0, 1.0))
    p = i * w + j
    store_pixel(out.depth, n, p, z)
    store_pixel(out.gray, n, p, g)
    if out.image_in_frames != 0:
        for ch in range(3):
            store_pixel(out.frames, n, (out.frame_first + ch) * h * w + p, c[ch])
    else:
        for ch in range(3):
            store_pixel(out.rgb, n, ch * h * w + p, c[ch])
    store_hit_point(out, cams, n, i, j, z)
    return z, p_s


@wp.kernel
def cast_gray(
    active: wp.array(dtype=wp.int32),
    cams: wp.array2d(dtype=wp.vec3),
    scene_ids: wp.array(dtype=wp.int32),
    mesh_ids: wp.array(dtype=wp.uint64),
    face_albedo: wp.array(dtype=wp.float32),
    face_normal: wp.array(dtype=wp.vec3),
    face_offset: wp.array(dtype=wp.int32),
    colors: SceneColors,
    far: float,
    ambient: float,
    out: Images,
):
    """One thread per (env, pixel), launched (N, ``cast_threads``; pixel order ``cast_pixel``): depth and grey value
    (Lambert x albedo, 0 on a miss) of the pixel into ``out`` (see ``Images``; with ``image_in_frames`` into the
    frame ring's newest slot). ``colors`` is not read: the grey kernel carries no colour code beside the BVH
    walk (``cast_rgb`` has the same arguments). The hits are marked by ``cast_marked.cast_gray_marked``, this
    kernel plus the marking (``SimCfg.fuse_hit_marking``, the default), or else by ``occupancy.integrate_hits``."""
    n, t = wp.tid()
    i, j, inside = cast_pixel(t, out.depth.shape[1], out.depth.shape[2], out.pixel_tiles)
    if active[n] != 0 and inside:
        render_gray(out, cams, n, i, j, scene_ids[n], mesh_ids, face_albedo, face_normal, face_offset, far, ambient)


@wp.kernel
def cast_rgb(
    active: wp.array(dtype=wp.int32),
    cams: wp.array2d(dtype=wp.vec3),
    scene_ids: wp.array(dtype=wp.int32),
    mesh_ids: wp.array(dtype=wp.uint64),
    face_albedo: wp.array(dtype=wp.float32),
    face_normal: wp.array(dtype=wp.vec3),
    face_offset: wp.array(dtype=wp.int32),
    colors: SceneColors,
    far: float,
    ambient: float,
    out: Images,
):
    """``cast_gray`` plus the RGB (Lambert x ``surface_rgb``, 0 on a miss) into ``out.rgb``, or into the frame ring
    with ``image_in_frames``; the grey value then always goes to ``out.gray``."""
    n, t = wp.tid()
    i, j, inside = cast_pixel(t, out.depth.shape[1], out.depth.shape[2], out.pixel_tiles)
    if active[n] != 0 and inside:
        render_rgb(out, cams, n, i, j, scene_ids[n], mesh_ids, face_albedo, face_normal, face_offset, colors, far,
                   ambient)


@wp.kernel
def cast_depth(
    cams: wp.array2d(dtype=wp.vec3),
    scene_ids: wp.array(dtype=wp.int32),
    mesh_ids: wp.array(dtype=wp.uint64),
    far: float,
    tiles: int,
    depth: wp.array3d(dtype=wp.float32),
):
    """The bare ray cast (depth only) of the same rays as ``cast_gray``, in its thread order (``cast_pixel``): the
    benchmark's yardstick."""
    n, t = wp.tid()
    h = depth.shape[1]
    w = depth.shape[2]
    i, j, inside = cast_pixel(t, h, w, tiles)
    if not inside:
        return
    q = wp.mesh_query_ray(mesh_ids[scene_ids[n]], row_at(cams, n, 4), cam_ray(cams, n, 4, i, j, h, w), far)
    z = far
    if q.result:
        z = q.t
    store_pixel(depth, n, i * w + j, z)


@wp.kernel
def downsample(
    active: wp.array(dtype=wp.int32),
    image: wp.array4d(dtype=wp.float32),
    frames: wp.array4d(dtype=wp.float32),
    first: int,
):
    """One thread per (env, obs row, obs col): the box average of each channel of the full-resolution image
    [N, C, H, W] (grey: C = 1, RGB: C = 3) over this output pixel's footprint into the frame ring's newest slot,
    channels ``first`` .. ``first`` + C - 1 of ``frames`` [N, K C, H, W]."""
    n, i, j = wp.tid()
    if active[n] == 0:
        return
    nc = image.shape[1]
    h = image.shape[2]
    w = image.shape[3]
    oh = frames.shape[2]
    ow = frames.shape[3]
    r0 = (i * h) // oh
    r1 = wp.max(((i + 1) * h) // oh, r0 + 1)
    c0 = (j * w) // ow
    c1 = wp.max(((j + 1) * w) // ow, c0 + 1)
    for ch in range(nc):
        acc = float(0.0)
        for r in range(r0, r1):
            for c in range(c0, c1):
                acc += image[n, ch, r, c]
        frames[n, first + ch, i, j] = acc / float((r1 - r0) * (c1 - c0))


@wp.kernel
def backproject(cams: wp.array2d(dtype=wp.vec3), depth: wp.array3d(dtype=wp.float32), hits: wp.array3d(dtype=wp.vec3)):
    """World points camera + depth * d of every pixel (meaningful where depth < far)."""
    n, i, j = wp.tid()
    hits[n, i, j] = cams[n, 0] + depth[n, i, j] * cam_ray(cams, n, 0, i, j, depth.shape[1], depth.shape[2])


@wp.kernel
def clear_frames(active: wp.array(dtype=wp.int32), frames: wp.array2d(dtype=wp.float32)):
    """Zero the frame ring of masked envs; frames viewed as [N, K C obs obs]."""
    n, m = wp.tid()
    if active[n] != 0:
        frames[n, m] = 0.0
