"""Edge cases found by mutation testing: ground-truth sampling (a mesh whose every face is in the base plane, fresh
draws in later rounds when samples are rejected, float noise in the ground plane), the fine lattice's dtypes, the fit
of a mesh under one unit, and the simulator's state copies (load_state's collision flag, hits and probabilities)."""

import numpy as np
import pytest
import torch
import trimesh

from gennbv_warp.scenes import fine_lattice, sample_surface, scene_from_trimesh
from gennbv_warp.simulator import SimCfg, Simulator


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))  # nothing here loads scenes; kept off the user's cache


def test_all_base_faces_fall_back_to_plain_area_weighting():
    # A flat plate: every face lies in the lowest plane, so drop_base would leave nothing; the faces are then
    # sampled as they are, area-weighted (faces of area 2 and 1: 2/3 and 1/3 of the samples).
    plate = trimesh.Trimesh([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    np.testing.assert_allclose(plate.area_faces, [2.0, 1.0])
    n = 6000
    p, fi = sample_surface(plate, n, seed=3, drop_base=True, return_index=True)
    frac = np.bincount(fi, minlength=2) / n
    assert abs(frac[0] - 2 / 3) < 4 * np.sqrt(2 / 9 / n)
    _, dist, tri = trimesh.proximity.closest_point(plate, p[::10].astype(np.float64))
    assert dist.max() < 1e-6
    # ... and a scene of it holds samples on both triangles.
    s = scene_from_trimesh(plate, "plate", num_samples=2000, fine_voxel_size=0.25)
    assert (s.surface_points[:, 0] < s.surface_points[:, 1] - 0.2).any()  # the second triangle (above the diagonal)
    assert (s.surface_points[:, 0] > s.surface_points[:, 1] + 0.2).any()


def test_rounds_after_a_rejection_draw_fresh_samples():
    # Reject the lower half of a sphere: about half of each round survives, so several rounds are drawn. Each round
    # must be a fresh draw: the face sequence of the kept samples is iid (faces of equal area on an icosphere), so no
    # shift of it matches itself much more often than 1 / F of the time (a replayed round would match ~100 %).
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)  # 320 faces
    n = 1500
    p, fi = sample_surface(sphere, n, seed=7, reject=lambda pts, f: pts[:, 2] < 0.0, return_index=True)
    assert p.shape == (n, 3) and (p[:, 2] >= 0).all()
    assert len(np.unique(p, axis=0)) == n
    expected = 1.0 / (len(sphere.faces) / 2)
    worst = max(np.mean(fi[:-m] == fi[m:]) for m in range(1, n - 200))
    assert worst < expected + 0.05


def _box_sim(n, **cfg):
    box = trimesh.creation.box(extents=(4.0, 3.0, 3.0))
    box.apply_translation((0.0, 0.0, 1.5))
    c = SimCfg(res=12, obs_res=12, grid_res=8, num_frames=2, **cfg)
    return Simulator([scene_from_trimesh(box, "box", num_samples=2000)], n, c)


def _outside(n):
    return torch.tensor([[4.5, 0.0, 2.0, 0.0, np.pi]] * n, dtype=torch.float32)  # 4.5 m out on +x, facing -x


def test_load_state_carries_the_collision_flag():
    # env 1 flies into the box (a collision), env 0 stays outside: collided = [0, 1] by hand; a simulator loading
    # envs [1, 0] must report [1, 0] before it takes a step of its own.
    sim = _box_sim(2)
    sim.reset(poses=_outside(2))
    move = _outside(2)
    move[1, :3] = torch.tensor([0.0, 0.0, 1.5])  # the box's centre
    sim.step(move)
    assert sim.collided.tolist() == [0, 1]
    other = Simulator(sim.pool, 2, sim.cfg)
    other.load_state(sim, [1, 0])
    assert other.collided.tolist() == [1, 0]


def test_load_state_refreshes_hits_and_occupancy_prob():
    # The derived views of a loaded simulator describe the loaded state, not its own earlier one: occupancy_prob is
    # sigmoid(log_odds * logodds_unit) of the copied grid, hits are on the box surface where the copied depth hits.
    sim = _box_sim(2, store_hits=True, store_occupancy_prob=True)
    sim.reset(poses=_outside(2))
    move = _outside(2)
    move[0, :3] = torch.tensor([0.0, 4.0, 2.0])
    move[0, 3:] = torch.tensor([0.0, -np.pi / 2])  # 4 m out on +y, facing -y
    sim.step(move)
    other = Simulator(sim.pool, 2, sim.cfg)  # its own state: the default pose, never reset
    other.load_state(sim, [0, 1])
    lo = other.log_odds.numpy().astype(np.float64)
    assert np.abs(lo).sum() > 0
    ref = 1.0 / (1.0 + np.exp(-lo * sim.cfg.logodds_unit))
    np.testing.assert_allclose(other.occupancy_prob.numpy(), ref, rtol=1e-6)
    hit = other.depth.numpy() < sim.cfg.far
    assert hit.sum() > 50
    box = trimesh.creation.box(extents=(4.0, 3.0, 3.0))
    box.apply_translation((0.0, 0.0, 1.5))
    _, dist, _ = trimesh.proximity.closest_point(box, other.hits.numpy()[hit].astype(np.float64))
    assert dist.max() < 1e-3
    torch.testing.assert_close(other.hits, sim.hits, rtol=0, atol=0)


def test_fit_scales_up_a_mesh_smaller_than_a_unit():
    # A 0.3 x 0.6 x 0.1 box far from the origin: s = min(15 / 0.3, 15 / 0.6, 8 / 0.1) = 25 by hand, so it becomes
    # 7.5 x 15 x 2.5, centred in x, y with its base at z = 0. A flat square (no z extent) is fitted by x, y alone.
    from gennbv_warp.scenes import fit_mesh
    small = trimesh.creation.box(extents=(0.3, 0.6, 0.1))
    small.apply_translation((100.0, -50.0, 3.0))
    fitted, s = fit_mesh(small, (15.0, 15.0, 8.0))
    assert s == pytest.approx(25.0)
    np.testing.assert_allclose(fitted.bounds, [[-3.75, -7.5, 0.0], [3.75, 7.5, 2.5]], atol=1e-6)
    flat = trimesh.Trimesh([[0, 0, 1], [0.5, 0, 1], [0.5, 0.5, 1], [0, 0.5, 1]], [[0, 1, 2], [0, 2, 3]], process=False)
    fitted, s = fit_mesh(flat, (15.0, 15.0, 8.0))
    assert s == pytest.approx(30.0)
    np.testing.assert_allclose(fitted.bounds, [[-7.5, -7.5, 0.0], [7.5, 7.5, 0.0]], atol=1e-6)


def test_fine_lattice_arrays_have_the_documented_dtypes():
    # Scene.fine_origin is [3] float32 (the simulator's lattice origin), fine_dims [3] int32, fine_voxels int64.
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.25]], np.float32)
    origin, dims, keys = fine_lattice(pts, 0.25)
    assert origin.dtype == np.float32 and dims.dtype == np.int32 and keys.dtype == np.int64
    np.testing.assert_array_equal(origin, np.float32([-0.125, -0.125, -0.125]))
    s = scene_from_trimesh(trimesh.creation.box(extents=(1.0, 1.0, 1.0)), "cube", num_samples=500)
    assert s.fine_origin.dtype == np.float32 and s.fine_dims.dtype == np.int32


def test_base_faces_found_despite_float_noise_in_the_ground_plane():
    # A 12 x 10 x 5 m box whose bottom vertices carry float32-sized noise (a few 1e-7 m, as after turning a float32
    # y-up file z-up): its two bottom triangles are still the base (relative tolerance 1e-6 of the extent), and no
    # sample falls there; the top and the walls are not base.
    from gennbv_warp.scenes.ground_truth import base_faces
    box = trimesh.creation.box(extents=(12.0, 10.0, 5.0))
    v = box.vertices.copy()
    v[:, 2] += 2.5
    bottom = v[:, 2] < 1.0
    v[bottom, 2] = np.array([0.0, 3e-7, 1e-7, 4e-7])[: bottom.sum()]
    mesh = trimesh.Trimesh(v, box.faces, process=False)
    centre_z = mesh.triangles_center[:, 2]
    np.testing.assert_array_equal(base_faces(mesh), centre_z < 1e-3)
    assert base_faces(mesh).sum() == 2
    p = sample_surface(mesh, 4000, seed=2, drop_base=True)
    assert p[:, 2].min() > 1e-3
