"""A rerun recording of a short episode, read back through rerun's own reader, against trimesh's ray casting."""

import math

import numpy as np
import pytest
import rerun as rr
import torch
import trimesh

from gennbv_warp.replay import ReplayRecorder, camera_axes
from gennbv_warp.replay.serve import serve_command, serve_web, viewer_url

POSES = [[8.0, 0.0, 4.0, -0.3, np.pi], [0.0, 8.0, 4.0, -0.3, -np.pi / 2], [-8.0, 1.0, 4.0, -0.25, 0.0]]
YAW, SCALE, SHIFT = 0.4, 0.95, (0.5, -0.3, 0.0)  # env 2's scene transform


def test_camera_axes_rdf():
    # looking straight down with yaw 0: forward -z, right = (sin 0, -cos 0, 0) = -y
    axes = camera_axes(np.array([0, 0, 9, -np.pi / 2, 0.0]))
    np.testing.assert_allclose(axes[:, 2], [0, 0, -1], atol=1e-7)
    np.testing.assert_allclose(axes[:, 0], [0, -1, 0], atol=1e-7)
    np.testing.assert_allclose(axes.T @ axes, np.eye(3), atol=1e-7)
    assert np.linalg.det(axes) == pytest.approx(1.0)  # a rotation


def _house_mesh() -> trimesh.Trimesh:
    body = trimesh.creation.box(extents=(6, 6, 5))
    body.apply_translation((0, 0, 2.5))
    tower = trimesh.creation.box(extents=(2, 2, 2))
    tower.apply_translation((1.5, 1.5, 6.0))
    return trimesh.util.concatenate([body, tower])


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    """Three envs, envs 0 and 2 recorded for views 0..2; the simulator's depth, grey image and free cells of env 2
    at every view, and the rrd's chunks."""
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.simulator import SimCfg, Simulator

    mesh = _house_mesh()
    scene = scene_from_trimesh(mesh, "house", num_samples=2000)
    sim = Simulator([scene], 3, SimCfg(res=16, obs_res=16, reject_colliding=True, store_hits=True))
    sim.reset(env_ids=[2], yaw=YAW, scale=SCALE, translation=SHIFT)
    path = tmp_path_factory.mktemp("replay") / "episode.rrd"
    rec = ReplayRecorder(sim, [scene], env_ids=[0, 2], path=str(path))
    seen = {}

    def log(v):
        rec.log_view(v)
        d = sim.depth[2].clone()
        seen[v] = (torch.where(d < sim.cfg.far, d, torch.zeros_like(d)).numpy(), sim.gray[2].numpy().copy(),
                   int((sim.voxel_class[2] == 1).sum()))

    log(0)
    poses = torch.tensor(POSES)
    for v in range(1, 3):
        sim.step(poses)
        log(v)
        poses[:, 2] += 1.0
    rec.close()
    del rec
    reader = rr.chunk.RrdReader(str(path))
    chunks = list(reader.stream(store=reader.recordings()[0]).collect().stream())
    blueprint = list(reader.stream(store=reader.blueprints()[0]).collect().stream())
    return dict(sim=sim, scene=scene, mesh=mesh, seen=seen, chunks=chunks, blueprint=blueprint)


def _rows(chunks, entity: str, column: str) -> dict:
    """{view (or None if static): value} of ``column`` (e.g. "DepthImage:buffer") logged at ``entity``."""
    out = {}
    for c in chunks:
        if c.entity_path != entity:
            continue
        rb = c.to_record_batch()
        if column not in rb.schema.names:
            continue
        views = rb.column("view").to_pylist() if "view" in rb.schema.names else [None] * rb.num_rows
        out.update(zip(views, rb.column(column).to_pylist()))
    return out


def _image(buffer, fmt, dtype) -> np.ndarray:
    return np.asarray(buffer[0], np.uint8).view(dtype).reshape(fmt[0]["height"], fmt[0]["width"])


def test_rrd_has_entities_and_view_timeline(episode):
    chunks, sim = episode["chunks"], episode["sim"]
    by_entity: dict[str, set] = {}
    for c in chunks:
        by_entity.setdefault(c.entity_path, set()).update(c.timeline_names)
    for n in (0, 2):
        root = f"/env_{n}"
        assert f"{root}/mesh" in by_entity  # static
        for e in ("camera", "camera/depth", "camera/gray", "trajectory", "occupancy/occupied", "occupancy/free",
                  "scan"):
            assert "view" in by_entity.get(f"{root}/{e}", set()), (e, sorted(by_entity))
        assert "view" in by_entity[f"/curves/{root.strip('/')}/coverage"]
    assert not any(e.startswith("/env_1") for e in by_entity)  # only the envs asked for
    for name, ref in (("coverage", sim.occupancy_coverage), ("scanned_coverage", sim.scanned_coverage)):
        values = _rows(chunks, f"/curves/env_2/{name}", "Scalars:scalars")
        assert sorted(values) == [0, 1, 2] and values[2][0] == pytest.approx(float(ref[2]), abs=1e-6), name


def test_free_voxels_on_their_own_path(episode):
    # the free cells at every view, on /env_2/occupancy/free only, as many as the simulator's free cells
    free = _rows(episode["chunks"], "/env_2/occupancy/free", "Boxes3D:centers")
    occupied = _rows(episode["chunks"], "/env_2/occupancy/occupied", "Boxes3D:centers")
    assert sorted(free) == [0, 1, 2]
    for v, (_, _, n_free) in episode["seen"].items():
        assert len(free[v]) == n_free > 0
        assert not {tuple(c) for c in free[v]} & {tuple(c) for c in occupied[v]}


