"""``python -m gennbv_warp.mission`` as a user runs it: a real-size building (a GLB made here, 40 m across, y-up, in
centimetres, off the file's origin), a full run to OUT/, every file read back and checked against the mesh, the
.plan against QGroundControl's documented plan format and through MAVSDK's own importer."""

import csv
import json
import math
import os
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch
import trimesh

from gennbv_warp.mission import frames, order
from gennbv_warp.mission.__main__ import main

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from tests.test_reliability import shipped_with  # noqa: E402

ORIGIN = (47.3977, 8.5456, 488.0)
OFFSET = np.array([100.0, 50.0, 0.0])  # the building's place in the file, metres
STANDOFF = 3.0
SPEED, HOLD = 4.0, 1.5
VIEWS = 12
KML = "{http://www.opengis.net/kml/2.2}"


def building_parts() -> list[trimesh.Trimesh]:
    """The building in z-up metres at its place in the file: a 40 x 16 x 10 m block, a wing and a 16 m tower."""
    boxes = [((40, 16, 10), (0, 0, 5)), ((12, 14, 7), (-14, 15, 3.5)), ((6, 6, 16), (14, 0, 8))]
    return [trimesh.creation.box(e, trimesh.transformations.translation_matrix(np.add(c, OFFSET))) for e, c in boxes]


def file_to_zup_m(p: np.ndarray) -> np.ndarray:
    """Hand-written: this test's file is y-up and in cm, so (x, y, z) -> (x, -z, y) / 100."""
    return np.column_stack([p[:, 0], -p[:, 2], p[:, 1]]) / 100.0


@pytest.fixture(scope="module")
def building(tmp_path_factory) -> str:
    m = trimesh.util.concatenate(building_parts())
    v = m.vertices * 100.0
    path = tmp_path_factory.mktemp("site") / "building.glb"
    trimesh.Trimesh(np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]), m.faces, process=False).export(path)
    return str(path)


pytestmark = pytest.mark.usefixtures("shared_scene_cache")


def run(building, out, *extra) -> int:
    return main([building, "--units", "cm", "--geo_origin", ",".join(map(str, ORIGIN)), "--out", str(out),
                 "--min_standoff", str(STANDOFF), "--speed", str(SPEED), "--hold_s", str(HOLD), "--no_progress",
                 *extra])


@pytest.fixture(scope="module")
def out(building, tmp_path_factory, shared_cache_path):
    d = tmp_path_factory.mktemp("out")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GENNBV_CACHE", str(shared_cache_path))
        assert run(building, d, "--policy", "uniform_hemisphere", "--views", str(VIEWS), "--rrd", str(d / "m.rrd")) == 0
    return d


def read_views(out) -> tuple[list[dict], dict]:
    with (out / "views.csv").open() as fh:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    return rows, json.loads((out / "views.json").read_text())


def forward(yaw_deg, pitch_deg) -> np.ndarray:
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    return np.stack([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), np.sin(p)], -1)


def test_every_file_is_written(out):
    for name in ("views.csv", "views.json", "contact_sheet.png", "mission.plan", "mission.kml", "m.rrd"):
        assert (out / name).stat().st_size > 0, name
    from PIL import Image

    w, h = Image.open(out / "contact_sheet.png").size
    assert w > 200 and h > 200


def test_views_in_the_file_frame_stand_off_the_building(out):
    rows, meta = read_views(out)
    assert len(rows) == VIEWS + 1 and meta["views"] == VIEWS + 1  # the first top-down view, then the policy's
    assert meta["frame"]["up"] == "y" and meta["frame"]["meters_per_unit"] == 0.01
    p = file_to_zup_m(np.array([[r["x"], r["y"], r["z"]] for r in rows]))
    mesh = trimesh.util.concatenate(building_parts())
    dist = np.abs(trimesh.proximity.signed_distance(mesh, p))
    assert dist.min() >= STANDOFF  # every view at the standoff ...
    assert not np.any([part.contains(p) for part in building_parts()])  # ... and outside every part
    np.testing.assert_allclose([r["clearance_m"] for r in rows], dist, atol=0.01)
    assert p[:, 2].max() < 40 and np.ptp(p[:, 0]) > 30  # real size: around a 40 m building, not a 15 m box
    assert p[:, 2].min() >= STANDOFF  # above the ground by the standoff too
    # east, north, up: the z-up metres (heading 0: x east, y north)
    np.testing.assert_allclose([[r["east"], r["north"], r["up"]] for r in rows], p, atol=1e-6)


