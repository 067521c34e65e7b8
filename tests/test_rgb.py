"""RGB: face, vertex and texture colours against trimesh's ray casting plus a numpy texture lookup at the same
barycentric coordinates (per-env transforms); the RGB frame ring; colour read from GLB, OBJ + MTL and USD files and
kept by the disk cache; the houses' palettes."""

import dataclasses
import math

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image
from test_kernels_camera import RES, look_at, make_meshes, pixel_dirs, place
from trimesh.ray.ray_triangle import RayMeshIntersector

from gennbv_warp.scenes import load_scenes, scene_from_trimesh
from gennbv_warp.scenes.scene import SurfaceColor
from gennbv_warp.simulator import SimCfg, Simulator


def colors_for(meshes, rng):
    """Scene 0 face colours, 1 vertex colours, 2 a texture (some faces untextured, uv beyond [0, 1]), 3 none."""
    f = [len(m.faces) for m in meshes]
    face = SurfaceColor(rng.uniform(0, 1, (f[0], 3)).astype(np.float32))
    vc = rng.uniform(0, 1, (len(meshes[1].vertices), 3)).astype(np.float32)
    vertex = SurfaceColor(vc[meshes[1].faces].mean(1), corner_rgb=vc[meshes[1].faces])
    tex_face = rng.integers(-1, 1, f[2]).astype(np.int32)  # -1: untextured
    image = rng.integers(0, 256, (6, 9, 3), dtype=np.uint8)
    texture = SurfaceColor(rng.uniform(0.3, 1, (f[2], 3)).astype(np.float32),
                           corner_uv=rng.uniform(-0.7, 1.7, (f[2], 3, 2)).astype(np.float32),
                           face_texture=tex_face, textures=(image,))
    return [face, vertex, texture, None]


def bilinear(image, uv):
    """Numpy bilinear lookup, texel centres at (j + 0.5) / w, v = 1 at the top row, repeat wrap."""
    h, w = image.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = (1 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    c0, c1 = x0.astype(int) % w, (x0.astype(int) + 1) % w
    r0, r1 = y0.astype(int) % h, (y0.astype(int) + 1) % h
    im = image.astype(np.float64) / 255
    top = im[r0, c0] * (1 - fx) + im[r0, c1] * fx
    bottom = im[r1, c0] * (1 - fx) + im[r1, c1] * fx
    return top * (1 - fy) + bottom * fy


def reference_rgb(cfg, mesh, albedo, color, yaw, t, s, pose):
    """Grey [R*R], RGB [R*R, 3], hit mask from trimesh on the world-placed mesh, colours at trimesh's barycentrics."""
    wm = place(mesh, yaw, t, s)
    dirs, f = pixel_dirs(pose, cfg.res, cfg.fov_deg)
    cam = np.asarray(pose[:3], np.float64)
    tri, ray, loc = RayMeshIntersector(wm).intersects_id(np.repeat(cam[None], len(dirs), 0), dirs,
                                                         multiple_hits=False, return_locations=True)
    nrm = wm.face_normals[tri]
    nrm = np.where(((nrm * dirs[ray]).sum(1) > 0)[:, None], -nrm, nrm)
    lvec = np.asarray(cfg.light_pos) - loc
    shade = cfg.ambient + (1 - cfg.ambient) * np.maximum((nrm * lvec).sum(1) / np.linalg.norm(lvec, axis=1), 0)
    bary = trimesh.triangles.points_to_barycentric(wm.triangles[tri], loc)  # weights of corners 0, 1, 2
    if color is None:
        col = np.repeat(albedo[tri, None], 3, 1).astype(np.float64)
    elif color.mode == "face":
        col = color.face_rgb[tri].astype(np.float64)
    elif color.mode == "vertex":
        col = (bary[:, :, None] * color.corner_rgb[tri]).sum(1)
    else:
        uv = (bary[:, :, None] * color.corner_uv[tri]).sum(1)
        textured = color.face_texture[tri] >= 0
        col = color.face_rgb[tri].astype(np.float64)
        col[textured] *= bilinear(color.textures[0], uv[textured])
    gray, rgb, hit = np.zeros(len(dirs)), np.zeros((len(dirs), 3)), np.zeros(len(dirs), bool)
    gray[ray] = albedo[tri] * shade
    rgb[ray] = np.clip(col * shade[:, None], 0, 1)
    hit[ray] = True
    return gray, rgb, hit


def placed_envs(rng, n):
    """(yaw, scale, translation, poses) of n envs, each camera looking at its placed scene from 4.5-6.5 m."""
    yaw, scale = rng.uniform(-math.pi, math.pi, n), rng.uniform(0.6, 1.6, n)
    trans = np.c_[rng.uniform(-2, 2, (n, 2)), np.zeros(n)]
    poses = []
    for e in range(n):
        ang, dist = rng.uniform(-math.pi, math.pi), rng.uniform(4.5, 6.5)
        cam = np.array([trans[e, 0] + dist * math.cos(ang), trans[e, 1] + dist * math.sin(ang), rng.uniform(1, 8)])
        poses.append(look_at(cam, trans[e] + np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 1.5])))
    return yaw, scale, trans, np.stack(poses)


