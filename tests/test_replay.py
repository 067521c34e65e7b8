"""A rerun recording of a short episode, read back through rerun's own reader, against trimesh's ray casting; an RGB
episode's images against the simulator's and its meshes' colours and textures against the scenes' own."""

import dataclasses
import math
import re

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


def test_a_recording_goes_into_new_folders_and_a_folder_is_refused(episode, tmp_path):
    """``path`` in folders that do not exist yet: they are created (as --json does); a folder, or a path under a
    file, is refused in one line naming it (rerun itself says only "Failed to create file")."""
    sim, scene = episode["sim"], episode["scene"]
    path = tmp_path / "new" / "deep" / "r.rrd"
    rec = ReplayRecorder(sim, [scene], path=str(path))
    rec.log_view(0)
    rec.close()
    del rec
    assert path.stat().st_size > 1000
    (tmp_path / "file").write_text("x")
    for bad, reason in ((tmp_path, "names a folder"), (f"{tmp_path}/later/", "names a folder"),
                        (tmp_path / "file" / "sub" / "r.rrd", f"{tmp_path / 'file'} is a file, not a folder")):
        with pytest.raises(ValueError, match=f"^{re.escape(str(bad))}: {re.escape(reason)}"):
            ReplayRecorder(sim, [scene], path=str(bad))
    assert not (tmp_path / "later").exists()


def test_an_env_given_twice_is_recorded_once(episode, tmp_path):
    """``--record_envs 2 0 2``: envs 2 and 0, in that order, each once (not two tabs and two logs of env 2)."""
    rec = ReplayRecorder(episode["sim"], [episode["scene"]], env_ids=[2, 0, 2], path=str(tmp_path / "r.rrd"))
    assert rec.env_ids == [2, 0]
    rec.close()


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
    assert not any(e.endswith("/camera/rgb") for e in by_entity)  # a grey simulator renders no RGB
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


def _blueprint_rows(chunks) -> dict:
    """{entity: {component: its last value}} of a blueprint's chunks."""
    rows = {}
    for c in chunks:
        rb = c.to_record_batch()
        columns = [n for n in rb.schema.names if ":" in n]  # components, not the row ids and log times
        rows.setdefault(c.entity_path, {}).update({n: rb.column(n).to_pylist()[-1] for n in columns})
    return rows


def _view_queries(rows, origin: str) -> set:
    """The first content query of each view whose origin is ``origin``."""
    return {rows[f"{p}/ViewContents"]["ViewContents:query"][0] for p, r in rows.items()
            if r.get("ViewBlueprint:space_origin") == [origin]}


def test_blueprint_views_and_hidden_free_voxels(episode):
    rows = _blueprint_rows(episode["blueprint"])
    views = {p: r for p, r in rows.items() if "ViewBlueprint:class_identifier" in r}
    kinds = sorted((r["ViewBlueprint:class_identifier"][0], r["ViewBlueprint:space_origin"][0]) for r in views.values())
    assert kinds == sorted(kind for n in (0, 2) for kind in (
        ("3D", "/"), ("2D", f"/env_{n}/camera"), ("2D", f"/env_{n}/camera"), ("TimeSeries", f"/curves/env_{n}")))
    scene = next(p for p, r in views.items() if r["ViewBlueprint:space_origin"] == ["/"]
                 and "env 2" in r["ViewBlueprint:display_name"][0])
    query = rows[f"{scene}/ViewContents"]["ViewContents:query"]
    for e in ("/env_2/mesh/**", "/env_2/camera/**", "- /env_2/camera/rgb", "/env_2/trajectory", "/env_2/occupancy/**"):
        assert e in query
    hidden = {p.split("/overrides")[1].removesuffix("/visualizers") for p, r in rows.items()
              if p.startswith(f"{scene}/ViewContents/overrides") and r.get("EntityBehavior:visible") == [False]}
    assert hidden == {"/env_2/occupancy/free", "/env_2/scan"}
    assert _view_queries(rows, "/env_2/camera") == {"$origin/gray", "$origin/depth"}
    assert rows["/time_panel"]["TimePanelBlueprint:timeline"] == ["view"]