def test_view_directions_look_at_the_building(out):
    rows, _ = read_views(out)
    p = file_to_zup_m(np.array([[r["x"], r["y"], r["z"]] for r in rows]))
    f = forward([r["yaw"] for r in rows], [r["pitch"] for r in rows])
    mesh = trimesh.util.concatenate(building_parts())
    assert mesh.ray.intersects_any(p, f).all()  # the hemisphere views head at the building's centre
    centre = (mesh.bounds[0] + mesh.bounds[1]) / 2
    to_c = centre[:2] - p[:, :2]
    horiz = np.linalg.norm(to_c, axis=1) > 1.0
    cosang = np.sum(f[horiz, :2] * to_c[horiz], 1) / np.linalg.norm(f[horiz, :2], axis=1) / np.linalg.norm(
        to_c[horiz], axis=1)
    assert cosang.min() > 0.99
    # compass heading: clockwise from north, of the same direction
    heading = np.degrees(np.arctan2(f[:, 0], f[:, 1])) % 360
    diff = (np.array([r["heading"] for r in rows]) - heading + 180) % 360 - 180
    np.testing.assert_allclose(diff[np.abs(f[:, 2]) < 0.999], 0, atol=1e-3)


def test_safety_and_cost_against_a_dense_reference(out):
    rows, meta = read_views(out)
    views = np.array([[r["east"], r["north"], r["up"]] for r in rows])
    launch = np.array(meta["launch_enu"])
    top = trimesh.util.concatenate(building_parts()).bounds[1, 2]
    transit = max(top + STANDOFF, views[:, 2].max())
    assert meta["transit_height_m"] == pytest.approx(transit - launch[2])
    low, up = launch + [0, 0, STANDOFF], [*launch[:2], transit]
    path = np.concatenate([[low, up, [*views[0, :2], transit]], views, [[*views[-1, :2], transit], up, low]])
    pts = np.concatenate([a + np.linspace(0, 1, 400)[:, None] * (b - a) for a, b in zip(path[:-1], path[1:])])
    ref = np.abs(trimesh.proximity.signed_distance(trimesh.util.concatenate(building_parts()), pts)).min()
    assert ref >= STANDOFF
    step = meta["clearance_step_m"]
    assert ref - 0.01 <= meta["min_clearance_m"] <= ref + step / 2 + 0.01
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert meta["path_length_m"] == pytest.approx(length, rel=1e-6)
    assert meta["flight_time_s"] == pytest.approx(length / SPEED + HOLD * len(rows), rel=1e-6)
    assert meta["refused"] is None


def test_baseline_order_is_shortened_and_said(out):
    rows, meta = read_views(out)
    assert meta["order"] == "shortest" and meta["rejected_in_flight_order"] == 0
    idx = np.array([r["policy_index"] for r in rows], int)
    assert sorted(idx) == list(range(len(rows)))  # a permutation of the policy's views
    views = np.array([[r["east"], r["north"], r["up"]] for r in rows])
    launch = np.array(meta["launch_enu"])

    transit = launch[2] + meta["transit_height_m"]

    def length(v):  # up, over, down at each end
        home = np.linalg.norm(v[[0, -1], :2] - launch[:2], axis=1).sum() + 4 * transit - v[0, 2] - v[-1, 2]
        return np.linalg.norm(np.diff(v, axis=0), axis=1).sum() + home

    policy_order = views[np.argsort(idx)]
    assert length(views) < length(policy_order)


PLAN_SCHEMA = {  # QGroundControl's documented plan format (version 1, mission version 2, SimpleItem)
    "type": "object",
    "required": ["fileType", "geoFence", "groundStation", "mission", "rallyPoints", "version"],
    "properties": {
        "fileType": {"const": "Plan"}, "version": {"const": 1}, "groundStation": {"type": "string"},
        "geoFence": {"type": "object", "required": ["circles", "polygons", "version"],
                     "properties": {"version": {"const": 2}}},
        "rallyPoints": {"type": "object", "required": ["points", "version"], "properties": {"version": {"const": 2}}},
        "mission": {
            "type": "object",
            "required": ["cruiseSpeed", "firmwareType", "hoverSpeed", "items", "plannedHomePosition", "vehicleType",
                         "version"],
            "properties": {
                "version": {"const": 2}, "cruiseSpeed": {"type": "number"}, "hoverSpeed": {"type": "number"},
                "firmwareType": {"type": "integer"}, "vehicleType": {"type": "integer"},
                "globalPlanAltitudeMode": {"type": "integer"},
                "plannedHomePosition": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
                "items": {"type": "array", "minItems": 1, "items": {
                    "type": "object",
                    "required": ["autoContinue", "command", "doJumpId", "frame", "params", "type"],
                    "properties": {
                        "type": {"const": "SimpleItem"}, "autoContinue": {"type": "boolean"},
                        "command": {"type": "integer"}, "doJumpId": {"type": "integer", "minimum": 1},
                        "frame": {"type": "integer"},
                        "params": {"type": "array", "minItems": 7, "maxItems": 7,
                                   "items": {"type": ["number", "null"]}},
                        "Altitude": {"type": "number"}, "AltitudeMode": {"type": "integer"},
                    }}},
            }},
    },
}


