"""From a building's mesh file to a flyable scan mission: plan the views in the simulator's box with any policy, map
them back into the file's frame at the real size, order them, check the path against the mesh and write the files.
"""

from __future__ import annotations

import csv
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .frames import MeshFrame, enu_to_wgs84, mesh_frame, view_angles, world_to_scene
from .order import BLOCKED, ORDER_FREE, shortest_tour
from .safety import PathReport, RealMesh, check_path

CSV_COLUMNS = ("index", "x", "y", "z", "yaw", "pitch", "heading", "east", "north", "up", "clearance_m", "coverage",
               "scan_coverage", "policy_index")


class MissionError(ValueError):
    """A mission that cannot be planned or is refused; the message names the input and the reason."""


@dataclass
class MissionCfg:
    """What one mission run needs (the command line's flags; see ``python -m gennbv_warp.mission -h``)."""

    mesh: str
    out: str
    geo_origin: tuple[float, float, float]
    checkpoint: str | None = None
    policy: str | None = None
    views: int = 30
    up: str = "auto"
    meters_per_unit: float | None = None
    heading_deg: float = 0.0
    launch: tuple[float, float] | None = None  # east, north metres; None: beside the building (see launch_point)
    min_standoff: float = 3.0
    allow_close: bool = False
    speed: float = 5.0
    hold_s: float = 2.0
    order: str = "auto"  # auto | policy | shortest
    device: str = "cpu"
    seed: int = 0
    greedy_candidates: int = 64
    rrd: str | None = None
    progress: bool = True


@dataclass
class Mission:
    """A planned mission. Positions [V, 3] per view in flight order; ``metric`` is the z-up file frame in metres."""

    cfg: MissionCfg
    frame: MeshFrame
    policy: str
    order: str
    policy_index: np.ndarray
    file_xyz: np.ndarray
    metric: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    coverage: np.ndarray
    scan_coverage: np.ndarray
    gray: np.ndarray
    depth: np.ndarray
    launch: np.ndarray
    report: PathReport
    far: float = 40.0  # the simulator's depth of a miss, box metres
    env_scale: float = 1.0  # the env's placement scale (box metres per scene metre)
    fov_deg: float = 90.0  # the camera's vertical field of view
    dropped: int = 0
    rerender_rejected: int = 0  # moves of the flight order the simulator rejected (their images are the view before)
    refused: str | None = None
    real: RealMesh | None = None
    via: np.ndarray | None = None  # [V, M, 3] metric: the points each move flies through (arcs); None: straight legs
    files: dict = field(default_factory=dict)


class PoseLog:
    """An ``evaluate`` recorder that keeps env 0's pose after the reset and after every view, whether the move to it
    was rejected, and the points it flew through on its way (``Simulator.via``, with ``sim.move_waypoints``)."""

    def __init__(self, sim):
        self.sim = sim
        self.poses: list[np.ndarray] = []
        self.rejected: list[bool] = []
        self.via: list[np.ndarray] = []

    def log_view(self, view: int) -> None:
        self.poses.append(self.sim.poses[0].detach().cpu().numpy().astype(np.float64))
        self.rejected.append(bool(view) and bool(self.sim.collided[0].item()))
        if self.sim.cfg.move_waypoints:  # the reset's view has no move: its own position
            via = self.sim.via[0] if view else self.sim.poses[0, :3].expand(self.sim.cfg.move_waypoints, 3)
            self.via.append(via.detach().cpu().numpy().astype(np.float64))

    def close(self) -> None:
        pass


def _policy(cfg: MissionCfg):
    from gennbv_warp.policies import ORBIT_FRAME_BASELINES, make_policy, policy_options

    if cfg.policy in ORBIT_FRAME_BASELINES:
        raise MissionError(f"--policy {cfg.policy}: it moves in the orbit action frame; missions plan the baselines "
                           "in the box frame (use greedy)")
    if cfg.checkpoint:
        from gennbv_warp.evaluate import load_learned

        if not Path(cfg.checkpoint).exists():
            raise MissionError(f"--checkpoint {cfg.checkpoint}: no such file or folder")
        _, p = load_learned(cfg.checkpoint, cfg.device)  # a run folder: its newest model
        return p, p.task_name, p.task_cfg
    # standoff 0: the planning sphere already is --min_standoff (over the sphere-tracing bound), no margin on top
    shared = {"seed": cfg.seed, "views": cfg.views, "candidates": cfg.greedy_candidates, "standoff": 0.0}
    return make_policy(cfg.policy, **policy_options(cfg.policy, shared)), None, None