@pytest.fixture(scope="module")
def rgb_setup():
    rng = np.random.default_rng(1)
    meshes = make_meshes()
    meshes.append(meshes[0].copy())
    albedo = [rng.uniform(0.2, 0.9, len(m.faces)).astype(np.float32) for m in meshes]
    colors = colors_for(meshes, rng)
    scenes = [dataclasses.replace(scene_from_trimesh(m, f"m{i}", face_albedo=albedo[i], num_samples=2000),
                                  color=colors[i]) for i, m in enumerate(meshes)]
    n = 8
    yaw, scale, trans, poses = placed_envs(rng, n)
    scene_ids = np.arange(n) % len(scenes)
    sim = Simulator(scenes, n, SimCfg(res=RES, obs_res=RES, far=30.0, color="rgb"))
    sim.reset(scene_ids=scene_ids, yaw=yaw, scale=scale, translation=trans, poses=poses)
    return sim, meshes, albedo, colors, scene_ids, yaw, scale, trans, poses


def test_rgb_matches_trimesh_and_numpy_texture(rgb_setup):
    sim, meshes, albedo, colors, scene_ids, yaw, scale, trans, poses = rgb_setup
    gray = sim.gray.numpy().reshape(sim.num_envs, -1)
    rgb = sim.rgb.numpy().reshape(sim.num_envs, 3, -1).transpose(0, 2, 1)
    for e in range(sim.num_envs):
        s = scene_ids[e]
        g_ref, c_ref, h_ref = reference_rgb(sim.cfg, meshes[s], albedo[s], colors[s], yaw[e], trans[e], scale[e],
                                            poses[e])
        h = sim.depth.numpy().reshape(sim.num_envs, -1)[e] < sim.cfg.far
        assert 0.02 < h_ref.mean() < 0.98 and (h != h_ref).sum() <= 2
        # the same face where the grey (random per face) agrees; there the colour must agree too
        same = h & h_ref & (np.abs(gray[e] - g_ref) < 1e-4)
        assert same.mean() > 0.9 * h_ref.mean()
        np.testing.assert_allclose(rgb[e][same], c_ref[same], atol=2e-3, err_msg=f"env {e} (scene {s})")
        np.testing.assert_array_equal(rgb[e][~h], 0.0)
    # every colour kind is rendered and differs from grey
    for s in range(3):
        e = int(np.flatnonzero(scene_ids == s)[0])
        assert np.abs(rgb[e] - gray[e][:, None]).max() > 0.03