def test_plan_follows_qgc_format_and_the_views(out):
    jsonschema = pytest.importorskip("jsonschema")
    from pyproj import Geod

    plan = json.loads((out / "mission.plan").read_text())
    jsonschema.validate(plan, PLAN_SCHEMA)
    rows, meta = read_views(out)
    items = plan["mission"]["items"]
    cmds = [it["command"] for it in items]
    # take-off, speed, the first gimbal, over the first view, the first view, (gimbal, waypoint) per later view, over
    # the last view, return
    assert cmds == [22, 178, 1000, 16, 16] + [1000, 16] * (len(rows) - 1) + [16, 20]
    transit = meta["transit_height_m"]
    assert [it["params"][6] for it in (items[0], items[3], items[-2])] == pytest.approx([transit] * 3, abs=0.01)
    assert [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))
    geod = Geod(ellps="WGS84")
    home = plan["mission"]["plannedHomePosition"]
    launch = np.array(meta["launch_enu"])
    az, _, d = geod.inv(ORIGIN[1], ORIGIN[0], home[1], home[0])
    np.testing.assert_allclose([d * math.sin(math.radians(az)), d * math.cos(math.radians(az))], launch[:2], atol=0.05)
    assert home[2] == pytest.approx(ORIGIN[2] + launch[2], abs=0.01)
    wps, gims = [it for it in items[4:-2] if it["command"] == 16], [it for it in items if it["command"] == 1000]
    for r, wp, gim in zip(rows, wps, gims, strict=True):
        assert wp["frame"] == 3 and gim["frame"] == 2
        az, _, d = geod.inv(ORIGIN[1], ORIGIN[0], wp["params"][5], wp["params"][4])
        # pyproj's geodesic on the ellipsoid against the tangent-plane east, north (within 5 cm at 100 m)
        np.testing.assert_allclose([d * math.sin(math.radians(az)), d * math.cos(math.radians(az))],
                                   [r["east"], r["north"]], atol=0.05)
        assert wp["params"][6] == pytest.approx(r["up"] - launch[2], abs=0.01)  # relative to the launch point
        assert wp["params"][3] == pytest.approx(r["heading"]) and wp["params"][0] == HOLD
        assert gim["params"][0] == pytest.approx(r["pitch"]) and gim["params"][1] == 0
    az, _, d = geod.inv(ORIGIN[1], ORIGIN[0], items[3]["params"][5], items[3]["params"][4])  # over the first view
    np.testing.assert_allclose([d * math.sin(math.radians(az)), d * math.cos(math.radians(az))],
                               [rows[0]["east"], rows[0]["north"]], atol=0.05)
    assert plan["mission"]["cruiseSpeed"] == SPEED


def mavsdk_import(path: str, timeout: float = 60.0):
    """MAVSDK's ``import_qgroundcontrol_mission`` of ``path``, or None if it did not finish within ``timeout``.

    MissionRaw needs a connected system: two in-process MAVSDK instances (a ground station and an autopilot) are
    wired by queues (no network), pumped by threads so that neither calls into the other from its own callback."""
    import queue
    import threading

    import mavsdk
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

    result, stop = {}, threading.Event()

    def pump(q, dst):
        while not stop.is_set():
            try:
                dst.pass_received_raw_bytes(q.get(timeout=0.1))
            except queue.Empty:
                pass

    def work():
        cfg = mavsdk.Configuration.create_with_component_type
        gcs = mavsdk.Mavsdk(cfg(mavsdk.ComponentType.GROUND_STATION))
        ap = mavsdk.Mavsdk(cfg(mavsdk.ComponentType.AUTOPILOT))
        to_gcs, to_ap = queue.Queue(), queue.Queue()
        gcs.add_any_connection("raw://")
        ap.add_any_connection("raw://")
        ap.subscribe_raw_bytes_to_be_sent(lambda b: to_gcs.put(bytes(b)))
        gcs.subscribe_raw_bytes_to_be_sent(lambda b: to_ap.put(bytes(b)))
        for q, dst in ((to_gcs, gcs), (to_ap, ap)):
            threading.Thread(target=pump, args=(q, dst), daemon=True).start()
        system = gcs.first_autopilot(timeout / 2)
        if system is not None:
            result["data"] = MissionRaw(system).import_qgroundcontrol_mission(path)
        stop.set()

    t = threading.Thread(target=work, daemon=True)
    t.start()
    t.join(timeout)
    stop.set()
    return result.get("data")