def _colors(packed) -> np.ndarray:
    """[K, 3] RGB of rerun's packed 0xRRGGBBAA colours."""
    c = np.asarray(packed, np.uint32)[:, None] >> np.array([24, 16, 8], np.uint32)
    return (c & 255).astype(np.float64)


def test_grey_scene_mesh_keeps_its_albedo(episode):
    scene = episode["scene"]
    colors = _colors(_rows(episode["chunks"], "/env_2/mesh", "Mesh3D:vertex_colors")[None])
    expect = np.repeat(np.asarray(scene.face_albedo, np.float64) * 255, 3)
    assert len(colors) == 3 * len(scene.faces)
    assert np.abs(colors - expect[:, None]).max() <= 0.5


def _textured_scene(tmp_path):
    """A GLB of a textured box (uv from its x, y in the file) beside an untextured red box; the texture image."""
    from PIL import Image

    from gennbv_warp.scenes import load_scenes

    image = np.random.default_rng(5).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    box = trimesh.creation.box(extents=(4.0, 3.0, 2.0))
    box.apply_translation((0, 0, 1.0))
    box.visual = trimesh.visual.TextureVisuals(uv=np.c_[(box.vertices[:, 0] + 2) / 4, (box.vertices[:, 1] + 1.5) / 3],
                                               image=Image.fromarray(image))
    plain = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    plain.apply_translation((0.0, 3.0, 0.5))
    plain.visual.face_colors = [200, 30, 40, 255]
    trimesh.Scene([box, plain]).export(tmp_path / "textured.glb")
    (scene,) = load_scenes(tmp_path / "textured.glb", fit=None, cache=False, progress=False, num_samples=2000)
    assert scene.color.mode == "texture" and (scene.color.face_texture == -1).sum() == 12
    return scene, image


@pytest.fixture(scope="module")
def rgb_episode(tmp_path_factory):
    """Face-coloured, vertex-coloured and textured scenes in envs 0, 1, 2 (env 2 moved), all recorded by an RGB
    simulator for views 0, 1; the simulator's RGB image at each view."""
    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.scenes.scene import SurfaceColor
    from gennbv_warp.simulator import SimCfg, Simulator

    tmp = tmp_path_factory.mktemp("replay_rgb")
    rng = np.random.default_rng(11)
    mesh = _house_mesh()
    base = scene_from_trimesh(mesh, "house", num_samples=2000)
    f = len(mesh.faces)
    vc = rng.uniform(0, 1, (len(mesh.vertices), 3)).astype(np.float32)
    face = dataclasses.replace(base, color=SurfaceColor(rng.uniform(0, 1, (f, 3)).astype(np.float32)))
    vertex = dataclasses.replace(base, color=SurfaceColor(vc[mesh.faces].mean(1), corner_rgb=vc[mesh.faces]))
    textured, image = _textured_scene(tmp)
    scenes = [face, vertex, textured]
    sim = Simulator(scenes, 3, SimCfg(res=16, obs_res=16, color="rgb", store_hits=True))
    sim.reset(env_ids=[2], yaw=YAW, scale=SCALE, translation=SHIFT)
    path = tmp / "rgb.rrd"
    rec = ReplayRecorder(sim, scenes, env_ids=[0, 1, 2], path=str(path))
    seen = {}
    rec.log_view(0)
    seen[0] = sim.rgb.numpy().copy()
    sim.step(torch.tensor(POSES))
    rec.log_view(1)
    seen[1] = sim.rgb.numpy().copy()
    rec.close()
    del rec
    reader = rr.chunk.RrdReader(str(path))
    chunks = list(reader.stream(store=reader.recordings()[0]).collect().stream())
    blueprint = list(reader.stream(store=reader.blueprints()[0]).collect().stream())
    return dict(scenes=scenes, image=image, seen=seen, chunks=chunks, blueprint=blueprint)


