"""Ground truth: samples on the surface (trimesh proximity), area weighting, the ground plane and buried pieces left
out, and voxel sets equal to trimesh's voxelization on the same lattice."""

import numpy as np
import pytest
import trimesh

from gennbv_warp.scenes import build_house, fine_lattice, grid_surface_voxels, sample_surface, scene_from_trimesh


@pytest.fixture(scope="module")
def house():
    return build_house(3)


@pytest.fixture(scope="module")
def house_scene_gt(house):
    return scene_from_trimesh(house.mesh, "h3", house.albedo, num_samples=20_000, reject=house.buried)


def test_samples_lie_on_the_surface(house, house_scene_gt):
    pts = house_scene_gt.surface_points[::10].astype(np.float64)
    _, dist, _ = trimesh.proximity.closest_point(house.mesh, pts)
    assert dist.max() < 1e-4  # float32 storage of ~10 m coordinates


def test_no_samples_on_the_ground_or_buried(house, house_scene_gt):
    pts = house_scene_gt.surface_points.astype(np.float64)
    assert pts[:, 2].min() > 1e-6  # faces in the z = 0 plane are never sampled
    # Independent check with trimesh: no sample is inside another body by more than 1e-4 m (signed distance > 0 is
    # inside in trimesh's convention).
    sub = pts[::20]
    depth = np.stack([trimesh.proximity.signed_distance(p, sub) for p in house.assembly.part_meshes()])
    assert depth.max() < 1e-4
    # ... while plain sampling (no rejection) does put samples deep inside other bodies (e.g. wing tops under roofs).
    plain = sample_surface(house.mesh, 2_000, seed=1).astype(np.float64)
    depth_plain = np.stack([trimesh.proximity.signed_distance(p, plain) for p in house.assembly.part_meshes()])
    assert (depth_plain.max(0) > 1e-2).mean() > 0.05
    # Faces left out as a whole are inside another body: their centres are deep inside by trimesh's measure.
    ex = house.assembly.burial.exclude
    assert ex.any()
    centres = house.mesh.triangles_center[ex]
    inside = np.stack([trimesh.proximity.signed_distance(p, centres) for p in house.assembly.part_meshes()])
    assert np.all(inside.max(0) > 0)


def test_area_weighted_and_deterministic():
    box = trimesh.creation.box(extents=(1.0, 2.0, 4.0))  # face areas 8, 4, 2 per pair
    box.apply_translation((0, 0, 2.0))
    n = 60_000
    p = sample_surface(box, n, seed=5)
    assert np.array_equal(p, sample_surface(box, n, seed=5))
    on_x = np.isclose(np.abs(p[:, 0]), 0.5, atol=1e-6).mean()
    on_y = np.isclose(np.abs(p[:, 1]), 1.0, atol=1e-6).mean()
    on_z = (np.isclose(p[:, 2], 0.0, atol=1e-6) | np.isclose(p[:, 2], 4.0, atol=1e-6)).mean()
    total = 2 * (8 + 4 + 2)
    for frac, area in ((on_x, 8.0), (on_y, 4.0), (on_z, 2.0)):
        expect = 2 * area / total
        assert abs(frac - expect) < 4 * np.sqrt(expect * (1 - expect) / n)
    q = sample_surface(box, n, seed=5, drop_base=True)
    assert q[:, 2].min() > 1e-6
    assert np.isclose(q[:, 2], 4.0, atol=1e-6).mean() == pytest.approx(2 / (total - 2), abs=0.01)


def _indices_to_keys(ijk, dims):
    return np.unique(ijk[:, 0] + dims[0] * (ijk[:, 1] + dims[1] * ijk[:, 2]))


def test_grid_voxels_match_trimesh_points_voxelization(house_scene_gt):
    pts = house_scene_gt.surface_points
    lo, hi, res = np.array([-10.0, -10.0, -1.0]), np.array([10.0, 10.0, 19.0]), 20
    pitch = (hi - lo) / res
    # trimesh's point voxelization: index = round((p - origin) / pitch) with origin the centre of voxel 0.
    ijk = trimesh.voxel.ops.points_to_indices(pts, pitch=pitch[0], origin=lo + pitch / 2)
    ok = np.all((ijk >= 0) & (ijk < res), axis=1)
    expected = _indices_to_keys(ijk[ok], (res, res, res))
    assert np.array_equal(grid_surface_voxels(pts, lo, hi, res), expected)
    # Points outside the grid are dropped: a grid covering only the lower half keeps only low cells.
    low = grid_surface_voxels(pts, lo, np.array([10.0, 10.0, 4.0]), (20, 20, 5))
    assert len(low) and low.max() < 20 * 20 * 5


def test_fine_voxels_match_trimesh_voxelization(house_scene_gt):
    s = house_scene_gt
    v = s.fine_voxel_size
    # 1) Exactly the voxelization of the samples on the same lattice.
    ijk = trimesh.voxel.ops.points_to_indices(s.surface_points, pitch=v, origin=s.fine_origin + v / 2)
    assert ijk.min() >= 0 and np.all(ijk < s.fine_dims)
    assert np.array_equal(s.fine_voxels, _indices_to_keys(ijk, s.fine_dims))


def test_fine_voxels_cover_trimesh_mesh_voxelization():
    # 2) Against trimesh's mesh voxelization of a closed body on our lattice (the mesh is shifted so that trimesh's
    # voxel centres are our lattice's centres). trimesh subdivides until every edge is shorter than pitch / 16 and
    # takes the voxel of each vertex: a near-exact set of the voxels the surface passes through. Our voxels come from
    # 100k random samples, so (a) they are surface voxels: all but float32 boundary cases (<= 0.5 %) are in
    # trimesh's set, and (b) they miss only voxels where the surface clips a corner with a tiny area (an expected
    # handful of samples or fewer): >= 95 % of trimesh's set, every miss next to one of ours.
    body = trimesh.creation.icosphere(subdivisions=3, radius=3.0)
    body.apply_translation((0.0, 0.0, 3.0))
    s = scene_from_trimesh(body, "sphere", num_samples=100_000, fine_voxel_size=0.25, drop_base=False)
    v, o, dims = s.fine_voxel_size, s.fine_origin.astype(np.float64), s.fine_dims
    shifted = body.copy()
    shifted.apply_translation(-(o + v / 2))
    grid = trimesh.voxel.creation.voxelize(shifted, pitch=v, edge_factor=16, max_iter=None)
    ijk = np.round(grid.points / v).astype(np.int64)  # voxel centres back to lattice indices
    ref = set(_indices_to_keys(ijk, dims).tolist())
    ours = set(s.fine_voxels.tolist())
    assert len(ours - ref) <= 0.005 * len(ours)
    assert len(ours & ref) >= 0.95 * len(ref)

    k = np.array(sorted(ours))
    i, j, l = k % dims[0], (k // dims[0]) % dims[1], k // (dims[0] * dims[1])
    near = set()
    for d in np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1]), -1).reshape(-1, 3):
        near |= set((i + d[0] + dims[0] * (j + d[1] + dims[1] * (l + d[2]))).tolist())
    assert (ref - ours) <= near


def test_fine_lattice_layout():
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.25], [0.1, 0.1, 0.1]], np.float32)
    origin, dims, keys = fine_lattice(pts, 0.25)
    np.testing.assert_allclose(origin, pts.min(0) - 0.125)
    ijk = np.floor((pts - origin) / 0.25).astype(int)
    assert np.all(ijk < dims)
    assert np.array_equal(keys, np.unique(ijk[:, 0] + dims[0] * (ijk[:, 1] + dims[1] * ijk[:, 2])))