def test_images_are_the_simulators_at_each_view(episode):
    depth = _rows(episode["chunks"], "/env_2/camera/depth", "DepthImage:buffer")
    depth_fmt = _rows(episode["chunks"], "/env_2/camera/depth", "DepthImage:format")
    gray = _rows(episode["chunks"], "/env_2/camera/gray", "Image:buffer")
    gray_fmt = _rows(episode["chunks"], "/env_2/camera/gray", "Image:format")
    for v, (ref_depth, ref_gray, _) in episode["seen"].items():
        d = _image(depth[v], depth_fmt[v], np.float32)
        g = _image(gray[v], gray_fmt[v], np.uint8)
        np.testing.assert_array_equal(d, ref_depth)  # env 2's, at this view, misses 0
        np.testing.assert_array_equal(g, (np.clip(ref_gray, 0, 1) * 255).astype(np.uint8))
        assert (d > 0).mean() > 0.15 and (g[d > 0] > 0).mean() > 0.9  # the house is in view, and lit


def _reference_depth(mesh, translation, mat3x3, image_from_camera, res) -> np.ndarray:
    """trimesh's ray casting of the recorded camera (pose and pinhole), depth along its optical axis, 0 on a miss."""
    k = np.asarray(image_from_camera, np.float64).reshape(3, 3).T  # rerun stores it column-major
    r = np.asarray(mat3x3, np.float64).reshape(3, 3).T
    v, u = np.meshgrid(np.arange(res) + 0.5, np.arange(res) + 0.5, indexing="ij")
    cam = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    dirs = cam @ r.T
    origins = np.broadcast_to(np.asarray(translation, np.float64), dirs.shape)
    loc, ray, _ = mesh.ray.intersects_location(origins, dirs / np.linalg.norm(dirs, axis=1, keepdims=True),
                                               multiple_hits=False)
    depth = np.zeros(len(dirs))
    depth[ray] = (np.asarray(loc).reshape(-1, 3) - origins[ray]) @ r[:, 2]
    return depth.reshape(res, res)


def test_recorded_camera_sees_what_its_images_show(episode):
    # the recorded depth equals trimesh's ray cast from the recorded camera: pose, intrinsics and image agree
    chunks, sim = episode["chunks"], episode["sim"]
    mesh = episode["mesh"].copy()
    mesh.apply_scale(SCALE)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(YAW, [0, 0, 1]))
    mesh.apply_translation(SHIFT)
    pinhole = _rows(chunks, "/env_2/camera", "Pinhole:image_from_camera")[None][0]
    resolution = _rows(chunks, "/env_2/camera", "Pinhole:resolution")[None][0]
    assert resolution == [16.0, 16.0]
    focal = 8.0 / math.tan(math.radians(sim.cfg.fov_deg) / 2)
    np.testing.assert_allclose(np.asarray(pinhole)[[0, 4, 6, 7]], [focal, focal, 8.0, 8.0], rtol=1e-6)
    translations = _rows(chunks, "/env_2/camera", "Transform3D:translation")
    rotations = _rows(chunks, "/env_2/camera", "Transform3D:mat3x3")
    for v, (depth, _, _) in episode["seen"].items():
        ref = _reference_depth(mesh, translations[v][0], rotations[v][0], pinhole, 16)
        both = (ref > 0) & (depth > 0)
        assert ((ref > 0) == (depth > 0)).mean() >= 0.97, v
        assert both.sum() > 40 and np.abs(ref[both] - depth[both]).max() < 0.02, v


def test_blueprint_views_and_hidden_free_voxels(episode):
    rows = {}
    for c in episode["blueprint"]:
        rb = c.to_record_batch()
        columns = [n for n in rb.schema.names if ":" in n]  # components, not the row ids and log times
        rows.setdefault(c.entity_path, {}).update({n: rb.column(n).to_pylist()[-1] for n in columns})
    views = {p: r for p, r in rows.items() if "ViewBlueprint:class_identifier" in r}
    kinds = sorted((r["ViewBlueprint:class_identifier"][0], r["ViewBlueprint:space_origin"][0]) for r in views.values())
    assert kinds == sorted(kind for n in (0, 2) for kind in (
        ("3D", "/"), ("2D", f"/env_{n}/camera"), ("2D", f"/env_{n}/camera"), ("TimeSeries", f"/curves/env_{n}")))
    scene = next(p for p, r in views.items() if r["ViewBlueprint:space_origin"] == ["/"]
                 and "env 2" in r["ViewBlueprint:display_name"][0])
    query = rows[f"{scene}/ViewContents"]["ViewContents:query"]
    for e in ("mesh", "camera/**", "trajectory", "occupancy/**"):
        assert f"/env_2/{e}" in query
    hidden = {p.split("/overrides")[1].removesuffix("/visualizers") for p, r in rows.items()
              if p.startswith(f"{scene}/ViewContents/overrides") and r.get("EntityBehavior:visible") == [False]}
    assert hidden == {"/env_2/occupancy/free", "/env_2/scan"}
    images = {rows[f"{p}/ViewContents"]["ViewContents:query"][0] for p, r in views.items()
              if r["ViewBlueprint:space_origin"] == ["/env_2/camera"]}
    assert images == {"$origin/gray", "$origin/depth"}
    assert rows["/time_panel"]["TimePanelBlueprint:timeline"] == ["view"]


def test_serve_binds_localhost_only(tmp_path):
    cmd = serve_command(str(tmp_path / "episode.rrd"), 9090, 9876)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and "--serve-web" in cmd
    assert viewer_url(9090, 9876) == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    with pytest.raises(ValueError, match="no recording at"):
        serve_web(str(tmp_path / "missing.rrd"))