def plan_views(env, policy, views: int, progress: bool) -> tuple[np.ndarray, np.ndarray | None, int]:
    """World poses [K, 5] of env 0's episode (the reset view first, rejected moves left out), the points [K, M, 3]
    each move flew through on its way to its view (None for straight moves; the first view's are its own position),
    and how many moves were rejected."""
    from gennbv_warp.evaluate import evaluate

    log = PoseLog(env.sim)
    evaluate(env, policy, views, recorder=log, progress=progress)
    keep = ~np.asarray(log.rejected)
    via = np.stack(log.via)[keep] if log.via else None
    return np.stack(log.poses)[keep], via, int((~keep).sum())


def render_views(sim, poses: np.ndarray, via: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Fly env 0 of ``sim`` through ``poses`` [V, 5] (world), each move through its ``via`` points [V, M, 3] when
    given, from a fresh grid: the grey and depth images and both CRs after each view, and the moves the simulator
    rejected."""
    dev = sim.torch_device
    p = torch.as_tensor(poses, dtype=torch.float32, device=dev)
    ids = torch.zeros(1, dtype=torch.long, device=dev)
    sim.reset(env_ids=ids, yaw=sim.env_yaw[:1].clone(), scale=sim.env_scale[:1].clone(),
              translation=sim.env_translation[:1].clone(), poses=p[:1])
    out = {k: [] for k in ("gray", "depth", "coverage", "scan_coverage", "rejected")}
    for v in range(len(p)):
        if v:
            step = sim.poses.clone()
            step[0] = p[v]
            points = None
            if via is not None:
                points = sim.via.clone()
                points[0] = torch.as_tensor(via[v], dtype=torch.float32, device=dev)
            sim.step(step, points)
        out["gray"].append(sim.gray[0].detach().cpu().numpy().copy())
        out["depth"].append(sim.depth[0].detach().cpu().numpy().copy())
        out["coverage"].append(float(sim.occupancy_coverage[0]))
        out["scan_coverage"].append(float(sim.scanned_coverage[0]))
        out["rejected"].append(bool(v) and bool(sim.collided[0].item()))
    return {k: np.asarray(v) for k, v in out.items()}


def launch_point(metric_vertices: np.ndarray, standoff: float) -> np.ndarray:
    """The default launch point (z-up metres): on the ground (the mesh's base), 2 standoffs south of the building's
    bounding box (-y of the z-up file frame), level with its centre."""
    lo, hi = metric_vertices.min(0), metric_vertices.max(0)
    return np.array([(lo[0] + hi[0]) / 2, lo[1] - 2.0 * standoff, lo[2]])


def transit_height(real: RealMesh, views: np.ndarray, standoff: float) -> float:
    """The height (z-up metres) of the legs to and from the launch point: ``standoff`` over the building's top, or
    the highest view."""
    return float(max(real.vertices[:, 2].max() + standoff, views[:, 2].max()))


def _launch_legs(views: np.ndarray, launch: np.ndarray, transit: float, standoff: float):
    """The three straight pieces (starts, ends) of each view's leg from the launch point: the climb from ``standoff``
    over it to ``transit``, the level flight to above the view, the descent to the view."""
    v = len(views)
    low = np.broadcast_to(launch + [0.0, 0.0, standoff], (v, 3))
    high = np.broadcast_to([launch[0], launch[1], transit], (v, 3))
    over = np.column_stack([views[:, :2], np.full(v, transit)])
    return (low, high), (high, over), (over, views)


def leg_clearance(real: RealMesh, views: np.ndarray, launch: np.ndarray, transit: float, standoff: float,
                  step: float) -> np.ndarray:
    """[V + 1, V + 1] clearance (metres) of the legs between the launch point (node 0) and the views (nodes 1..V):
    straight between views; to or from the launch point through the transit height (see :func:`flight_path`)."""
    v = len(views)
    i, j = np.triu_indices(v, 1)
    pieces = _launch_legs(views, launch, transit, standoff)
    c = real.clearance(np.concatenate([views[i]] + [a for a, _ in pieces]),
                       np.concatenate([views[j]] + [b for _, b in pieces]), step)
    m = len(i)
    out = np.full((v + 1, v + 1), np.inf)
    out[i + 1, j + 1] = out[j + 1, i + 1] = c[:m]
    out[0, 1:] = out[1:, 0] = c[m:].reshape(3, v).min(0)
    return out


def leg_cost(views: np.ndarray, launch: np.ndarray, transit: float) -> np.ndarray:
    """[V + 1, V + 1] leg lengths (metres), node 0 the launch point (up to the transit height, level, down)."""
    pts = np.concatenate([launch[None], views])
    cost = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    home = (transit - launch[2]) + np.linalg.norm(views[:, :2] - launch[:2], axis=1) + (transit - views[:, 2])
    cost[0, 1:] = cost[1:, 0] = home
    return cost


def flight_path(views: np.ndarray, launch: np.ndarray, transit: float, standoff: float,
                via: np.ndarray | None = None) -> np.ndarray:
    """[V + (V - 1) M + 6, 3] the checked path's corners: ``standoff`` over the launch point (lift-off and touch-down
    below it are the launch point's own), up to the transit height, level to above the first view, down to it, the
    views (each after the points ``via`` [V, M, 3] its move flies through, when given; the first view's are not
    flown), up to the transit height, level to above the launch point, down."""
    low = launch + [0.0, 0.0, standoff]
    up = [launch[0], launch[1], transit]
    first = [views[0, 0], views[0, 1], transit]
    last = [views[-1, 0], views[-1, 1], transit]
    tour = views if via is None else np.concatenate([views[:1]] + [np.concatenate([via[v], views[v:v + 1]])
                                                                   for v in range(1, len(views))])
    return np.concatenate([[low, up, first], tour, [last, up, low]])


def standoff_radius(cfg: MissionCfg, frame: MeshFrame, sim) -> float:
    """The collision radius in box metres that keeps ``--min_standoff`` at ``frame``'s scale: the standoff over the
    simulator's guaranteed 0.968 of the radius, plus half a clearance sample."""
    guaranteed = math.sqrt(1.0 - float(sim.collision_substep) ** 2 / 4.0)
    return (cfg.min_standoff + clearance_step(cfg.min_standoff) / 2) * frame.box_per_meter / guaranteed


def planning_scene(cfg: MissionCfg, task_name: str | None, task_cfg):
    """(scene, frame, z-up file mesh) of the building as the policy plans it. The loader's fit puts it in the box, and
    the standoff may need a collision sphere larger than the policy's own (a large building, a wide standoff). The
    building is then fitted smaller, by as much as keeps the room it had in training between the sphere around its
    walls and the action box's edge, which itself stands the sphere's radius (plus ``actions.margin``) inside the
    pose box: the pose box's wall gap less two radii."""
    from gennbv_warp.scenes import DEFAULT_FIT, load_scenes
    from gennbv_warp.tasks import get_task_cfg

    sim = get_task_cfg(task_name or "nbv_houses", task_cfg).sim
    scene = load_scenes(cfg.mesh, count=1, up=cfg.up, progress=False)[0]
    frame, zmesh = mesh_frame(cfg.mesh, scene, cfg.up, cfg.meters_per_unit, cfg.heading_deg)
    own, needed = float(sim.collision_radius), standoff_radius(cfg, frame, sim)
    if needed > own:
        # reach of the fitted building from the box's centre per axis (half the footprint, the whole height); at
        # scale k the sphere's radius is k * needed, and the sphere around the walls (k * reach + k * needed) must
        # end as far inside the action box's edge (pose - k * needed - margin) as in training (reach + 2 own)
        reach = np.array([DEFAULT_FIT[0] / 2, DEFAULT_FIT[1] / 2, DEFAULT_FIT[2]])
        shrink = float(np.min((reach + 2 * own) / (reach + 2 * needed)))
        scene = load_scenes(cfg.mesh, count=1, fit=tuple(shrink * f for f in DEFAULT_FIT), up=cfg.up,
                            progress=False)[0]
        frame, zmesh = mesh_frame(cfg.mesh, scene, cfg.up, cfg.meters_per_unit, cfg.heading_deg)
    return scene, frame, zmesh


def planning_task(scene, frame: MeshFrame, cfg: MissionCfg, task_name: str | None, task_cfg):
    """The one-env evaluation task the policy plans in. Its collision sphere is at least the standoff in box metres
    (``standoff_radius``), so that the baselines' views and moves, which test the simulator's own rule, and the
    learned policy's accepted moves keep it. A policy in the orbit frame keeps the margins it was trained with: its
    distance gap and roof clearance grow by as much as the sphere (``orbit_margins``)."""
    from gennbv_warp.evaluate import PLANNER_ACTIONS
    from gennbv_warp.tasks import get_task_cfg, make_task

    name = task_name or "nbv_houses"
    trained = get_task_cfg(name, task_cfg)
    radius = max(float(trained.sim.collision_radius), standoff_radius(cfg, frame, trained.sim))
    kw = {"cfg": task_cfg} if task_cfg is not None else {"actions": dict(PLANNER_ACTIONS)}
    if task_cfg is not None and trained.actions.mode == "orbit":
        kw["actions"] = orbit_margins(trained.actions, radius - float(trained.sim.collision_radius))
    return make_task(name, num_envs=1, device=cfg.device, scenes=[scene], eval_views=cfg.views,
                     sim={"collision_radius": radius}, **kw)


def orbit_margins(actions, grown: float) -> dict:
    """Orbit-frame overrides for a collision sphere ``grown`` box metres larger than in training: the distance gap
    and the roof clearance grow by as much."""
    g_lo, g_hi = (float(v) for v in actions.orbit_gap)
    return {"orbit_gap": (g_lo + grown, g_hi + grown), "orbit_clearance": float(actions.orbit_clearance) + grown}


def clearance_step(standoff: float) -> float:
    """Sample spacing of the clearance checks: an eighth of the standoff, within [5 cm, 50 cm]."""
    return float(np.clip(standoff / 8.0, 0.05, 0.5))


def choose_order(cfg: MissionCfg, policy_name: str) -> str:
    """"shortest" for the baselines whose views do not depend on the order (``ORDER_FREE``) under ``--order auto``,
    else "policy"; ``--order shortest`` on a policy that chose views from the history is refused."""
    if cfg.order == "auto":
        return "shortest" if policy_name in ORDER_FREE else "policy"
    if cfg.order == "shortest" and policy_name not in ORDER_FREE:
        raise MissionError(f"--order shortest: policy {policy_name} chose each view from the ones before it, so its "
                           f"order is part of the plan (reordering is for {', '.join(ORDER_FREE)})")
    if cfg.order not in ("policy", "shortest"):
        raise MissionError(f"--order {cfg.order}: must be auto, policy or shortest")
    return cfg.order


def plan_mission(cfg: MissionCfg) -> Mission:
    """Plan, map, order, render and check one mission (no files written; see :func:`write_mission`)."""
    from gennbv_warp.tasks import set_seed

    check_cfg(cfg)
    set_seed(cfg.seed)
    policy, task_name, task_cfg = _policy(cfg)
    scene, frame, zmesh = planning_scene(cfg, task_name, task_cfg)
    order = choose_order(cfg, policy.name)
    env = planning_task(scene, frame, cfg, task_name, task_cfg)
    world, via_world, dropped = plan_views(env, policy, cfg.views, cfg.progress)
    sim = env.sim
    t_env = sim.env_translation[0].detach().cpu().numpy()
    yaw_env, s_env = float(sim.env_yaw[0]), float(sim.env_scale[0])

    def to_file(points: np.ndarray) -> np.ndarray:  # box world [K, 3] -> the file's frame
        return frame.scene_to_file(world_to_scene(points, t_env, yaw_env, s_env))

    file_xyz = to_file(world[:, :3])
    metric = frame.file_to_metric(file_xyz)
    real = RealMesh(np.asarray(zmesh.vertices) * frame.meters_per_unit, zmesh.faces, cfg.device)  # z-up metres
    size = float(np.ptp(real.vertices, axis=0).max())
    if not 1.0 <= size <= 2000.0:
        warnings.warn(f"{cfg.mesh}: {size:.4g} m across at {frame.meters_per_unit:g} m per unit; check --units",
                      stacklevel=2)
    launch = (launch_point(real.vertices, cfg.min_standoff) if cfg.launch is None else
              np.array([*frame.enu_to_metric(np.array([*cfg.launch, 0.0]))[:2], real.vertices[:, 2].min()]))
    step = clearance_step(cfg.min_standoff)
    transit = transit_height(real, metric, cfg.min_standoff)
    idx = np.arange(len(world))
    if order == "shortest":
        clear = leg_clearance(real, metric, launch, transit, cfg.min_standoff, step)
        # legs the simulator's sphere would not reject (its radius in real metres) keep the re-render true
        radius = float(sim.cfg.collision_radius) / (s_env * frame.box_per_meter)
        cost = leg_cost(metric, launch, transit) + BLOCKED * np.maximum(radius - clear, 0.0)
        idx = shortest_tour(cost)[1:] - 1
    via_box = via = None
    if via_world is not None:  # moves along arcs: their points in flight order, mapped as the views are
        via_box = via_world[idx]
        via = frame.file_to_metric(to_file(via_box.reshape(-1, 3))).reshape(via_box.shape)
    seen = render_views(sim, world[idx], via_box)
    report = check_path(real, flight_path(metric[idx], launch, transit, cfg.min_standoff, via), metric[idx],
                        cfg.speed, cfg.hold_s, step)
    yaw, pitch = view_angles(world[idx], yaw_env)
    mission = Mission(cfg, frame, policy.name, order, idx, file_xyz[idx], metric[idx], yaw, pitch, seen["coverage"],
                      seen["scan_coverage"], seen["gray"], seen["depth"], launch, report, float(sim.cfg.far), s_env,
                      float(sim.cfg.fov_deg), dropped, int(seen["rejected"].sum()), real=real, via=via)
    mission.refused = refusal(mission)
    return mission


def refusal(m: Mission) -> str | None:
    """Why the mission comes closer than ``--min_standoff`` (None when it does not)."""
    r, s = m.report, m.cfg.min_standoff
    bad_view = int(np.argmin(r.view_clearance))
    if r.view_clearance[bad_view] < s:
        return (f"view {bad_view} is {r.view_clearance[bad_view]:.2f} m from the building (--min_standoff {s:g} m)")
    k = r.closest_segment()
    if r.segment_clearance[k] - r.step / 2 < s:
        return (f"path segment {k} (of {len(r.segment_clearance)}) passes {r.segment_clearance[k]:.2f} m from the "
                f"building, sampled every {r.step:.2f} m (--min_standoff {s:g} m)")
    return None


MPU_RANGE = (1e-6, 1e3)  # metres per file unit: a micrometre to a kilometre


def check_cfg(cfg: MissionCfg) -> None:
    """``MissionError`` for the first setting that cannot be planned (before anything is loaded or written)."""
    if bool(cfg.checkpoint) == bool(cfg.policy):
        raise MissionError("give one of --checkpoint or --policy")
    lat, lon, _ = cfg.geo_origin
    if not (-90 <= lat <= 90 and -180 <= lon <= 180) or not all(map(math.isfinite, cfg.geo_origin)):
        raise MissionError(f"--geo_origin {cfg.geo_origin}: latitude must be in [-90, 90], longitude in [-180, 180], "
                           "the height finite")
    for name in ("views", "min_standoff", "speed", "greedy_candidates"):
        value = getattr(cfg, name)
        if not (value > 0 and math.isfinite(value)):
            raise MissionError(f"--{name} {value}: must be a finite number > 0")
    lo, hi = MPU_RANGE
    if cfg.meters_per_unit is not None and not lo <= cfg.meters_per_unit <= hi:
        raise MissionError(f"--meters_per_unit {cfg.meters_per_unit}: must be a number in [{lo:g}, {hi:g}] "
                           "(metres per file unit)")
    if not (cfg.hold_s >= 0 and math.isfinite(cfg.hold_s)):
        raise MissionError(f"--hold_s {cfg.hold_s}: must be a finite number >= 0")
    if not math.isfinite(cfg.heading_deg):
        raise MissionError(f"--heading_deg {cfg.heading_deg}: must be a finite number (degrees)")
    check_launch(cfg.launch)
    mesh = Path(cfg.mesh)
    if not mesh.is_file():
        raise MissionError(f"{cfg.mesh}: {'is a folder, not' if mesh.is_dir() else 'no such file; give'} a mesh file "
                           "(OBJ, PLY, STL, OFF, GLB, GLTF, USD)")


LAUNCH_RANGE_M = 10_000.0  # a launch point farther from --geo_origin is out of a drone's range: a mistaken value


def check_launch(launch: tuple[float, float] | None) -> None:
    """``MissionError`` for a ``--launch`` (east, north metres from ``--geo_origin``, not degrees) that is not finite
    or lies farther than ``LAUNCH_RANGE_M`` from the origin."""
    if launch is None:
        return
    shown = ",".join(map(str, launch))
    if not all(map(math.isfinite, launch)):
        raise MissionError(f"--launch {shown}: must be finite numbers (metres)")
    if math.hypot(*launch) > LAUNCH_RANGE_M:
        raise MissionError(f"--launch {shown}: {math.hypot(*launch) / 1e3:.3g} km from --geo_origin, farther than "
                           f"{LAUNCH_RANGE_M / 1e3:g} km (it is EAST,NORTH in metres from --geo_origin, not "
                           "latitude,longitude)")


def prepare_outputs(cfg: MissionCfg) -> None:
    """Make the ``--out`` folder and the one ``--rrd`` goes in, so that a path that cannot be written is refused
    (``MissionError``) before the planning rather than after it."""
    from gennbv_warp.cli import UsageError, check_output_file, check_output_folder
    from gennbv_warp.replay.recorder import prepare_rrd_path

    try:
        check_output_folder("--out", cfg.out)
        if cfg.rrd and not os.path.isdir(cfg.rrd):  # a folder: prepare_rrd_path says "names a folder"
            check_output_file("--rrd", cfg.rrd)
    except UsageError as err:
        raise MissionError(str(err)) from None
    try:
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise MissionError(f"--out {cfg.out}: cannot create it: {err.strerror}") from None
    if cfg.rrd:
        try:
            prepare_rrd_path(cfg.rrd)
        except ValueError as err:
            raise MissionError(f"--rrd {err}") from None


def _rows(m: Mission) -> list[dict]:
    enu = m.frame.metric_to_enu(m.metric)
    heading = m.frame.compass_heading(m.yaw)
    return [{"index": i, "x": float(m.file_xyz[i, 0]), "y": float(m.file_xyz[i, 1]), "z": float(m.file_xyz[i, 2]),
             "yaw": float(m.yaw[i]), "pitch": float(m.pitch[i]), "heading": float(heading[i]),
             "east": float(enu[i, 0]), "north": float(enu[i, 1]), "up": float(enu[i, 2]),
             "clearance_m": float(m.report.view_clearance[i]), "coverage": float(m.coverage[i]),
             "scan_coverage": float(m.scan_coverage[i]), "policy_index": int(m.policy_index[i])}
            for i in range(len(m.metric))]


def summary(m: Mission) -> dict:
    """The mission's facts for views.json: frames, order, safety and cost, coverage."""
    r, f = m.report, m.frame
    return {
        "mesh": str(m.cfg.mesh), "policy": m.policy, "checkpoint": m.cfg.checkpoint,
        "order": m.order, "views": len(m.metric), "rejected_views_dropped": m.dropped,
        "waypoints_between_views": 0 if m.via is None else int(m.via.shape[1]),
        "rejected_in_flight_order": m.rerender_rejected,
        "frame": {"up": f.up, "meters_per_unit": f.meters_per_unit, "heading_deg": f.heading_deg,
                  "fit_scale": f.fit_scale, "fit_shift": [float(v) for v in f.fit_shift],
                  "geo_origin": list(m.cfg.geo_origin),
                  "axes": "x, y, z in the file's units and axes; yaw, pitch in degrees in the z-up file frame; "
                          "heading: compass degrees; east, north, up: metres from the geo origin"},
        "launch_enu": [float(v) for v in f.metric_to_enu(m.launch)],
        "transit_height_m": float(r.waypoints[1, 2] - m.launch[2]),
        "min_standoff_m": m.cfg.min_standoff, "min_clearance_m": r.min_clearance,
        "min_view_clearance_m": float(r.view_clearance.min()), "clearance_step_m": r.step,
        "path_length_m": r.length, "speed_m_s": m.cfg.speed, "hold_s": m.cfg.hold_s,
        "flight_time_s": r.flight_time, "final_coverage": float(m.coverage[-1]),
        "final_scan_coverage": float(m.scan_coverage[-1]), "refused": m.refused,
    }


def write_mission(m: Mission, out: str | Path | None = None) -> dict[str, Path]:
    """Write views.csv, views.json, contact_sheet.png and, unless refused (or allowed anyway), mission.plan and
    mission.kml into ``out`` (default ``cfg.out``; a refused mission removes those two where an earlier run left
    them); the rerun recording too with ``cfg.rrd``. Returns {name: path}."""
    from .kml import mission_kml, write_kml
    from .plan import qgc_plan, write_plan
    from .sheet import contact_sheet

    out = Path(m.cfg.out if out is None else out)
    out.mkdir(parents=True, exist_ok=True)
    rows = _rows(m)
    files = {"views.csv": out / "views.csv", "views.json": out / "views.json"}
    # strict JSON (no NaN / Infinity tokens), made first: a value that is not a number stops before any file
    text = json.dumps({**summary(m), "view_list": rows}, indent=2, allow_nan=False) + "\n"
    with files["views.csv"].open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    files["views.json"].write_text(text)
    files["contact_sheet.png"] = contact_sheet(m.gray, m.depth, m.coverage, out / "contact_sheet.png", far=m.far,
                                               title=f"{Path(m.cfg.mesh).name}: {m.policy}, {m.order} order")
    if m.refused is None or m.cfg.allow_close:
        origin = m.cfg.geo_origin
        geo = enu_to_wgs84(m.frame.metric_to_enu(m.metric), origin)
        home = enu_to_wgs84(m.frame.metric_to_enu(m.launch), origin)
        path_geo = enu_to_wgs84(m.frame.metric_to_enu(m.report.waypoints), origin)
        rel = geo[:, 2] - home[2]
        heading = m.frame.compass_heading(m.yaw)
        transit = (path_geo[1, 2] - home[2], path_geo[2, :2], path_geo[-3, :2])
        via = None
        if m.via is not None:  # lat, lon and the height over the launch point of each move's points
            via = enu_to_wgs84(m.frame.metric_to_enu(m.via.reshape(-1, 3)), origin).reshape(m.via.shape)
            via[..., 2] -= home[2]
        plan = qgc_plan(home, transit, geo[:, :2], rel, heading, m.pitch, m.cfg.speed, m.cfg.hold_s, via)
        files["mission.plan"] = write_plan(plan, out / "mission.plan")
        files["mission.kml"] = write_kml(mission_kml(Path(m.cfg.mesh).stem, path_geo, geo, heading, m.pitch,
                                                     m.coverage), out / "mission.kml")
    else:  # refused: an earlier run's plan and KML must not stand beside this run's views
        for name in ("mission.plan", "mission.kml"):
            (out / name).unlink(missing_ok=True)
    if m.cfg.rrd:
        from .replay import record_mission

        files["rrd"] = record_mission(m, m.cfg.rrd, m.fov_deg)
    m.files = files
    return files
