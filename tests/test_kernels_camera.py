"""Ray cast: depth, grey and hits against trimesh's pure-python ray casting of the placed meshes; the frame ring."""

import math

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.simulator import SimCfg, Simulator

RES = 22  # not a multiple of the cast's 4 x 8 pixel tiles: its edge tiles reach past the image


def make_meshes():
    box = trimesh.creation.box(extents=(5.0, 3.0, 2.5))
    box.apply_translation((0.3, -0.2, 1.25))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=2.5)
    ball.apply_translation((0.0, 0.0, 2.5))
    a = trimesh.creation.box(extents=(6.0, 4.0, 3.0))
    a.apply_translation((0.0, 0.0, 1.5))
    b = trimesh.creation.box(extents=(1.0, 1.0, 3.0))
    b.apply_transform(trimesh.transformations.rotation_matrix(0.6, (0, 0, 1)))
    b.apply_translation((1.5, 1.0, 4.5))
    return [box, ball, trimesh.util.concatenate([a, b])]


def look_at(cam, target):
    d = np.asarray(target, np.float64) - cam
    return np.array([*cam, math.atan2(d[2], math.hypot(d[0], d[1])), math.atan2(d[1], d[0])], np.float32)


def pixel_dirs(pose, res, fov_deg=90.0):
    """[res*res, 3] contract ray directions (d . f = 1) of pose, row-major (i, j), float64."""
    p, y = float(pose[3]), float(pose[4])
    f = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    r = np.array([math.sin(y), -math.cos(y), 0.0])
    u = np.cross(r, f)
    th = math.tan(math.radians(fov_deg) / 2)
    ii, jj = np.meshgrid(np.arange(res), np.arange(res), indexing="ij")
    a = ((jj + 0.5) / res * 2 - 1) * th
    b = (1 - (ii + 0.5) / res * 2) * th
    return (f + a[..., None] * r + b[..., None] * u).reshape(-1, 3), f


def place(mesh, yaw, t, s):
    m = mesh.copy()
    c, sn = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]])
    m.vertices = np.asarray(t) + s * m.vertices @ rot.T
    return m


# the ray cast against trimesh for Warp's default BVH and two others (SimCfg.bvh_constructor: same hits, other speed),
# and with the threads in 4 x 8 pixel tiles (SimCfg.cast_tiles: the same images)
@pytest.fixture(scope="module", params=[(None, False), ("median", False), ("cubql", False), (None, True)],
                ids=["default", "median", "cubql", "tiles"])
def setup(request):
    meshes = make_meshes()
    rng = np.random.default_rng(0)
    albedo = [rng.uniform(0.2, 0.9, len(m.faces)).astype(np.float32) for m in meshes]
    scenes = [scene_from_trimesh(m, f"m{i}", face_albedo=albedo[i], num_samples=5000) for i, m in enumerate(meshes)]
    n = 6
    bvh, tiles = request.param
    cfg = SimCfg(res=RES, obs_res=RES, far=30.0, store_hits=True, bvh_constructor=bvh, cast_tiles=tiles)
    sim = Simulator(scenes, n, cfg)
    yaw = rng.uniform(-math.pi, math.pi, n)
    scale = rng.uniform(0.6, 1.6, n)
    trans = np.c_[rng.uniform(-2, 2, (n, 2)), np.zeros(n)]
    poses = []
    for e in range(n):
        ang = rng.uniform(-math.pi, math.pi)
        dist = rng.uniform(4.5, 6.5)
        cam = np.array([trans[e, 0] + dist * math.cos(ang), trans[e, 1] + dist * math.sin(ang), rng.uniform(1, 8)])
        target = trans[e] + np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 1.5])
        poses.append(look_at(cam, target))
    poses = np.stack(poses)
    scene_ids = np.arange(n) % len(scenes)
    sim.reset(scene_ids=scene_ids, yaw=yaw, scale=scale, translation=trans, poses=poses)
    return sim, meshes, albedo, scene_ids, yaw, scale, trans, poses