def test_plan_reads_back_through_mavsdk(out):
    pytest.importorskip("mavsdk")
    data = mavsdk_import(str(out / "mission.plan"))
    if data is None:
        pytest.skip("MAVSDK's in-process link found no autopilot within 60 s")
    plan = json.loads((out / "mission.plan").read_text())
    items = plan["mission"]["items"]
    assert len(data.mission_items) == len(items)
    for got, it in zip(data.mission_items, items):
        assert (got.command, got.frame) == (it["command"], it["frame"])
        if it["frame"] == 3:
            assert got.x == round(it["params"][4] * 1e7) and got.y == round(it["params"][5] * 1e7)
            assert got.z == pytest.approx(it["params"][6], abs=1e-3)
    wps = [g for g in data.mission_items[4:-2] if g.command == 16]  # the views' waypoints: their yaw
    assert [g.param4 for g in wps] == pytest.approx([it["params"][3] for it in items[4:-2] if it["command"] == 16],
                                                    abs=1e-4)
    assert math.isnan(data.mission_items[3].param4)  # a transit waypoint keeps the yaw (null in the plan)


def test_kml_path_and_views(out):
    root = ET.parse(out / "mission.kml").getroot()
    rows, _ = read_views(out)
    plan = json.loads((out / "mission.plan").read_text())
    line = root.find(f".//{KML}LineString/{KML}coordinates").text.split()
    assert len(line) == len(rows) + 6  # over the launch point, up, over the first view, the views, and back
    cams = root.findall(f".//{KML}Camera")
    assert len(cams) == len(rows)
    home_alt = plan["mission"]["plannedHomePosition"][2]
    for cam, wp, r in zip(cams, [it for it in plan["mission"]["items"][4:-2] if it["command"] == 16], rows):
        lat, lon, alt = (float(cam.find(f"{KML}{k}").text) for k in ("latitude", "longitude", "altitude"))
        assert (lat, lon) == pytest.approx((wp["params"][4], wp["params"][5]), abs=1e-7)
        assert alt == pytest.approx(home_alt + wp["params"][6], abs=0.01)  # absolute = home + relative
        assert float(cam.find(f"{KML}tilt").text) == pytest.approx(90 + r["pitch"], abs=1e-6)
    lon, lat, _ = map(float, line[3].split(","))
    assert (lat, lon) == pytest.approx((plan["mission"]["items"][4]["params"][4],
                                        plan["mission"]["items"][4]["params"][5]), abs=1e-7)


def test_rerun_replay_is_real_size(out):
    import rerun as rr

    chunks = list(rr.chunk.RrdReader(str(out / "m.rrd")).stream().collect().stream())
    entities = {c.entity_path for c in chunks}
    assert {"/mission/mesh", "/mission/path", "/mission/camera", "/mission/camera/depth"} <= entities
    mesh = [c for c in chunks if c.entity_path == "/mission/mesh"][0].to_record_batch()
    col = [i for i, n in enumerate(mesh.schema.names) if "vertex_positions" in n][0]
    v = np.array(mesh.column(col).to_pylist()[0], np.float64).reshape(-1, 3)
    ref = trimesh.util.concatenate(building_parts()).bounds
    np.testing.assert_allclose([v.min(0), v.max(0)], ref, atol=1e-3)  # metres, at its place in the file


def test_refused_when_the_path_comes_too_close(building, tmp_path):
    # a launch point inside the block: the climb goes through the building
    inside = ",".join(map(str, OFFSET[:2]))
    assert run(building, tmp_path, "--policy", "random", "--views", "2", "--launch", inside) == 2
    assert json.loads((tmp_path / "views.json").read_text())["refused"].startswith("path segment")
    assert not (tmp_path / "mission.plan").exists()
    assert run(building, tmp_path, "--policy", "random", "--views", "2", "--launch", inside, "--allow_close") == 0
    assert (tmp_path / "mission.plan").exists() and (tmp_path / "mission.kml").exists()
    (tmp_path / "notes.txt").write_text("mine")
    # refused again: the allowed run's plan and KML go, they would contradict views.json; other files stay
    assert run(building, tmp_path, "--policy", "random", "--views", "2", "--launch", inside) == 2
    assert json.loads((tmp_path / "views.json").read_text())["refused"]
    assert not (tmp_path / "mission.plan").exists() and not (tmp_path / "mission.kml").exists()
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_negative_coordinates_are_values(building, tmp_path):
    """A southern-hemisphere origin and a launch point south-west of it: values that begin with a minus sign."""
    from gennbv_warp.mission.__main__ import parse_args

    spaced = ["--geo_origin", "-33.8568,151.2153,5", "--launch", "-30,-10"]
    joined = ["--geo_origin=-33.8568,151.2153,5", "--launch=-30,-10"]
    for given in (spaced, joined):
        args = parse_args([building, "--policy", "random", "--out", str(tmp_path), *given])
        assert args.geo_origin == (-33.8568, 151.2153, 5.0) and args.launch == (-30.0, -10.0)
    with pytest.raises(SystemExit):  # a flag after the list flag is not taken for its value
        parse_args([building, "--policy", "random", "--launch", "--out", str(tmp_path), "--geo_origin", "1,2,3"])
    assert main([building, "--units", "cm", "--policy", "random", "--views", "2", "--out", str(tmp_path),
                 "--no_progress", *spaced]) == 0
    meta = json.loads((tmp_path / "views.json").read_text())
    assert meta["frame"]["geo_origin"] == [-33.8568, 151.2153, 5.0]
    np.testing.assert_allclose(meta["launch_enu"][:2], [-30.0, -10.0], atol=1e-9)
    home = json.loads((tmp_path / "mission.plan").read_text())["mission"]["plannedHomePosition"]
    assert -34 < home[0] < -33.8568 and 151 < home[1] < 151.2153  # south-west of the origin


