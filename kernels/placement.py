"""Env placement: env n places scene ``scene[n]`` in the world as world = t_n + s_n Rz(yaw_n) p (p in the scene
frame). The per-env arrays travel as one ``EnvPlacement`` struct; the funcs move points and directions into the
scene frame."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.struct
class EnvPlacement:
    """Per-env scene placement, all [N]: ``scene`` index, ``yaw`` (radians), ``translation`` (metres), ``scale``."""

    scene: wp.array(dtype=wp.int32)
    yaw: wp.array(dtype=wp.float32)
    translation: wp.array(dtype=wp.vec3)
    scale: wp.array(dtype=wp.float32)


def env_placement(scene: wp.array, yaw: wp.array, translation: wp.array, scale: wp.array) -> EnvPlacement:
    """The struct over existing per-env arrays (no copy: kernels see later writes to them)."""
    pl = EnvPlacement()
    pl.scene, pl.yaw, pl.translation, pl.scale = scene, yaw, translation, scale
    return pl


@wp.func
def to_scene_point(p: wp.vec3, yaw: float, t: wp.vec3, s: float):
    """World point -> scene frame: Rz(-yaw) (p - t) / s."""
    q = p - t
    c = wp.cos(yaw)
    sn = wp.sin(yaw)
    return wp.vec3(c * q[0] + sn * q[1], -sn * q[0] + c * q[1], q[2]) / s


@wp.func
def to_scene_dir(d: wp.vec3, yaw: float, s: float):
    """World direction -> scene frame, keeping the ray parameter: Rz(-yaw) d / s."""
    c = wp.cos(yaw)
    sn = wp.sin(yaw)
    return wp.vec3(c * d[0] + sn * d[1], -sn * d[0] + c * d[1], d[2]) / s


@wp.func
def env_to_scene_point(pl: EnvPlacement, n: int, p: wp.vec3):
    """World point -> env n's scene frame."""
    return to_scene_point(p, pl.yaw[n], pl.translation[n], pl.scale[n])
