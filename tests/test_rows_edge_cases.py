"""Edge cases of the element access by address (``kernels/rows.py``: the casts' stores, the camera rows, the fine
lookup's tables) and of ``env_ids.env_indices``, found by hand mutation testing: each test checks a rule the broader
tests do not reach against an independent reference (trimesh's ray casting, a brute-force voxel lookup in numpy, the
documented errors). The bare depth cast (the benchmark's yardstick), the RGB image outside the frame ring (res !=
obs_res), fine-lookup tables whose per-scene offsets differ, env ids in a tensor on another device, empty ids, and
the task's and ``load_state``'s range errors. CPU only."""

import dataclasses
import math
import re

import numpy as np
import pytest
import torch
import warp as wp
from test_kernels_camera import RES, make_meshes, reference
from test_rgb import colors_for, placed_envs, reference_rgb
from test_task import scenes, task  # noqa: F401 (scenes: the task's fixture)

from gennbv_warp.env_ids import env_indices
from gennbv_warp.kernels import camera
from gennbv_warp.kernels.fine_lookup import FineLookup, fine_voxel_index
from gennbv_warp.pool import ScenePool, brick_map
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.simulator import SimCfg, Simulator

CPU = "cpu"


@wp.kernel
def _fine_at(points: wp.array(dtype=wp.vec3), scene: int, fl: FineLookup, out: wp.array(dtype=wp.int32)):
    t = wp.tid()
    out[t] = fine_voxel_index(points[t], scene, fl)


def test_fine_lookup_tables_whose_scene_offsets_differ():
    """``fine_voxel_index`` over three scenes' brick maps where a scene's brick-table offset (all bricks of the
    brick grid) differs from its occupied-brick offset (masks and bases): scene 0 has empty bricks. Every voxel
    centre in and one voxel around each queried lattice against the voxel set (the voxel's own index or -1). Scene
    2 (dense) comes last so that a lookup from the wrong offset stays inside the arrays."""
    rng = np.random.default_rng(13)
    origins = [np.array([0.0, 0.0, 0.0]), np.array([-1.0, 2.0, 0.5]), np.array([3.0, -2.0, 1.0])]
    sizes = [0.5, 0.25, 0.5]
    dims = [np.array([8, 8, 8]), np.array([5, 9, 6]), np.array([8, 8, 8])]
    truths, maps = [], []
    for s, d in enumerate(dims):
        lin = np.arange(int(np.prod(d)))
        i = lin % d[0]
        keep = rng.random(len(lin)) < (0.5 if s != 2 else 0.7)
        if s == 0:
            keep &= i < 4  # only the bricks at i < 4: 4 of 8 occupied
        keys = lin[keep]
        truths.append(set(keys.tolist()))
        maps.append(brick_map(keys, d))
    tables, masks, bases, orders, bdims = zip(*maps)
    assert len(tables[0]) == 8 and len(masks[0]) == 4
    fl = FineLookup()
    fl.origin = wp.array(np.stack(origins).astype(np.float32), dtype=wp.vec3, device=CPU)
    fl.size = wp.array(np.array(sizes, np.float32), device=CPU)
    fl.inv_size = wp.array(np.array([1.0 / s for s in sizes], np.float32), device=CPU)  # powers of two: exact
    fl.dims = wp.array(np.stack(dims).astype(np.int32), dtype=wp.vec3i, device=CPU)
    fl.brick_dims = wp.array(np.stack(bdims).astype(np.int32), dtype=wp.vec3i, device=CPU)
    fl.brick_table = wp.array(np.concatenate(tables).astype(np.int32), device=CPU)
    fl.brick_table_offset = wp.array(np.cumsum([0] + [len(t) for t in tables[:-1]]).astype(np.int32), device=CPU)
    fl.brick_mask = wp.array(np.concatenate(masks), dtype=wp.uint64, device=CPU)
    fl.brick_base = wp.array(np.concatenate(bases).astype(np.int32), device=CPU)
    fl.brick_offset = wp.array(np.cumsum([0] + [len(m) for m in masks[:-1]]).astype(np.int32), device=CPU)
    assert fl.brick_table_offset.numpy()[1] != fl.brick_offset.numpy()[1]
    for s in (0, 1):
        d = dims[s]
        c = np.stack(np.meshgrid(*[np.arange(-1, k + 1) for k in d], indexing="ij"), -1).reshape(-1, 3)
        p = (origins[s] + (c + 0.5) * sizes[s]).astype(np.float32)
        out = wp.zeros(len(p), dtype=wp.int32, device=CPU)
        wp.launch(_fine_at, len(p), [wp.array(p, dtype=wp.vec3, device=CPU), s, fl, out], device=CPU)
        got = out.numpy()
        inside = np.all((c >= 0) & (c < d), 1)
        lin = c[:, 0] + d[0] * (c[:, 1] + d[1] * c[:, 2])
        want = np.array([int(k) if ok and int(k) in truths[s] else -1 for k, ok in zip(lin, inside)])
        key = np.where(got < 0, -1, orders[s][np.clip(got, 0, len(orders[s]) - 1)])
        assert (want >= 0).sum() > 50 and (want < 0).sum() > 50
        np.testing.assert_array_equal(key, want, err_msg=f"scene {s}")


