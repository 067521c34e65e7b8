"""Procedural houses and cross-domain shapes: closed outward bodies (trimesh), determinism, diversity, kinds, sizes,
albedo, splits."""

import hashlib

import numpy as np
import pytest
import trimesh

from gennbv_warp.scenes import DETAILS, FOOTPRINTS, ROOFS, SHAPES, SPLITS, build_house, build_shape, make_house
from gennbv_warp.scenes.houses import FOOTPRINT_RANGE, HEIGHT_RANGE
from gennbv_warp.scenes.splits import procedural_source, split_seeds

N_HOUSES = 160
FIT = np.array([15.0, 15.0, 8.0])


@pytest.fixture(scope="module")
def houses():
    return [build_house(s) for s in range(N_HOUSES)]


def _geometry_hash(mesh: trimesh.Trimesh) -> str:
    return hashlib.sha256(np.round(mesh.vertices, 6).tobytes() + np.asarray(mesh.faces).tobytes()).hexdigest()


def _check_bodies(obj):
    """Every body closed and outward (trimesh), the whole winding-consistent with positive volume, and the bodies
    trimesh finds by connectivity are exactly the generator's parts."""
    mesh = obj.mesh
    assert mesh.is_winding_consistent and mesh.is_watertight and mesh.volume > 0
    parts = obj.assembly.part_meshes()
    for p in parts:
        assert p.is_watertight, p
        assert p.is_winding_consistent
        assert p.volume > 1e-9  # closed with positive volume: normals point outward
    bodies = mesh.split(only_watertight=False)
    assert len(bodies) == len(parts)
    assert all(b.is_watertight and b.volume > 0 for b in bodies)


def test_house_bodies_closed_and_outward(houses):
    for h in houses[::4]:
        _check_bodies(h)


def test_house_outward_normals_by_ray_parity(houses):
    # Independent of the volume sign: a point just outside a face along its normal is outside that body.
    for h in houses[:6]:
        for part in h.assembly.part_meshes():
            c = part.triangles_center + 1e-3 * part.face_normals
            inside = part.contains(c[:: max(1, len(c) // 40)])
            assert not inside.any()


def test_house_frame_and_fit(houses):
    for h in houses:
        lo, hi = h.mesh.bounds
        assert abs(lo[2]) < 1e-9  # base at z = 0
        np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)  # centred in x, y
        ext = hi - lo
        assert np.all(ext <= FIT + 1e-9)
        assert np.isclose(np.max(ext / FIT), 1.0)  # the largest ratio decides the uniform scale
        raw = np.asarray(h.spec.raw_size)
        np.testing.assert_allclose(ext, raw * h.scale, rtol=1e-9)


def test_house_raw_sizes_in_range(houses):
    for h in houses:
        x, y, z = h.spec.raw_size
        assert FOOTPRINT_RANGE[0] <= x <= FOOTPRINT_RANGE[1] and FOOTPRINT_RANGE[0] <= y <= FOOTPRINT_RANGE[1]
        assert HEIGHT_RANGE[0] <= z <= HEIGHT_RANGE[1]
    mesh, _ = make_house(11, fit=None)
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), houses[11].spec.raw_size, rtol=1e-9)


def test_house_deterministic_per_seed(houses):
    m1, a1 = make_house(7)
    m2, a2 = make_house(7)
    assert np.array_equal(m1.vertices, m2.vertices) and np.array_equal(m1.faces, m2.faces)
    assert np.array_equal(a1, a2)
    assert np.array_equal(m1.vertices, houses[7].mesh.vertices)


def test_house_diversity():
    # 1,500 consecutive houses-test seeds, all distinct geometries (what the README states).
    hashes = {_geometry_hash(build_house(s).mesh) for s in range(1_000_000, 1_001_500)}
    assert len(hashes) == 1500


def test_every_footprint_roof_and_detail_produced(houses):
    fps = {h.spec.footprint for h in houses}
    roofs = {r for h in houses for r in h.spec.roofs}
    details = {d for h in houses for d, n in h.spec.details.items() if n}
    assert fps == set(FOOTPRINTS)
    assert roofs == set(ROOFS)
    assert details == set(DETAILS)
    labels = {lab for h in houses for lab in h.assembly.labels}
    assert {"wing", "roof", "chimney", "dormer", "porch", "tower", "tower_cap", "balcony"} <= labels


