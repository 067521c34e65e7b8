"""What the mission's outputs tell a viewer and a vehicle: the recording's camera back-projects its depth onto the
building, the .plan sets each view's gimbal pitch before the view's hold and the speed after the take-off; and
``play.py --serve`` on a taken port is one line and exit code 2."""

import contextlib
import json
import math
import os
import socket
import sys

import numpy as np
import pytest
import rerun as rr
import trimesh

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from tests.test_mission import HOLD, SPEED, building, read_views, run  # noqa: E402, F401

pytestmark = pytest.mark.usefixtures("shared_scene_cache")

VIEWS = 8  # distinct views (at 4, uniform_hemisphere repeats its last)
TAKEOFF, WAYPOINT, RTL, CHANGE_SPEED, GIMBAL = 22, 16, 20, 178, 1000


@pytest.fixture(scope="module")
def out(building, tmp_path_factory, shared_cache_path):  # noqa: F811
    d = tmp_path_factory.mktemp("out")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GENNBV_CACHE", str(shared_cache_path))
        assert run(building, d, "--policy", "uniform_hemisphere", "--views", str(VIEWS), "--rrd", str(d / "m.rrd")) == 0
    return d


def _rows(chunks, entity: str, column: str) -> dict:
    """{view (None if static): value} of ``column`` logged at ``entity``."""
    rows = {}
    for c in chunks:
        rb = c.to_record_batch()
        if c.entity_path == entity and column in rb.schema.names:
            views = rb.column("view").to_pylist() if "view" in rb.schema.names else [None] * rb.num_rows
            rows.update(zip(views, rb.column(column).to_pylist()))
    return rows


def test_recorded_camera_puts_its_depth_on_the_building(out):
    chunks = list(rr.chunk.RrdReader(str(out / "m.rrd")).stream().collect().stream())
    mesh = _rows(chunks, "/mission/mesh", "Mesh3D:vertex_positions")[None]
    faces = _rows(chunks, "/mission/mesh", "Mesh3D:triangle_indices")[None]
    building_enu = trimesh.Trimesh(np.asarray(mesh, np.float64), np.asarray(faces), process=False)
    pinholes = _rows(chunks, "/mission/camera", "Pinhole:image_from_camera")
    resolutions = _rows(chunks, "/mission/camera", "Pinhole:resolution")
    translations = _rows(chunks, "/mission/camera", "Transform3D:translation")
    rotations = _rows(chunks, "/mission/camera", "Transform3D:mat3x3")
    depths = _rows(chunks, "/mission/camera/depth", "DepthImage:buffer")
    formats = _rows(chunks, "/mission/camera/depth", "DepthImage:format")
    assert sorted(depths) == list(range(VIEWS + 1))  # the top-down view and the policy's
    for v in depths:
        h, w = formats[v][0]["height"], formats[v][0]["width"]
        depth = np.asarray(depths[v][0], np.uint8).view(np.float32).reshape(h, w).astype(np.float64)
        assert resolutions[v][0] == [w, h]  # the image's pixels, not rerun's 1 x 1 default
        k = np.asarray(pinholes[v][0], np.float64).reshape(3, 3).T  # column-major
        focal = 0.5 * w / math.tan(math.radians(45.0))  # the simulator's 90-degree camera
        np.testing.assert_allclose(k[[0, 1, 0, 1], [0, 1, 2, 2]], [focal, focal, w / 2, h / 2], rtol=1e-6)
        # each hit pixel back-projected through the recorded camera lands on the recorded building
        r = np.asarray(rotations[v][0], np.float64).reshape(3, 3).T
        row, col = np.nonzero(depth > 0)
        assert len(row) > 0.05 * h * w, v
        cam = np.stack([(col + 0.5 - k[0, 2]) / k[0, 0], (row + 0.5 - k[1, 2]) / k[1, 1], np.ones(len(row))], -1)
        points = (cam * depth[row, col, None]) @ r.T + np.asarray(translations[v][0], np.float64)
        _, off, _ = trimesh.proximity.closest_point(building_enu, points)
        assert np.quantile(off, 0.95) < 0.25, (v, np.quantile(off, [0.5, 0.95]))