def test_rgb_frame_ring_and_downsample():
    mesh = make_meshes()[2]
    rng = np.random.default_rng(2)
    color = SurfaceColor(rng.uniform(0, 1, (len(mesh.faces), 3)).astype(np.float32))
    scenes = [dataclasses.replace(scene_from_trimesh(mesh, "m", num_samples=2000), color=color)]
    p0 = np.stack([look_at(np.array([9.0, 2.0, 4.0]), (0, 0, 1)), look_at(np.array([-8.0, 5.0, 6.0]), (0, 0, 1))])
    p1 = torch.as_tensor(np.stack([look_at(np.array([2.0, 9.0, 5.0]), (0, 0, 1))] * 2))
    for res, obs in ((32, 16), (16, 16)):
        sim = Simulator(scenes, 2, SimCfg(res=res, obs_res=obs, num_frames=3, color="rgb"))
        assert sim.frames.shape == (2, 9, obs, obs)
        sim.reset(poses=p0)
        first = sim.frames[:, :3].clone()
        assert torch.count_nonzero(sim.frames[:, 3:]) == 0
        sim.step(p1)
        torch.testing.assert_close(sim.frames[:, 3:6], first, rtol=0, atol=0)
        ref = sim.rgb.numpy().reshape(2, 3, obs, res // obs, obs, res // obs).mean(axis=(3, 5))
        np.testing.assert_allclose(sim.frames[:, :3].numpy(), ref, atol=1e-6)
        sim.step(p1)
        torch.testing.assert_close(sim.frames[:, 6:9], first, rtol=0, atol=0)


def test_load_state_copies_the_rgb_state():
    mesh = make_meshes()[1]
    color = SurfaceColor(np.random.default_rng(8).uniform(0, 1, (len(mesh.faces), 3)).astype(np.float32))
    scenes = [dataclasses.replace(scene_from_trimesh(mesh, "m", num_samples=1000), color=color)]
    src = Simulator(scenes, 3, SimCfg(res=16, obs_res=8, color="rgb"))
    src.reset(poses=np.stack([look_at(np.array([6.0, 1.0 * e, 4.0]), (0, 0, 2)) for e in range(3)]))
    dst = Simulator(src.pool, 2, SimCfg(res=16, obs_res=8, color="rgb"))
    dst.load_state(src, [2, 0])
    torch.testing.assert_close(dst.rgb, src.rgb[[2, 0]], rtol=0, atol=0)
    torch.testing.assert_close(dst.frames, src.frames[[2, 0]], rtol=0, atol=0)
    with pytest.raises(ValueError, match="color"):
        Simulator(src.pool, 2, SimCfg(res=16, obs_res=8)).load_state(src, [0, 1])


def test_gray_simulator_has_no_rgb():
    scenes = [scene_from_trimesh(make_meshes()[0], "m", num_samples=500)]
    sim = Simulator(scenes, 1, SimCfg(res=8, obs_res=8))
    assert sim.frames.shape == (1, 2, 8, 8) and "rgb" not in sim.bytes_per_env_by_buffer()
    with pytest.raises(AttributeError, match="color"):
        sim.rgb
    with pytest.raises(ValueError, match="color"):
        SimCfg(color="hsv").validate()


def _textured_box(image):
    box = trimesh.creation.box(extents=(4.0, 3.0, 2.0))
    box.apply_translation((0, 0, 1.0))
    uv = np.c_[(box.vertices[:, 0] + 2) / 4, (box.vertices[:, 1] + 1.5) / 3]
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(image))
    return box, uv


def test_textured_glb_and_obj_load_with_their_texture(tmp_path):
    image = np.random.default_rng(3).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    box, uv = _textured_box(image)
    box.export(tmp_path / "box.glb")
    box.export(tmp_path / "box.obj")  # writes material.mtl and the image beside it
    for name in ("box.glb", "box.obj"):
        (scene,) = load_scenes(tmp_path / name, fit=None, cache=False, progress=False, num_samples=2000)
        c = scene.color
        assert c is not None and c.mode == "texture", name
        np.testing.assert_array_equal(c.textures[0], image)
        assert (c.face_texture == 0).all()
        # each corner keeps the uv of its file position (meta["file_to_scene"] maps back to the file frame)
        fs = scene.meta["file_to_scene"]
        p = (scene.vertices[scene.faces] - fs["shift"]) @ np.asarray(fs["rotation"]) / fs["scale"]
        expect = np.stack([(p[..., 0] + 2) / 4, (p[..., 1] + 1.5) / 3], -1)
        np.testing.assert_allclose(c.corner_uv, expect, atol=1e-5, err_msg=name)
        # rendered: the texture's colours, as the reference renders them
        sim = Simulator([scene], 1, SimCfg(res=16, obs_res=16, color="rgb"))
        sim.reset(poses=look_at(np.array([3.0, 2.5, 4.0]), (0.0, 0.0, 0.5)))
        mesh = trimesh.Trimesh(scene.vertices, scene.faces, process=False)
        _, c_ref, hit = reference_rgb(sim.cfg, mesh, scene.face_albedo, c, 0.0, np.zeros(3), 1.0,
                                      sim.poses[0].numpy())
        rgb = sim.rgb[0].numpy().reshape(3, -1).T
        assert hit.mean() > 0.1 and c_ref[hit].std(0).max() > 0.02
        close = np.abs(rgb - c_ref).max(1) < 2e-3
        assert close[hit].mean() > 0.95, name


