"""Procedural structures: families, determinism, closed outward bodies, the drawn fit box, the off-centre placement
inside the pose box for every yaw, the splits and their ground truth.

References: trimesh's watertightness, volume and ray-parity containment, brute-force rotations of the vertices
against the simulator's pose box, and interval arithmetic on the seed ranges."""

import itertools

import numpy as np
import pytest
import trimesh
from test_scenes_houses import _check_bodies, _geometry_hash

from gennbv_warp.scenes import house_scene
from gennbv_warp.scenes.splits import SPLITS, split_seeds
from gennbv_warp.scenes.structures import (
    CLEARANCE,
    FAMILIES,
    FOOTPRINT_RANGE,
    HEIGHT_RANGE,
    PLACEMENT_RADIUS,
    SHIFT_RANGE,
    build_structure,
)
from gennbv_warp.simulator import SimCfg

N = 70  # ten of each family


@pytest.fixture(scope="module")
def structures():
    return [build_structure(int(s)) for s in split_seeds("structures-train", N)]


def test_every_family_and_variant_in_the_first_scenes(structures):
    for split in ("structures-train", "structures-val", "structures-test"):
        first = {build_structure(int(s)).family for s in split_seeds(split, len(FAMILIES))}
        assert first == set(FAMILIES), split
    variants = {(s.family, s.variant.split("+")[0]) for s in structures}
    assert {v for f, v in variants if f == "tower"} == {"campanile", "chimney", "lighthouse", "water_tower"}
    assert {v for f, v in variants if f == "gate"} == {"triumphal", "city_gate", "torii"}
    assert {v for f, v in variants if f == "rotunda"} == {"plain", "peristyle", "portico"}
    labels = {lab for s in structures for lab in s.assembly.labels}
    assert {"spire", "bell_tower", "dome", "column", "pediment", "stack", "arch", "silo", "hall"} <= labels


def test_deterministic_and_distinct():
    a, b = build_structure(10_000_005), build_structure(10_000_005)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)
    assert np.array_equal(a.albedo, b.albedo) and a.as_meta() == b.as_meta()
    hashes = {_geometry_hash(build_structure(s).mesh) for s in range(12_000_000, 12_000_300)}
    assert len(hashes) == 300


def test_bodies_closed_and_outward(structures):
    for s in structures[::3]:
        _check_bodies(s)
        assert s.albedo.shape == (len(s.mesh.faces),) and np.all((s.albedo >= 0) & (s.albedo <= 1))
    for s in structures[:7]:  # a point just outside each face, along its normal, is outside that body
        for part in s.assembly.part_meshes():
            probe = part.triangles_center + 1e-3 * part.face_normals
            assert not part.contains(probe[:: max(1, len(probe) // 30)]).any()


def test_sizes_within_the_drawn_fit_box(structures):
    boxes = np.array([s.fit_box for s in structures])
    assert np.all((boxes[:, 2] >= HEIGHT_RANGE[0]) & (boxes[:, 2] <= HEIGHT_RANGE[1]))
    assert np.all(boxes[:, :2] <= FOOTPRINT_RANGE[1]) and np.all(boxes[:, :2] >= 2.0)
    ext = np.array([np.ptp(s.mesh.vertices, axis=0) for s in structures])
    assert np.all(ext <= boxes + 1e-9)
    for s, e, b in zip(structures, ext, boxes):  # the box decides the scale, unless the placement radius does
        radius = np.linalg.norm(s.mesh.vertices[:, :2], axis=1).max()
        assert np.isclose(np.max(e / b), 1.0) or np.isclose(radius, PLACEMENT_RADIUS)
        np.testing.assert_allclose(e, np.asarray(s.raw_size) * s.scale, rtol=1e-9)
    aspect = ext[:, 2] / ext[:, :2].max(1)
    assert (aspect > 1.2).sum() >= 5 and (aspect < 0.4).sum() >= 5  # tall-and-thin and wide-and-low ones
    assert ext[:, :2].max() > 11.0 and ext[:, :2].max(1).min() < 6.0  # footprints from small to large
    raw = build_structure(10_000_003, fit=None)
    lo, hi = raw.mesh.bounds
    assert raw.scale == 1.0 and abs(lo[2]) < 1e-9 and np.allclose((lo[:2] + hi[:2]) / 2, 0.0)


def test_off_centre_and_inside_the_pose_box_for_every_yaw(structures):
    cfg = SimCfg()
    lo_box, hi_box = np.asarray(cfg.pose_lo), np.asarray(cfg.pose_hi)
    shifts = []
    for s in structures:
        v = s.mesh.vertices
        lo, hi = v.min(0), v.max(0)
        assert abs(lo[2]) < 1e-9  # base on the ground
        np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, s.shift, atol=1e-9)  # the footprint centre is the shift
        d = np.hypot(*s.shift)
        assert SHIFT_RANGE[0] - 1e-9 <= d <= SHIFT_RANGE[1] + 1e-9
        shifts.append(d)
        for yaw in np.linspace(0, 2 * np.pi, 24, endpoint=False):  # the task's placement: yaw about the origin
            c, sn = np.cos(yaw), np.sin(yaw)
            xy = v[:, :2] @ np.array([[c, sn], [-sn, c]])
            world = np.column_stack([xy, v[:, 2]])
            assert np.all(world >= lo_box + [CLEARANCE, CLEARANCE, 0.0] - 1e-9)
            assert np.all(world <= hi_box - CLEARANCE + 1e-9)
    assert max(shifts) > 2.5 and np.median(shifts) > 1.2  # a few metres off-centre


def test_split_seed_ranges_disjoint_and_counts():
    assert [SPLITS[s].default_count for s in ("structures-train", "structures-val", "structures-test")] == [512, 20, 35]
    ranges = [(sp.seed_offset, sp.seed_offset + sp.max_count) for sp in SPLITS.values()]
    for (a0, a1), (b0, b1) in itertools.combinations(ranges, 2):
        assert a1 <= b0 or b1 <= a0, ((a0, a1), (b0, b1))  # every split's seeds, all of them, apart from the others


def test_ground_truth_leaves_out_buried_surface():
    scene = house_scene(5, split="structures-train", num_samples=20_000, cache=False)  # a peristyle-rich rotunda
    obj = build_structure(10_000_005)
    assert obj.family == "rotunda" and scene.meta["family"] == "rotunda"
    assert scene.meta["shift_m"] == [round(v, 3) for v in obj.shift]
    np.testing.assert_allclose(scene.vertices, obj.mesh.vertices, atol=1e-5)
    pts = scene.surface_points
    assert len(scene.fine_voxels) > 100 and np.all(pts[:, 2] > 1e-6)
    for part in obj.assembly.part_meshes():  # no sample lies deeper than 1 mm inside any body
        near = np.all((pts > part.bounds[0] - 1e-3) & (pts < part.bounds[1] + 1e-3), axis=1)
        if near.any():
            assert trimesh.proximity.signed_distance(part, pts[near]).max() < 1e-3
