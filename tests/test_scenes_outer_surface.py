"""The outer surface of meshes read from files: the Warp test against trimesh's ray casting over the same
directions, hidden bodies and rooms left out of the ground truth, the ground plane as an occluder."""

import numpy as np
import pytest
import trimesh

from gennbv_warp.scenes import load_scenes, sample_surface
from gennbv_warp.scenes.outer_surface import OUTER_OFFSET, OuterSurface, direction_stride, sphere_directions


def box(extents, centre):
    b = trimesh.creation.box(extents)
    b.apply_translation(centre)
    return b


def room_with_door():
    """A closed shell 6 x 4 x 3 m (walls 0.2 m thick, outward and inward faces) with a doorway 1 x 2 m cut through
    its +x wall, a crate inside: the inside faces near the door and the crate are seen from outside, those of the
    back corner behind the crate too (through the door), the floor under the crate is not."""
    parts = [box((6, 4, 0.2), (0, 0, 3.0)),  # roof
             box((0.2, 4, 3), (-3, 0, 1.5)),  # back wall
             box((6, 0.2, 3), (0, 2, 1.5)), box((6, 0.2, 3), (0, -2, 1.5)),  # side walls
             box((0.2, 1.5, 3), (3, 1.25, 1.5)), box((0.2, 1.5, 3), (3, -1.25, 1.5)),  # front wall beside the door
             box((0.2, 1.0, 1.0), (3, 0, 2.5)),  # lintel over the door
             box((1, 1, 1), (-1, 0, 0.5))]  # the crate
    return trimesh.util.concatenate(parts)


def reference_reaches_outside(mesh, points, face_index, directions, centre, radius, ground):
    """The same rule as ``kernels.visibility`` with trimesh's ray caster: one ray per (sample, direction)."""
    normals = mesh.face_normals[face_index]
    out = np.zeros(len(points), bool)
    origins, dirs, owner = [], [], []
    for k, d in enumerate(directions.astype(np.float64)):
        c = normals @ d
        ok = np.abs(c) >= 0.02
        o = points + normals * np.sign(c)[:, None] * OUTER_OFFSET
        if d[2] < 0:
            a = d[0] ** 2 + d[1] ** 2
            x, y = o[:, 0] - centre[0], o[:, 1] - centre[1]
            b = x * d[0] + y * d[1]
            exit_t = (-b + np.sqrt(np.maximum(b * b - a * (x * x + y * y - radius ** 2), 0))) / a if a > 1e-12 \
                else np.full(len(o), 1e30)
            ok &= (o[:, 2] - ground) / -d[2] >= exit_t
        origins.append(o[ok])
        dirs.append(np.broadcast_to(d, (ok.sum(), 3)))
        owner.append(np.nonzero(ok)[0])
    origins, dirs, owner = np.concatenate(origins), np.concatenate(dirs), np.concatenate(owner)
    hit = mesh.ray.intersects_any(origins, dirs)
    np.logical_or.at(out, owner[~hit], True)
    return out


def test_directions_cover_the_sphere_and_the_stride_visits_all():
    d = sphere_directions(128)
    assert np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-6)
    assert abs(d.mean(0)).max() < 0.02  # balanced
    s = direction_stride(128)
    assert sorted((np.arange(128) * s) % 128) == list(range(128))


def test_hidden_body_and_room_against_trimesh_rays():
    mesh = room_with_door()
    test = OuterSurface(mesh)
    pts, fi = sample_surface(mesh, 600, seed=3, return_index=True)
    got = test.reaches_outside(pts, fi)
    ref = reference_reaches_outside(mesh, pts.astype(np.float64), fi, test.directions, test.centre, test.radius,
                                    test.ground)
    assert (got != ref).mean() < 0.01  # float32 vs float64 rays that graze an edge may disagree
    assert 0.2 < got.mean() < 0.95  # both kinds are present
    # the outside of the roof is seen; the floor under the crate (its bottom face, at the ground) is not
    top = pts[:, 2] > 3.09
    assert got[top].all()
    crate_bottom = (np.abs(pts[:, 2]) < 1e-6) & (np.abs(pts[:, 0] + 1) < 0.5)
    assert not got[crate_bottom].any()


def test_inner_box_is_hidden_and_the_ground_blocks_a_low_plate():
    outer, inner = box((4, 4, 3), (0, 0, 1.5)), box((1, 1, 1), (0, 0, 1.5))
    mesh = trimesh.util.concatenate([outer, inner])
    pts, fi = sample_surface(mesh, 3000, seed=0, drop_base=True, return_index=True)
    seen = OuterSurface(mesh).reaches_outside(pts, fi)
    assert not seen[fi >= len(outer.faces)].any()
    assert seen[fi < len(outer.faces)].all()
    # a plate 10 m wide, 5 cm over the ground: its top is seen, the middle of its underside only sees the ground
    plate = box((10, 10, 0.02), (0, 0, 0.06))
    ground = box((0.1, 0.1, 0.05), (4.9, 4.9, 0.025))  # a foot, so that the ground is at z = 0
    mesh = trimesh.util.concatenate([plate, ground])
    pts = np.array([[0, 0, 0.07], [0, 0, 0.05]], np.float32)
    fi = np.array([mesh.ray.intersects_first([[0, 0, 1]], [[0, 0, -1]])[0],
                   mesh.ray.intersects_first([[0, 0, 0.01]], [[0, 0, 1]])[0]])
    assert list(OuterSurface(mesh).reaches_outside(pts, fi)) == [True, False]


def hidden_core_file(folder) -> tuple:
    """A closed 4 x 4 x 3 m shell with a 1.5 m cube hidden inside, written to ``folder / "hidden.ply"``: (path, the
    cube's share of the sampled surface; the shell's base is never sampled)."""
    shell, core = box((4, 4, 3), (0, 0, 1.5)), box((1.5, 1.5, 1.5), (0, 0, 1.2))
    trimesh.util.concatenate([shell, core]).export(folder / "hidden.ply")
    return folder / "hidden.ply", core.area / (core.area + shell.area - 16)


@pytest.mark.parametrize("outer", [True, False])
def test_file_ground_truth_leaves_out_a_hidden_body(tmp_path, monkeypatch, outer):
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))
    path, core_share = hidden_core_file(tmp_path)
    (sc,) = load_scenes(path, fit=None, up="z", num_samples=4000, progress=False, outer_surface=outer)
    p = sc.surface_points
    in_core = np.all(np.abs(p - np.array([0, 0, 1.2])) < 0.76, axis=1)
    if outer:
        assert not in_core.any()
        assert sc.meta["hidden_surface_share"] == pytest.approx(core_share, abs=0.03)
    else:
        assert in_core.mean() == pytest.approx(core_share, abs=0.03)
        assert "hidden_surface_share" not in sc.meta


def test_scenes_info_reports_the_hidden_share(tmp_path, monkeypatch, capsys):
    import json

    from gennbv_warp.scenes.__main__ import main

    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))
    path, core_share = hidden_core_file(tmp_path)
    assert main(["info", str(path), "--samples", "3000", "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["hidden_surface_share"] == pytest.approx(core_share, abs=0.04)
    assert main(["info", str(path), "--samples", "3000"]) == 0
    assert f"{100 * row['hidden_surface_share']:.0f}%" in capsys.readouterr().out.splitlines()[1]
    assert main(["info", "houses-test", "-n", "1", "--samples", "1500", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["hidden_surface_share"] is None  # procedural: no outer-surface test