def test_usd_display_color_and_vertex_ply(tmp_path):
    from pxr import Sdf, Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(tmp_path / "quads.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    mesh = UsdGeom.Mesh.Define(stage, "/m")
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(box.vertices.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr([3] * len(box.faces))
    mesh.CreateFaceVertexIndicesAttr(box.faces.reshape(-1).tolist())
    uniform = np.random.default_rng(4).uniform(0, 1, (len(box.faces), 3)).astype(np.float32)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray,
                                                             UsdGeom.Tokens.uniform)
    pv.Set(Vt.Vec3fArray.FromNumpy(uniform))
    stage.Save()
    (scene,) = load_scenes(tmp_path / "quads.usda", fit=None, cache=False, progress=False, num_samples=1000)
    assert scene.color.mode == "face"
    # faces are kept in order (no triangle is degenerate): face k has colour k
    np.testing.assert_allclose(scene.color.face_rgb, uniform, atol=1e-6)

    vc = np.random.default_rng(5).integers(0, 256, (len(box.vertices), 4), dtype=np.uint8)
    vc[:, 3] = 255
    trimesh.Trimesh(box.vertices, box.faces, vertex_colors=vc, process=False).export(tmp_path / "v.ply")
    (scene,) = load_scenes(tmp_path / "v.ply", fit=None, cache=False, progress=False, num_samples=1000)
    assert scene.color.mode == "vertex"
    np.testing.assert_allclose(scene.color.corner_rgb, vc[box.faces][..., :3] / 255.0, atol=1e-6)


def test_colour_survives_the_disk_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))
    image = np.random.default_rng(6).integers(0, 256, (3, 4, 3), dtype=np.uint8)
    _textured_box(image)[0].export(tmp_path / "box.glb")
    (a,) = load_scenes(tmp_path / "box.glb", cache=True, progress=False, num_samples=1000)
    (b,) = load_scenes(tmp_path / "box.glb", cache=True, progress=False, num_samples=1000)
    assert a.color.arrays().keys() == b.color.arrays().keys()
    for k, v in a.color.arrays().items():
        np.testing.assert_array_equal(b.color.arrays()[k], v)


def test_house_palettes_are_seeded_and_keep_the_grey():
    from gennbv_warp.scenes.houses import build_house

    a, b, c = build_house(5), build_house(5), build_house(6)
    np.testing.assert_array_equal(a.color.face_rgb, b.color.face_rgb)
    assert a.color.face_rgb.shape == (len(a.albedo), 3) and not np.allclose(a.color.face_rgb[:1], c.color.face_rgb[:1])
    # the luminance of a colour is its face's grey albedo where no channel clips
    lum = a.color.face_rgb.astype(np.float64) @ [0.2126, 0.7152, 0.0722]
    free = (a.color.face_rgb < 1).all(1)
    assert free.mean() > 0.5
    np.testing.assert_allclose(lum[free], a.albedo[free], atol=1e-5)
    spread = a.color.face_rgb.max(1) - a.color.face_rgb.min(1)
    assert spread.max() > 0.1  # coloured, not grey