def _pitch_held_at_each_view(items) -> list:
    """The gimbal pitch at each hold, as PX4 and ArduPilot fly the items: a DO_* item runs when the mission moves
    past the navigation item before it, so a hold sees the DO items listed before its own waypoint."""
    pitch, held = None, []
    for it in items:
        if it["command"] == GIMBAL:
            pitch = it["params"][0]
        elif it["command"] == WAYPOINT and it["params"][0] > 0:
            held.append(pitch)
    return held


def test_each_view_holds_at_its_own_pitch(out):
    rows, _ = read_views(out)
    items = json.loads((out / "mission.plan").read_text())["mission"]["items"]
    assert _pitch_held_at_each_view(items) == pytest.approx([r["pitch"] for r in rows])
    cmds = [it["command"] for it in items]
    # each view's pitch right after the navigation item before its leg: the take-off, then the previous view
    assert cmds == [TAKEOFF, CHANGE_SPEED, GIMBAL, WAYPOINT, WAYPOINT] + [GIMBAL, WAYPOINT] * (len(rows) - 1) + [
        WAYPOINT, RTL]


def test_pitch_before_the_arc_points_of_a_move(tmp_path):
    from gennbv_warp.mission.plan import qgc_plan, write_plan

    views, pitches = np.array([[47.0, 8.0], [47.0001, 8.0], [47.0002, 8.0]]), np.array([-10.0, -30.0, -60.0])
    via = np.full((3, 2, 3), [47.00005, 8.0001, 12.0])
    plan = qgc_plan(np.array([47.0, 8.0, 400.0]), (20.0, views[0], views[-1]), views, np.full(3, 10.0),
                    np.array([0.0, 90.0, 180.0]), pitches, SPEED, HOLD, via)
    items = json.loads(write_plan(plan, tmp_path / "m.plan").read_text())["mission"]["items"]
    assert _pitch_held_at_each_view(items) == pytest.approx(pitches)
    cmds = [it["command"] for it in items]
    assert cmds[4:-2] == [WAYPOINT] + [GIMBAL, WAYPOINT, WAYPOINT, WAYPOINT] * 2  # the gimbal, then the arc


def test_speed_is_set_on_the_vehicle(out):
    items = json.loads((out / "mission.plan").read_text())["mission"]["items"]
    assert [it["command"] for it in items[:2]] == [TAKEOFF, CHANGE_SPEED]  # before the first leg
    # MAV_CMD_DO_CHANGE_SPEED: ground speed (1), m/s, throttle unchanged (-1); in the mission frame
    assert items[1]["params"][:3] == [1, SPEED, -1] and items[1]["frame"] == 2
    assert [it["command"] for it in items].count(CHANGE_SPEED) == 1


@contextlib.contextmanager
def _taken(port: int):
    """``port`` on 127.0.0.1 held by a plain listening socket (or already taken by something else)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        with contextlib.suppress(OSError):
            s.bind(("127.0.0.1", port))
            s.listen()
        yield


@pytest.mark.parametrize("port", [9090, 9876])  # rerun's web viewer and gRPC server
def test_serve_names_a_taken_port(tmp_path, port):
    from gennbv_warp.replay.serve import ServeError, serve_web

    path = tmp_path / "r.rrd"
    rec = rr.RecordingStream("t")
    rec.save(str(path))
    rec.log("p", rr.Points3D([[0.0, 0.0, 0.0]]))
    rec.flush()
    rec.disconnect()
    with _taken(port), pytest.raises(ServeError, match=f"port {port} .* is taken"):
        serve_web(str(path))


def test_play_serve_on_a_taken_port_is_one_line_and_exit_2(tmp_path, capsys):
    import play
    from gennbv_warp.cli import run_cli

    box = trimesh.creation.box(extents=(6, 6, 5))
    box.apply_translation((0, 0, 2.5))
    box.export(tmp_path / "block.obj")
    argv = ["--policy", "random", "--scenes", str(tmp_path), "--views", "1", "--res", "8", "--serve", "--no_progress"]
    with _taken(9090):
        assert run_cli(play.main, "play.py", argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("play.py: error: --serve: port 9090 ") and "--rrd" in err[0], err