def test_unwritable_outputs_are_refused_before_planning(building, tmp_path, monkeypatch, capsys):
    import gennbv_warp.mission.__main__ as cmd

    def planned(cfg):
        raise AssertionError("planned before the outputs were checked")

    monkeypatch.setattr(cmd, "plan_mission", planned)
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    folder = tmp_path / "folder"
    folder.mkdir()
    for extra, reason in [(["--out", str(a_file)], f"--out {a_file}: is a file, not a folder"),
                          (["--out", str(a_file / "sub")], f"--out {a_file / 'sub'}: {a_file} is a file"),
                          (["--rrd", str(a_file / "x" / "m.rrd")], f"{a_file} is a file, not a folder"),
                          (["--rrd", str(folder)], f"--rrd {folder}: names a folder, not a recording file")]:
        argv = [building, "--policy", "random", "--geo_origin", "1,2,3", "--out", str(tmp_path / "out"), *extra]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert reason in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_views_json_is_strict(building, tmp_path, monkeypatch, capsys):
    """With the up-front checks bypassed, a NaN that reaches the files stops the run (exit 2, one line) before
    views.csv or views.json is written, rather than writing a views.json with NaN tokens."""
    import gennbv_warp.mission.__main__ as cmd
    import gennbv_warp.mission.run as run_module

    for module in (cmd, run_module):
        monkeypatch.setattr(module, "check_cfg", lambda cfg: None)
    assert run(building, tmp_path, "--policy", "random", "--views", "2", "--heading_deg", "nan") == 2
    assert "not JSON compliant" in capsys.readouterr().err
    assert not (tmp_path / "views.json").exists() and not (tmp_path / "views.csv").exists()


def test_learned_policy_keeps_its_order(building, tmp_path):
    assert run(building, tmp_path, "--checkpoint", "checkpoints/nbv_houses.pt", "--views", "4") == 0
    rows, meta = read_views(tmp_path)
    assert meta["order"] == "policy" and meta["policy"] == "learned"
    assert [int(r["policy_index"]) for r in rows] == list(range(len(rows)))
    assert run(building, tmp_path, "--checkpoint", "checkpoints/nbv_houses.pt", "--views", "2",
               "--order", "shortest") == 2


def test_a_standoff_that_crowds_the_box_fits_the_building_smaller(building, tmp_path):
    """At 3 m around a 40 m building the sphere must be 1.23 box metres, where the policy trained with 0.5: the box's
    edge would come within the sphere of the walls. The building is fitted smaller until the gap between the sphere
    around its walls and the action box's edge (the sphere's radius inside the pose box) is the one of training, and
    the learned policy flies every view without a rejection."""
    from gennbv_warp.mission.run import MissionCfg, planning_scene, planning_task, standoff_radius
    from gennbv_warp.policies.learned import LearnedPolicy

    cfg = MissionCfg(mesh=building, out=str(tmp_path), geo_origin=ORIGIN, min_standoff=STANDOFF, meters_per_unit=0.01)
    policy = LearnedPolicy.from_checkpoint("checkpoints/nbv_houses.pt")
    scene, frame, _ = planning_scene(cfg, policy.task_name, policy.task_cfg)
    env = planning_task(scene, frame, cfg, policy.task_name, policy.task_cfg)
    sim, own = env.sim.cfg, 0.5
    assert frame.box_per_meter < 15.0 / 40.0
    radius = standoff_radius(cfg, frame, sim)
    assert sim.collision_radius == pytest.approx(radius) and radius > own
    x_gap = sim.pose_hi[0] - radius - (scene.vertices[:, 0].max() + radius)  # x is the building's longest side
    assert x_gap == pytest.approx(sim.pose_hi[0] - own - (7.5 + own), abs=1e-3)
    assert run(building, tmp_path, "--checkpoint", "checkpoints/nbv_houses.pt", "--views", "12") == 0
    assert read_views(tmp_path)[1]["rejected_views_dropped"] == 0