def test_rgb_images_are_the_simulators_at_each_view(rgb_episode):
    chunks = rgb_episode["chunks"]
    for n in range(3):
        rgb = _rows(chunks, f"/env_{n}/camera/rgb", "Image:buffer")
        fmt = _rows(chunks, f"/env_{n}/camera/rgb", "Image:format")
        assert sorted(rgb) == [0, 1] == sorted(_rows(chunks, f"/env_{n}/camera/gray", "Image:buffer"))  # grey too
        for v, ref in rgb_episode["seen"].items():
            image = np.asarray(rgb[v][0], np.uint8).reshape(fmt[v][0]["height"], fmt[v][0]["width"], 3)
            np.testing.assert_array_equal(image, (np.clip(ref[n], 0, 1) * 255).astype(np.uint8).transpose(1, 2, 0))
            assert (image.max(2) > 0).mean() > 0.03 and np.ptp(image.astype(int), axis=2).max() > 20  # in colour
    rows = _blueprint_rows(rgb_episode["blueprint"])
    for n in range(3):
        assert _view_queries(rows, f"/env_{n}/camera") == {"$origin/rgb", "$origin/depth"}
        scene = next(p for p, r in rows.items() if r.get("ViewBlueprint:display_name") == [f"env {n}: scene"])
        assert f"- /env_{n}/camera/gray" in rows[f"{scene}/ViewContents"]["ViewContents:query"]  # the frustum: RGB


def test_mesh_colours_are_the_scenes_face_and_vertex_colours(rgb_episode):
    face, vertex, textured = rgb_episode["scenes"]
    chunks = rgb_episode["chunks"]
    for n, expect in ((0, np.repeat(face.color.face_rgb, 3, axis=0)), (1, vertex.color.corner_rgb.reshape(-1, 3)),
                      (2, np.repeat(textured.color.face_rgb[textured.color.face_texture < 0], 3, axis=0))):
        colors = _colors(_rows(chunks, f"/env_{n}/mesh", "Mesh3D:vertex_colors")[None])
        assert colors.shape == expect.shape, n
        assert np.abs(colors - expect * 255).max() <= 0.5, n
    positions = np.asarray(_rows(chunks, "/env_0/mesh", "Mesh3D:vertex_positions")[None])  # env 0 is not moved
    np.testing.assert_allclose(positions, face.vertices[face.faces].reshape(-1, 3), atol=1e-6)
    np.testing.assert_allclose(colors, [[200, 30, 40]] * 36, atol=0.5)  # the red box of the GLB


def _bilinear_top_left(image: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Bilinear texel lookup in rerun's texture coordinates (origin at the top-left texel corner), repeat wrap."""
    h, w = image.shape[:2]
    x, y = st[:, 0] * w - 0.5, st[:, 1] * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    im = image.astype(np.float64) / 255
    top = im[y0 % h, x0 % w] * (1 - fx) + im[y0 % h, (x0 + 1) % w] * fx
    bottom = im[(y0 + 1) % h, x0 % w] * (1 - fx) + im[(y0 + 1) % h, (x0 + 1) % w] * fx
    return top * (1 - fy) + bottom * fy


def test_textured_mesh_shows_the_files_texels(rgb_episode):
    # at the centres of the faces at file z = 0 and 2, rerun's lookup of the logged texture at the logged texcoords
    # equals the file's texel there: its uv from the centre's file position, looked up with v = 1 at the top row
    from test_rgb import bilinear

    textured, image, chunks = rgb_episode["scenes"][2], rgb_episode["image"], rgb_episode["chunks"]
    entity = "/env_2/mesh/texture_0"
    buffer = _rows(chunks, entity, "Mesh3D:albedo_texture_buffer")[None]
    fmt = _rows(chunks, entity, "Mesh3D:albedo_texture_format")[None]
    texture = np.asarray(buffer[0], np.uint8).reshape(fmt[0]["height"], fmt[0]["width"], 3)
    corners = np.asarray(_rows(chunks, entity, "Mesh3D:vertex_positions")[None], np.float64).reshape(-1, 3, 3)
    st = np.asarray(_rows(chunks, entity, "Mesh3D:vertex_texcoords")[None], np.float64).reshape(-1, 3, 2)
    factor = _colors(_rows(chunks, entity, "Mesh3D:vertex_colors")[None]).reshape(-1, 3, 3)[:, 0] / 255
    material = textured.color.face_rgb[textured.color.face_texture == 0]  # the colour factor, 0.4 from trimesh
    assert len(corners) == 12 and np.abs(factor - material).max() <= 0.5 / 255
    c, s = math.cos(YAW), math.sin(YAW)
    in_scene = (corners - SHIFT) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) / SCALE  # undo env 2's placement
    fs = textured.meta["file_to_scene"]
    in_file = (in_scene - fs["shift"]) @ np.asarray(fs["rotation"]) / fs["scale"]
    flat = np.ptp(in_file[..., 2], axis=1) < 1e-4  # the faces at file z = 0 or 2: uv varies over them
    assert flat.sum() == 4
    centre = in_file[flat].mean(1)
    expect = bilinear(image, np.c_[(centre[:, 0] + 2) / 4, (centre[:, 1] + 1.5) / 3]) * material[flat]
    shown = _bilinear_top_left(texture, st[flat].mean(1)) * factor[flat]
    np.testing.assert_allclose(shown, expect, atol=2e-3)
    assert np.ptp(expect, axis=0).max() > 0.05  # the centres show different texels