def test_wing_count_and_heights_per_footprint(houses):
    expected = {"rectangle": 1, "L": 2, "T": 2, "U": 3, "courtyard": 4}
    for h in houses:
        assert len(h.spec.wings) == expected[h.spec.footprint]
        eaves = [w.eave for w in h.spec.wings]
        assert all(abs(e - eaves[0]) >= 0.29 for e in eaves[1:])  # heights differ per wing
        assert all(1 <= w.storeys <= 3 for w in h.spec.wings)


def _roof_kind_from_geometry(part: trimesh.Trimesh) -> str:
    """Classify a roof body by its top: the vertices at its highest z and where they lie over its footprint."""
    v = part.vertices
    lo, hi = v.min(0), v.max(0)
    top = v[v[:, 2] > hi[2] - 1e-6]
    if len(top) == 1:
        return "pyramid"
    if len(top) >= 4:
        t_lo, t_hi = top.min(0), top.max(0)
        assert np.allclose(t_lo[:2], lo[:2]) and np.allclose(t_hi[:2], hi[:2])
        return "flat"
    assert len(top) == 2
    ridge = top[1, :2] - top[0, :2]
    axis = int(np.argmax(np.abs(ridge)))
    full = np.isclose(abs(ridge[axis]), hi[axis] - lo[axis], atol=1e-6)
    across = top[0, 1 - axis]
    on_edge = np.isclose(across, lo[1 - axis], atol=1e-6) or np.isclose(across, hi[1 - axis], atol=1e-6)
    if not full:
        return "hip"
    return "shed" if on_edge else "gable"


def test_roof_geometry_matches_kind(houses):
    seen = set()
    for h in houses[:80]:
        parts = h.assembly.part_meshes()
        roofs = [p for p, lab in zip(parts, h.assembly.labels) if lab == "roof"]
        assert len(roofs) == len(h.spec.wings)
        for w, p in zip(h.spec.wings, roofs):
            got = _roof_kind_from_geometry(p)
            # a hip roof on a near-square wing closes into a single apex, i.e. a pyramid
            assert got == w.roof or (w.roof == "hip" and got == "pyramid"), (h.spec.seed, w.roof, got)
            seen.add(got)
    assert seen == set(ROOFS)


def test_albedo_walls_roofs_windows_doors(houses):
    n_door_houses = 0
    for h in houses[:60]:
        a, n = h.albedo, h.mesh.face_normals
        pal = h.spec.palette
        assert a.shape == (len(h.mesh.faces),) and a.dtype == np.float32
        assert np.all((a >= 0) & (a <= 1))
        vertical = np.abs(n[:, 2]) < 1e-6
        win = np.isclose(a, pal["window"])
        assert win.sum() >= 8 and np.all(vertical[win])  # a window pattern on the walls
        roof = np.isclose(a, pal["roof"])
        assert roof.any() and np.all(n[roof, 2] > 0.05)  # roof albedo only on upward faces (slopes, tops)
        assert abs(pal["wall"] - pal["roof"]) > 0.15 and abs(pal["wall"] - pal["window"]) > 0.4
        door = np.isclose(a, pal["door"])
        if door.any():
            n_door_houses += 1
            assert np.all(vertical[door])
            zmin = h.mesh.vertices[h.mesh.faces[door]][:, :, 2].min()
            assert zmin < 1e-9 or h.spec.details["balcony"]  # the entrance reaches the ground
    assert n_door_houses >= 50


def test_shapes_closed_kinds_and_fit():
    seeds = split_seeds("shapes-test")
    shapes = [build_shape(int(s)) for s in seeds]
    assert {s.kind for s in shapes} == set(SHAPES)
    for s in shapes:
        _check_bodies(s)
        lo, hi = s.mesh.bounds
        assert abs(lo[2]) < 1e-9 and np.allclose((lo[:2] + hi[:2]) / 2, 0, atol=1e-9)
        assert np.isclose(np.max((hi - lo) / FIT), 1.0)
    a = build_shape(int(seeds[3]))
    assert np.array_equal(a.mesh.vertices, shapes[3].mesh.vertices)


def test_splits_disjoint_and_named():
    assert list(SPLITS)[:4] == ["houses-train", "houses-test", "houses-val", "shapes-test"]
    assert [SPLITS[s].default_count for s in list(SPLITS)[:4]] == [512, 50, 20, 20]
    train, test, val = (set(split_seeds(s, 1_000_000).tolist()) for s in ("houses-train", "houses-test", "houses-val"))
    assert not train & test and not train & val and not test & val
    _, _, name, source = procedural_source("houses-test", 3)
    assert name == "houses-test/000003" and source == "procedural:houses-test:1000003"
    with pytest.raises(ValueError):
        split_seeds("houses-train", 1_000_001)
    with pytest.raises(KeyError):
        split_seeds("nope")