def test_task_rgb_frames_reach_the_frame_encoder_and_export(tmp_path):
    import onnx
    from onnx.reference import ReferenceEvaluator

    from gennbv_warp.policies.model import ExportablePolicy, FrameEncoder, MultiSourceModel, export_policy
    from gennbv_warp.tasks import make_task

    mesh = make_meshes()[2]
    color = SurfaceColor(np.random.default_rng(7).uniform(0, 1, (len(mesh.faces), 3)).astype(np.float32))
    scenes = [dataclasses.replace(scene_from_trimesh(mesh, "m", num_samples=2000), color=color)]
    env = make_task("nbv_houses", num_envs=2, scenes=scenes, sim={"res": 16, "obs_res": 16, "grid_res": 8},
                    env={"max_episode_length": 4},
                    observations={"use_grid": False, "use_poses": False, "frames": "rgb"})
    obs = env.reset()
    assert env.sim.cfg.color == "rgb" and list(obs.keys()) == ["frames"]
    k = env.cfg.sim.num_frames
    assert obs["frames"].shape == (2, 3 * k, 16, 16)
    torch.testing.assert_close(obs["frames"][:, :3], env.sim.rgb)
    obs, *_ = env.step(torch.zeros(2, 5))
    m = MultiSourceModel(obs, {"actor": ["frames"], "critic": ["frames"]}, "actor", 5,
                         distribution_cfg={"class_name": "GaussianDistribution", "init_std": 0.5, "std_type": "log"})
    enc = [e for e in m.modules() if isinstance(e, FrameEncoder)]
    assert len(enc) == 1 and enc[0].conv[0].in_channels == 3 * k
    m.eval()
    with torch.no_grad():
        live = m(obs)
    paths = export_policy(m, str(tmp_path))
    inputs = [obs[g] for g in ExportablePolicy(m).input_names]
    torch.testing.assert_close(torch.jit.load(paths["jit"])(inputs), live, rtol=1e-5, atol=1e-6)
    out = ReferenceEvaluator(onnx.load(paths["onnx"])).run(None, {"frames": obs["frames"].numpy()})[0]
    torch.testing.assert_close(torch.from_numpy(out), live, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="observations.frames"):
        make_task("nbv_houses", num_envs=1, scenes=scenes, sim={"res": 16, "obs_res": 16, "grid_res": 8},
                  observations={"frames": "hsv"})


def test_bad_colours_are_refused_in_one_line():
    base = scene_from_trimesh(make_meshes()[0], "m", num_samples=500)
    f = len(base.faces)
    bad = [SurfaceColor(np.zeros((f - 1, 3), np.float32)),
           SurfaceColor(np.zeros((f, 3), np.float32), corner_uv=np.zeros((f, 3, 2), np.float32),
                        face_texture=np.ones(f, np.int32), textures=(np.zeros((2, 2, 3), np.uint8),))]
    for c in bad:
        with pytest.raises(ValueError, match="scene 'm': color") as e:
            Simulator([dataclasses.replace(base, color=c)], 1, SimCfg(res=8, obs_res=8, color="rgb"))
        assert "\n" not in str(e.value)


def test_parts_of_a_glb_share_one_copy_of_their_texture(tmp_path):
    image = np.random.default_rng(9).integers(0, 256, (4, 4, 3), dtype=np.uint8)
    a, b = _textured_box(image)[0], _textured_box(image)[0]
    b.apply_translation((6.0, 0.0, 0.0))
    plain = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    plain.apply_translation((0.0, 5.0, 0.5))
    plain.visual.face_colors = [200, 30, 40, 255]
    trimesh.Scene([a, b, plain]).export(tmp_path / "parts.glb")
    (scene,) = load_scenes(tmp_path / "parts.glb", fit=None, cache=False, progress=False, num_samples=1000)
    c = scene.color
    assert c.mode == "texture" and len(c.textures) == 1
    np.testing.assert_array_equal(c.textures[0], image)
    assert (c.face_texture == 0).sum() == 24 and (c.face_texture == -1).sum() == 12
    np.testing.assert_allclose(c.face_rgb[c.face_texture == -1], [[200 / 255, 30 / 255, 40 / 255]] * 12, atol=1e-6)