def test_serve_binds_localhost_only(tmp_path):
    cmd = serve_command(str(tmp_path / "episode.rrd"), 9090, 9876)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and "--serve-web" in cmd
    assert viewer_url(9090, 9876) == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    with pytest.raises(ValueError, match="no recording at"):
        serve_web(str(tmp_path / "missing.rrd"))


# A stand-in for ``python -m rerun``: a wrapper that starts the "server" as its own child (as rerun_cli starts the
# rerun binary) and writes that child's pid; the server ignores SIGINT, so only the group's SIGKILL stops it.
_FAKE_RERUN = """
import signal, subprocess, sys
server = subprocess.Popen([sys.executable, "-c", "import signal, sys, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                           "open(sys.argv[1], 'w').write('ready'); time.sleep(120)", sys.argv[1]])
open(sys.argv[1] + ".pid", "w").write(str(server.pid))
try:
    sys.exit(server.wait())
except KeyboardInterrupt:
    sys.exit(130)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_a_signal_to_the_serving_process_alone_stops_rerun_and_the_server_it_started(tmp_path, sig):
    """play.py --serve got a signal sent to its pid only (not its process group): the server that ``python -m rerun``
    had started was left running, holding the ports. ``run_server`` stops the whole group however it is ended."""
    import os
    import signal
    import subprocess
    import sys
    import time

    fake, ready = tmp_path / "fake_rerun.py", tmp_path / "ready"
    fake.write_text(_FAKE_RERUN)
    code = (f"import sys; from gennbv_warp.replay.serve import run_server; "
            f"sys.exit(run_server([sys.executable, {str(fake)!r}, {str(ready)!r}], grace=0.5))")
    serving = subprocess.Popen([sys.executable, "-c", code], cwd=os.path.dirname(os.path.dirname(__file__)))
    try:
        deadline = time.monotonic() + 60
        while not (ready.exists() and ready.with_suffix(".pid").exists()) and time.monotonic() < deadline:
            assert serving.poll() is None, "the serving process ended early"
            time.sleep(0.05)
        server = int(ready.with_suffix(".pid").read_text())
        assert _alive(server)
        os.kill(serving.pid, getattr(signal, sig))
        assert serving.wait(timeout=30) == (130 if sig == "SIGINT" else 128 + getattr(signal, sig))
        deadline = time.monotonic() + 10
        while _alive(server) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(server), f"the server {server} outlived the process serving it"
    finally:
        if serving.poll() is None:
            serving.kill()
        pids = ready.with_suffix(".pid")
        if pids.exists() and _alive(int(pids.read_text())):
            os.kill(int(pids.read_text()), signal.SIGKILL)  # an orphan of a failed run: not left behind