def test_bad_inputs_exit_2(building, tmp_path, capsys):
    assert main([str(tmp_path / "none.glb"), "--policy", "random", "--geo_origin", "1,2,3", "--out",
                 str(tmp_path)]) == 2
    assert "none.glb" in capsys.readouterr().err
    assert main([building, "--policy", "random", "--geo_origin", "91,2,3", "--out", str(tmp_path)]) == 2
    with pytest.raises(SystemExit) as e:
        main([building, "--policy", "random", "--geo_origin", "1,2", "--out", str(tmp_path)])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:  # missions plan the baselines in the box frame
        main([building, "--policy", "greedy_orbit", "--geo_origin", "1,2,3", "--out", str(tmp_path)])
    assert e.value.code == 2
    from gennbv_warp.mission.run import MissionCfg, MissionError, _policy

    with pytest.raises(MissionError, match="greedy_orbit: it moves in the orbit action frame"):
        _policy(MissionCfg(building, str(tmp_path), (1.0, 2.0, 3.0), policy="greedy_orbit"))
    not_a_checkpoint = tmp_path / "notes.pt"
    not_a_checkpoint.write_text("not a checkpoint")
    capsys.readouterr()
    for extra, reason in [(["--checkpoint", str(not_a_checkpoint)], "notes.pt"),
                          (["--policy", "random", "--speed", "inf"], "--speed inf: must be a finite number > 0"),
                          (["--policy", "greedy", "--greedy_candidates", "0"], "--greedy_candidates 0: must be"),
                          (["--policy", "random", "--hold_s", "nan"], "--hold_s nan: must be a finite number"),
                          (["--policy", "random", "--heading_deg", "nan"], "--heading_deg nan: must be a finite"),
                          (["--policy", "random", "--heading_deg", "inf"], "--heading_deg inf: must be a finite"),
                          (["--policy", "random", "--launch", "nan,0"], "--launch nan,0.0: must be finite"),
                          (["--policy", "random", "--launch", "-inf,0"], "--launch -inf,0.0: must be finite"),
                          (["--policy", "random", "--meters_per_unit", "inf"], "--meters_per_unit inf: must be"),
                          (["--policy", "random", "--meters_per_unit", "1e300"], "--meters_per_unit 1e+300: must")]:
        assert main([building, *extra, "--geo_origin", "1,2,3", "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert reason in err and "Traceback" not in err
    assert not (tmp_path / "views.json").exists()  # refused before anything is written
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    assert main([building, "--policy", "random", "--views", "1", "--geo_origin", "1,2,3", "--out", str(a_file),
                 "--no_progress"]) == 2  # an --out that cannot be a folder: one line, no traceback
    err = capsys.readouterr().err
    assert "a_file" in err and "Traceback" not in err


def test_a_small_building_keeps_its_views(tmp_path):
    """A 10 x 8 x 6 m shed at the default 3 m standoff: the loader's fit makes it larger than real, so the sphere
    grows to ~4 box metres and the building is fitted much smaller. The room between the sphere around its walls and
    the action box's edge (the same radius inside the pose box) stays the one of training, so views are flown, not
    dropped (before, the sphere around the walls reached past the action box's edge and every move was rejected)."""
    shed = trimesh.creation.box((10, 8, 6), trimesh.transformations.translation_matrix((0, 0, 3)))
    path = tmp_path / "shed.obj"
    shed.export(path)
    out = tmp_path / "out"
    assert main([str(path), "--policy", "random", "--views", "8", "--geo_origin", "1,2,3", "--out", str(out),
                 "--no_progress"]) == 0
    meta = read_views(out)[1]
    assert meta["rejected_views_dropped"] <= 1 and meta["views"] >= 8


def similarity(src: np.ndarray, dst: np.ndarray):
    """The least-squares similarity dst ~ s R src + t of two point sets [K, 3] (Umeyama 1991), as a function."""
    ms, md = src.mean(0), dst.mean(0)
    u, d, vt = np.linalg.svd((dst - md).T @ (src - ms) / len(src))
    e = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    r = u @ e @ vt
    s = np.trace(np.diag(d) @ e) / ((src - ms) ** 2).sum(1).mean()
    return lambda p: s * (np.asarray(p) @ r.T) + (md - s * r @ ms)


def test_a_policy_moving_along_arcs_flies_them(building, tmp_path):
    """A policy trained with ``sim.move_waypoints`` (90-degree orbit steps flown along their arcs): the mission flies
    each move through the task's own arc points, mapped to the real building as the views are, checks those legs and
    re-renders the views along them; the .plan passes through them before each view, off the straight legs between
    the same views."""
    from pyproj import Geod

    from gennbv_warp.evaluate import evaluate
    from gennbv_warp.tasks import set_seed
    from gennbv_warp.mission.run import MissionCfg, plan_mission, planning_scene, planning_task, write_mission
    from gennbv_warp.policies.learned import LearnedPolicy

    def arcs(data):
        data["infos"]["task_cfg"]["sim"].update(move_waypoints=3)
        data["infos"]["task_cfg"]["actions"].update(orbit_step=math.pi / 2)

    ckpt = shipped_with(tmp_path, "arcs.pt", arcs)
    views = 20
    cfg = MissionCfg(building, str(tmp_path / "out"), ORIGIN, checkpoint=ckpt, views=views, min_standoff=STANDOFF,
                     meters_per_unit=0.01, speed=SPEED, hold_s=HOLD, progress=False)
    m = plan_mission(cfg)
    write_mission(m)
    v_count = len(m.metric)  # the reset's view and one an accepted move
    assert m.refused is None and m.rerender_rejected == 0 and m.via.shape == (v_count, 3, 3)

    class Poses:  # the reference: the same episode, its poses after each view and the rejected moves
        def __init__(self, sim):
            self.sim, self.poses, self.rejected = sim, [], []

        def log_view(self, view):
            self.poses.append(self.sim.poses[:1].clone())
            self.rejected.append(bool(view) and bool(self.sim.collided[0]))

        def close(self):
            pass

    set_seed(cfg.seed)
    policy = LearnedPolicy.from_checkpoint(ckpt)
    scene, frame, _ = planning_scene(cfg, policy.task_name, policy.task_cfg)
    env = planning_task(scene, frame, cfg, policy.task_name, policy.task_cfg)
    log = Poses(env.sim)
    evaluate(env, policy, views, recorder=log, progress=False)
    box = torch.cat([p for p, r in zip(log.poses, log.rejected) if not r])  # a rejected move stays where it was
    assert len(box) == v_count and m.dropped == sum(log.rejected)
    expected = torch.cat([env.move_waypoints(box[v - 1:v], box[v:v + 1]) for v in range(1, v_count)]).numpy()
    to_metric = similarity(box[:, :3].numpy().astype(np.float64), m.metric)
    np.testing.assert_allclose(to_metric(box[:, :3].numpy()), m.metric, atol=1e-3)  # the views fit the map
    np.testing.assert_allclose(to_metric(expected.reshape(-1, 3)).reshape(-1, 3, 3), m.via[1:], atol=2e-3)
    # the path flies the arcs, round the building and off the straight legs between the same views
    assert len(m.report.waypoints) == v_count + 3 * (v_count - 1) + 6 and m.report.min_clearance >= STANDOFF
    a, b = m.metric[:-1, None], m.metric[1:, None]
    t = np.clip(((m.via[1:] - a) * (b - a)).sum(-1) / np.maximum(((b - a) ** 2).sum(-1), 1e-9), 0, 1)
    off_chord = np.linalg.norm(m.via[1:] - (a + t[..., None] * (b - a)), axis=-1).max(1)  # per move, metres
    assert (off_chord > 2.0).sum() >= 2, off_chord  # wide moves bend round; short ones stay near their chords
    # the .plan: three pass-through waypoints (no hold, no yaw) before each view after the first, after its gimbal
    plan = json.loads((tmp_path / "out" / "mission.plan").read_text())
    items = plan["mission"]["items"]
    cmds = [it["command"] for it in items]
    assert cmds == [22, 178, 1000, 16, 16] + [1000, 16, 16, 16, 16] * (v_count - 1) + [16, 20]
    geod, launch = Geod(ellps="WGS84"), json.loads((tmp_path / "out" / "views.json").read_text())["launch_enu"]
    passing = [it for k, it in enumerate(items[5:-2]) if k % 5 in (1, 2, 3)]
    for it, p in zip(passing, m.frame.metric_to_enu(m.via[1:].reshape(-1, 3)), strict=True):
        assert it["params"][0] == 0 and it["params"][3] is None
        az, _, d = geod.inv(ORIGIN[1], ORIGIN[0], it["params"][5], it["params"][4])
        np.testing.assert_allclose([d * math.sin(math.radians(az)), d * math.cos(math.radians(az))], p[:2], atol=0.05)
        assert it["params"][6] == pytest.approx(p[2] - launch[2], abs=0.01)


# ------------------------------------------------------------------------------------------------------ units
def test_mesh_frame_undoes_the_loaders_fit(building):
    from gennbv_warp.scenes import load_scenes

    scene = load_scenes(building, count=1, progress=False)[0]
    frame, _ = frames.mesh_frame(building, scene, meters_per_unit=0.01)
    raw = trimesh.load(building, force="mesh", process=False).vertices  # file units and axes, read by trimesh
    box = frame.file_to_scene(raw)
    np.testing.assert_allclose([box.min(0), box.max(0)], [scene.vertices.min(0), scene.vertices.max(0)], atol=1e-4)
    np.testing.assert_allclose(frame.scene_to_file(box), raw, atol=1e-6)
    assert frame.box_per_meter == pytest.approx(15.0 / 40.0)


def test_heading_turns_the_local_frame():
    f = frames.MeshFrame("z", 1.0, np.zeros(3), 1.0, heading_deg=90.0)  # +y points east
    np.testing.assert_allclose(f.file_to_enu(np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 0.0]])),
                               [[1, 0, 2], [0, -1, 0]], atol=1e-12)
    np.testing.assert_allclose(f.enu_to_metric(f.metric_to_enu(np.array([3.0, -4.0, 5.0]))), [3, -4, 5])
    assert f.compass_heading(90.0) == pytest.approx(90.0)  # along +y: east
    assert frames.MeshFrame("z", 1.0, np.zeros(3), 1.0).compass_heading(0.0) == pytest.approx(90.0)  # +x: east