def reference(sim, mesh, albedo, yaw, t, s, pose):
    """Depth [R*R], grey [R*R], hit points, hit mask from trimesh on the world-placed mesh."""
    cfg = sim.cfg
    wm = place(mesh, yaw, t, s)
    dirs, f = pixel_dirs(pose, cfg.res, cfg.fov_deg)
    cam = np.asarray(pose[:3], np.float64)
    origins = np.repeat(cam[None], len(dirs), 0)
    tri, ray, loc = RayMeshIntersector(wm).intersects_id(origins, dirs, multiple_hits=False, return_locations=True)
    depth = np.full(len(dirs), cfg.far)
    gray = np.zeros(len(dirs))
    hit = np.zeros(len(dirs), bool)
    z = (loc - cam) @ f
    keep = z < cfg.far
    tri, ray, loc, z = tri[keep], ray[keep], loc[keep], z[keep]
    depth[ray] = z
    hit[ray] = True
    nrm = wm.face_normals[tri]
    nrm = np.where(((nrm * dirs[ray]).sum(1) > 0)[:, None], -nrm, nrm)
    lvec = np.asarray(cfg.light_pos) - loc
    lam = np.maximum((nrm * lvec).sum(1) / np.linalg.norm(lvec, axis=1), 0)
    gray[ray] = albedo[tri] * (cfg.ambient + (1 - cfg.ambient) * lam)
    pts = np.zeros((len(dirs), 3))
    pts[ray] = loc
    return depth, gray, pts, hit


def test_depth_gray_hits_match_trimesh(setup):
    sim, meshes, albedo, scene_ids, yaw, scale, trans, poses = setup
    depth = sim.depth.numpy().reshape(sim.num_envs, -1)
    gray = sim.gray.numpy().reshape(sim.num_envs, -1)
    hits = sim.hits.numpy().reshape(sim.num_envs, -1, 3)
    for e in range(sim.num_envs):
        s = scene_ids[e]
        d_ref, g_ref, p_ref, h_ref = reference(sim, meshes[s], albedo[s], yaw[e], trans[e], scale[e], poses[e])
        h = depth[e] < sim.cfg.far
        assert 0.02 < h_ref.mean() < 0.98, "the camera should see part of the scene"
        # hit/miss may differ only on rays grazing a silhouette edge
        assert (h != h_ref).sum() <= 2, f"env {e}: {(h != h_ref).sum()} hit/miss disagreements"
        both = h & h_ref
        np.testing.assert_allclose(depth[e][both], d_ref[both], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(hits[e][both], p_ref[both], atol=2e-3)
        np.testing.assert_array_equal(depth[e][~h], sim.cfg.far)
        # grey: same face except at triangle edges; compare where the shading is unambiguous
        close = np.abs(gray[e][both] - g_ref[both]) < 1e-3
        assert close.mean() > 0.97, f"env {e}: grey matches on {close.mean():.3f} of the hits"
        np.testing.assert_array_equal(gray[e][~h], 0.0)


def test_frame_ring_and_downsample():
    mesh = make_meshes()[2]
    scenes = [scene_from_trimesh(mesh, "m", num_samples=2000)]
    for res, obs in ((32, 16), (24, 16), (16, 16)):
        cfg = SimCfg(res=res, obs_res=obs, num_frames=3)
        sim = Simulator(scenes, 2, cfg)
        p0 = np.stack([look_at(np.array([9.0, 2.0, 4.0]), (0, 0, 1)), look_at(np.array([-8.0, 5.0, 6.0]), (0, 0, 1))])
        sim.reset(poses=p0)
        f_first = sim.frames[:, 0].clone()
        assert torch.count_nonzero(sim.frames[:, 1:]) == 0
        p1 = torch.as_tensor(np.stack([look_at(np.array([2.0, 9.0, 5.0]), (0, 0, 1))] * 2))
        sim.step(p1)
        torch.testing.assert_close(sim.frames[:, 1], f_first, rtol=0, atol=0)
        gray = sim.gray.numpy()
        ref = np.zeros((2, obs, obs), np.float32)
        for i in range(obs):
            r0, r1 = i * res // obs, max((i + 1) * res // obs, i * res // obs + 1)
            for j in range(obs):
                c0, c1 = j * res // obs, max((j + 1) * res // obs, j * res // obs + 1)
                ref[:, i, j] = gray[:, r0:r1, c0:c1].mean(axis=(1, 2))
        np.testing.assert_allclose(sim.frames[:, 0].numpy(), ref, atol=1e-6)
        sim.step(p1)
        torch.testing.assert_close(sim.frames[:, 2], f_first, rtol=0, atol=0)