@pytest.mark.parametrize("tiles", [0, 1])
def test_bare_depth_cast_matches_trimesh(tiles):
    """``camera.cast_depth`` (only the benchmark launches it) against trimesh on the placed meshes: the scene-frame
    camera origin, pixel (i, j) stored at i W + j, in row-major and in 4 x 8 tile thread order (22 px: edge tiles
    reach past the image)."""
    rng = np.random.default_rng(14)
    meshes = make_meshes()
    albedo = [np.full(len(m.faces), 0.5, np.float32) for m in meshes]
    n = 3
    sim = Simulator([scene_from_trimesh(m, f"m{i}", num_samples=500) for i, m in enumerate(meshes)], n,
                    SimCfg(res=RES, obs_res=RES, far=30.0, cast_tiles=bool(tiles)))
    yaw, scale, trans, poses = placed_envs(rng, n)
    scene_ids = np.arange(n) % len(meshes)
    sim.reset(scene_ids=scene_ids, yaw=yaw, scale=scale, translation=trans, poses=poses)
    depth = wp.full((n, RES, RES), -1.0, dtype=wp.float32, device=CPU)
    wp.launch(camera.cast_depth, (n, camera.cast_threads(RES, RES, bool(tiles))),
              [sim._cams, sim._scene_ids, sim.pool.mesh_ids, float(sim.cfg.far), tiles, depth], device=CPU)
    got = depth.numpy().reshape(n, -1)
    for e in range(n):
        s = scene_ids[e]
        d_ref, _, _, h_ref = reference(sim, meshes[s], albedo[s], yaw[e], trans[e], scale[e], poses[e])
        assert 0.05 < h_ref.mean() < 0.95, "the camera should see part of the scene"
        h = got[e] < sim.cfg.far
        assert (h != h_ref).sum() <= 2, f"env {e}: {(h != h_ref).sum()} hit/miss disagreements"
        np.testing.assert_allclose(got[e][h & h_ref], d_ref[h & h_ref], rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(got[e][~h], sim.cfg.far)


def test_rgb_image_outside_the_frame_ring_matches_trimesh():
    """With res != obs_res the RGB goes to ``rgb`` [N, 3, H, W] (channel c at c H W + i W + j), not into the ring:
    face and vertex colours against trimesh's ray casting (the frames are its box average, checked elsewhere)."""
    rng = np.random.default_rng(12)
    meshes = make_meshes()[:2]
    albedo = [rng.uniform(0.2, 0.9, len(m.faces)).astype(np.float32) for m in meshes]
    colors = colors_for(meshes + [meshes[0]], rng)[:2]  # scene 0 face colours, 1 vertex colours
    scenes = [dataclasses.replace(scene_from_trimesh(m, f"m{i}", face_albedo=albedo[i], num_samples=500),
                                  color=colors[i]) for i, m in enumerate(meshes)]
    n = 2
    sim = Simulator(scenes, n, SimCfg(res=RES, obs_res=RES // 2, far=30.0, color="rgb"))
    yaw, scale, trans, poses = placed_envs(rng, n)
    scene_ids = np.arange(n)
    sim.reset(scene_ids=scene_ids, yaw=yaw, scale=scale, translation=trans, poses=poses)
    assert tuple(sim.rgb.shape) == (n, 3, RES, RES)
    gray = sim.gray.numpy().reshape(n, -1)
    rgb = sim.rgb.numpy().reshape(n, 3, -1).transpose(0, 2, 1)
    depth = sim.depth.numpy().reshape(n, -1)
    for e in range(n):
        s = scene_ids[e]
        g_ref, c_ref, h_ref = reference_rgb(sim.cfg, meshes[s], albedo[s], colors[s], yaw[e], trans[e], scale[e],
                                            poses[e])
        h = depth[e] < sim.cfg.far
        assert 0.05 < h_ref.mean() < 0.95 and (h != h_ref).sum() <= 2
        same = h & h_ref & (np.abs(gray[e] - g_ref) < 1e-4)  # the same face (random albedo per face)
        assert same.mean() > 0.9 * h_ref.mean()
        np.testing.assert_allclose(rgb[e][same], c_ref[same], atol=2e-3, err_msg=f"env {e} (scene {s})")
        np.testing.assert_array_equal(rgb[e][~h], 0.0)
        assert np.abs(rgb[e] - gray[e][:, None]).max() > 0.03  # coloured, not the grey thrice


def test_env_ids_in_a_tensor_on_another_device_are_checked_on_the_host():
    """Only a tensor already on the target device is range-checked there (by an assert); one elsewhere (here a CPU
    tensor for the ``meta`` device) is read on the host, a ValueError naming the input."""
    with pytest.raises(ValueError, match=re.escape("ids must be in [0, 4), got 1..5")):
        env_indices(torch.tensor([1, 5]), 4, "meta", name="ids")
    out = env_indices(torch.tensor([3, 0]), 4, "meta")
    assert (out.device.type, out.dtype, tuple(out.shape)) == ("meta", torch.long, (2,))
    with pytest.raises(RuntimeError):  # on the device: the assert (a RuntimeError on the CPU)
        env_indices(torch.tensor([1, 5]), 4, CPU)


@pytest.mark.parametrize("empty", [[], (), np.array([]), torch.empty(0), range(0)], ids=lambda v: type(v).__name__)
def test_empty_env_ids_are_long_indices(empty):
    """No env: 1-D long indices like any other (``[]`` is a float tensor), usable to index a buffer."""
    out = env_indices(empty, 4, CPU)
    assert (out.dtype, tuple(out.shape), out.device.type) == (torch.long, (0,), "cpu")
    assert torch.arange(4)[out].numel() == 0


def test_load_state_names_and_ranges_src_env_ids_by_the_source():
    """``load_state``'s ids index the source's envs: their range is the source's N and the error names them."""
    import trimesh

    box = trimesh.creation.box(extents=(4.0, 4.0, 4.0)).apply_translation((0.0, 0.0, 2.0))
    pool = ScenePool([scene_from_trimesh(box, "box", num_samples=500)])
    cfg = SimCfg(res=8, obs_res=8, grid_res=10)
    src, dst = Simulator(pool, 3, cfg), Simulator(pool, 2, cfg)
    src.reset(poses=torch.tensor([[0.0, 8.0, 3.0, 0.0, -1.5], [8.0, 0.0, 3.0, 0.0, math.pi],
                                  [0.0, -8.0, 3.0, 0.0, 1.5]]))
    dst.reset()
    with pytest.raises(ValueError, match=re.escape("src_env_ids must be in [0, 3), got 0..3")):
        dst.load_state(src, [0, 3])
    dst.load_state(src, [2, 1])  # 2 is beyond dst's own N
    assert torch.equal(dst.poses, src.poses[[2, 1]])


def test_task_env_ids_in_a_tensor_are_range_checked_on_the_host(scenes):  # noqa: F811
    """The task reads the range of tensor ids on the host (a ValueError, nothing reset), as for lists."""
    env = task(scenes, num_envs=3)
    env.reset()
    for bad, why in [(torch.tensor([3]), r"must be in \[0, 3\), got 3\.\.3"),
                     (torch.tensor([-1, 0]), r"must be in \[0, 3\), got -1\.\.0")]:
        with pytest.raises(ValueError, match="^env_ids " + why):
            env.reset_idx(bad)
    env.reset_idx(torch.tensor([2, 0]))