def test_enu_to_wgs84_against_geodesics():
    from pyproj import Geod

    enu = np.array([[300.0, 0.0, 0.0], [0.0, -250.0, 0.0], [120.0, 160.0, 30.0]])
    geo = frames.enu_to_wgs84(enu, (0.0, 0.0, 0.0))
    geod = Geod(ellps="WGS84")
    for (e, n, u), (lat, lon, h) in zip(enu, geo):
        az, _, d = geod.inv(0.0, 0.0, lon, lat)
        assert d == pytest.approx(math.hypot(e, n), abs=0.01)
        assert (az - math.degrees(math.atan2(e, n)) + 180) % 360 - 180 == pytest.approx(0, abs=1e-4)
        assert h == pytest.approx(u, abs=0.02)  # the tangent plane leaves the ellipsoid by d^2 / 2R


def test_two_opt_finds_the_convex_tour():
    rng = np.random.default_rng(3)
    ang = rng.permutation(np.linspace(0, 2 * np.pi, 15, endpoint=False))
    pts = np.column_stack([np.cos(ang), np.sin(ang)])
    cost = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    tour = order.shortest_tour(cost)
    assert tour[0] == 0 and sorted(tour) == list(range(15))
    hull = np.argsort(ang)  # on a circle the optimal tour is the angular order
    assert order.tour_cost(cost, tour) == pytest.approx(order.tour_cost(cost, hull))
    assert order.tour_cost(cost, tour) <= order.tour_cost(cost, order.nearest_neighbour(cost)) + 1e-12


