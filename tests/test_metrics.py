"""Metrics against hand-computed curves and point sets."""

import math

import numpy as np
import pytest
import torch

from gennbv_warp import metrics


def test_auc_and_fcr_hand_computed():
    curve = torch.tensor([[0.1, 0.5, 0.9], [0.2, 0.2, 0.2]])
    assert torch.allclose(metrics.mean_auc(curve), torch.tensor([0.5, 0.2]))
    assert torch.allclose(metrics.final_coverage(curve), torch.tensor([0.9, 0.2]))
    # numpy works too; a 30-view ramp 1/30 .. 30/30 has AUC 31/60
    ramp = np.arange(1, 31) / 30.0
    assert metrics.mean_auc(ramp) == pytest.approx(31 / 60)
    assert metrics.final_coverage(ramp) == 1.0


def test_chamfer_hand_computed():
    scan = np.array([[0, 0, 0], [1, 0, 0]], float)
    gt = np.array([[0, 0, 0], [0, 0, 2]], float)
    # scan -> gt: 0 and 1 (mean 0.5); gt -> scan: 0 and 2 (mean 1.0); 0.5 * (0.5 + 1.0) = 0.75 m
    assert metrics.chamfer_accuracy(scan, gt) == pytest.approx(0.75)
    assert metrics.chamfer_accuracy_cm(scan, gt) == pytest.approx(75.0)
    # not squared: a single pair 3-4-5 apart gives 5, not 25
    assert metrics.chamfer_accuracy(np.array([[3.0, 4.0, 0.0]]), np.zeros((1, 3))) == pytest.approx(5.0)
    assert math.isnan(metrics.chamfer_accuracy(np.zeros((0, 3)), gt))


def test_chamfer_matches_brute_force():
    rng = np.random.default_rng(0)
    scan, gt = rng.normal(size=(40, 3)), rng.normal(size=(55, 3))
    d = np.linalg.norm(scan[:, None] - gt[None], axis=-1)
    ref = 0.5 * (d.min(1).mean() + d.min(0).mean())
    assert metrics.chamfer_accuracy(scan, gt) == pytest.approx(ref, rel=1e-9)


def test_voxel_downsample_centroids():
    pts = np.array([[0.01, 0.01, 0.01], [0.03, 0.01, 0.01], [0.07, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    out = metrics.voxel_downsample(pts, 0.05)
    ref = {(0.02, 0.01, 0.01), (0.07, 0.0, 0.0), (-0.01, 0.0, 0.0)}
    assert {tuple(np.round(p, 6)) for p in out} == ref


def test_scan_accumulator_frames_voxels_and_accuracy():
    # env 0: identity; env 1: t = (10, 0, 0), yaw = 90 deg, scale 2; env 2 sees nothing.
    t = torch.tensor([[0.0, 0, 0], [10.0, 0, 0], [0.0, 0, 0]])
    yaw = torch.tensor([0.0, math.pi / 2, 0.0])
    scale = torch.tensor([1.0, 2.0, 1.0])
    acc = metrics.ScanAccumulator(t, yaw, scale, voxel=0.5)
    hits = torch.zeros(3, 1, 2, 3)
    valid = torch.zeros(3, 1, 2, dtype=torch.bool)
    hits[0, 0, 0] = torch.tensor([0.1, 0.1, 0.1])
    hits[0, 0, 1] = torch.tensor([0.3, 0.1, 0.1])  # same 0.5 m voxel as the first
    # scene point (1, 0, 0) -> world t + 2 * Rz(90) (1, 0, 0) = (10, 2, 0)
    hits[1, 0, 0] = torch.tensor([10.0, 2.0, 0.0])
    hits[1, 0, 1] = torch.tensor([99.0, 99.0, 99.0])  # invalid pixel, must be ignored
    valid[0, 0, :] = True
    valid[1, 0, 0] = True
    acc.add(hits, valid)
    # second view: env 0 adds one more point to the same voxel, the centroid is over all three
    hits2 = torch.zeros_like(hits)
    hits2[0, 0, 0] = torch.tensor([0.2, 0.4, 0.1])
    valid2 = torch.zeros_like(valid)
    valid2[0, 0, 0] = True
    acc.add(hits2, valid2)

    np.testing.assert_allclose(acc.points(0), [[0.2, 0.2, 0.1]], atol=1e-6)
    np.testing.assert_allclose(acc.points(1), [[1.0, 0.0, 0.0]], atol=1e-6)
    assert acc.points(2).shape == (0, 3)
    assert acc.num_points().tolist() == [1, 1, 0]

    gt0 = np.array([[0.2, 0.2, 0.1], [0.2, 0.2, 1.1]])  # scan->gt 0, gt->scan 0 and 1: 0.5 * (0 + 0.5) = 0.25 m
    gt1 = np.array([[1.0, 0.0, 0.5]])  # 0.5 scene metres both ways = 1.0 world metre at scale 2
    out = acc.accuracy_cm([gt0, gt1], env_scenes=[0, 1, 0])
    assert out[0] == pytest.approx(25.0)
    assert out[1] == pytest.approx(100.0)
    assert math.isnan(out[2])


def test_world_to_scene_inverts_transform():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(10, 3))
    t, yaw, s = np.array([1.0, -2.0, 0.5]), 0.7, 1.3
    c, sn = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
    world = t + s * p @ rz.T
    np.testing.assert_allclose(metrics.world_to_scene(world, t, yaw, s), p, atol=1e-9)


def test_scan_accumulator_is_the_downsampled_union_of_scene_frame_hits():
    """Over two views, env n's centroids are voxel_downsample of all its valid hits moved into its scene frame."""
    rng = np.random.default_rng(4)
    n, h, w, voxel = 3, 5, 7, 0.3
    t = rng.uniform(-3, 3, (n, 3))
    yaw, scale = rng.uniform(-math.pi, math.pi, n), rng.uniform(0.7, 1.5, n)
    acc = metrics.ScanAccumulator(torch.as_tensor(t), torch.as_tensor(yaw), torch.as_tensor(scale), voxel=voxel)
    seen = [[] for _ in range(n)]
    for _ in range(2):
        hits = rng.uniform(-2, 2, (n, h, w, 3))
        valid = rng.random((n, h, w)) < 0.7
        acc.add(torch.as_tensor(hits), torch.as_tensor(valid))
        for e in range(n):
            seen[e].append(hits[e][valid[e]])
    for e in range(n):
        ref = metrics.voxel_downsample(metrics.world_to_scene(np.concatenate(seen[e]), t[e], yaw[e], scale[e]), voxel)
        got = acc.points(e)
        order = np.lexsort(got.T[::-1]), np.lexsort(ref.T[::-1])
        np.testing.assert_allclose(got[order[0]], ref[order[1]], atol=1e-12)
    # one transform per point equals the per-env form
    p = rng.normal(size=(6, 3))
    env = np.array([0, 2, 1, 1, 0, 2])
    np.testing.assert_allclose(metrics.world_to_scene(p, t[env], yaw[env], scale[env]),
                               np.stack([metrics.world_to_scene(p[i:i + 1], t[e], yaw[e], scale[e])[0]
                                         for i, e in enumerate(env)]), atol=1e-12)