def test_segment_clearance_against_trimesh():
    from gennbv_warp.mission.safety import RealMesh

    mesh = trimesh.util.concatenate(building_parts())
    rng = np.random.default_rng(0)
    lo, hi = mesh.bounds[0] - 8, mesh.bounds[1] + 8
    a, b = rng.uniform(lo, hi, (40, 3)), rng.uniform(lo, hi, (40, 3))
    step = 0.7
    got = RealMesh(mesh.vertices, mesh.faces).clearance(a, b, step)
    for k in range(len(a)):  # the same samples: every step metres, both ends
        n = int(np.ceil(np.linalg.norm(b[k] - a[k]) / step))
        pts = a[k] + np.linspace(0, 1, n + 1)[:, None] * (b[k] - a[k])
        assert got[k] == pytest.approx(trimesh.proximity.closest_point(mesh, pts)[1].min(), abs=1e-3)


def test_clearance_keeps_centimetres_far_from_the_origin():
    """A georeferenced box 5.2e6 m from its file's origin, where float32 steps by 0.5 m: a point 2.83 m from a wall
    must not read 3 m and pass a 3 m standoff (the mesh and the points are taken about the mesh's centre)."""
    from gennbv_warp.mission.safety import RealMesh

    far = np.array([5.2e6, 5.2e6, 0.0])
    box = trimesh.creation.box((20, 20, 10), trimesh.transformations.translation_matrix(far + [0, 0, 5]))
    real = RealMesh(box.vertices, box.faces)
    gaps = np.array([2.6, 2.83, 2.9, 3.1])
    points = far + np.column_stack([10 + gaps, np.full(4, 0.3), np.full(4, 5.0)])
    np.testing.assert_allclose(real.clearance(points, points, 0.3), gaps, atol=1e-3)
    a, b = points[:1] + [0, -4, 0], points[:1] + [0, 4, 0]  # a segment along the wall, 2.6 m off it
    assert real.clearance(a, b, 0.3)[0] == pytest.approx(2.6, abs=1e-3)
