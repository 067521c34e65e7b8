"""QGroundControl ``.plan`` files (JSON, QGC's documented plan format, version 1; mission version 2).

The mission: a take-off at the launch point to the transit altitude, a ``MAV_CMD_DO_CHANGE_SPEED`` to the ground
speed and a waypoint above the first view, then per view a ``MAV_CMD_NAV_WAYPOINT`` (hold, yaw = the view's compass
heading), with the pass-through waypoints of a move along an arc before it, then a waypoint above the last view at the
transit altitude and a return to launch. Each view's ``MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW`` (its pitch, gimbal yaw 0 =
straight ahead) comes before the move to it, right after the previous view's waypoint (the first's after the
take-off): PX4 and ArduPilot run a DO_* item as the mission leaves the navigation item before it, after its hold, so
the gimbal turns during the move and holds the view's pitch at the view. Positions are WGS84 with altitudes relative
to the launch point (``MAV_FRAME_GLOBAL_RELATIVE_ALT``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
ALTITUDE_MODE_RELATIVE = 1  # QGC's AltitudeMode: relative to the launch point
SPEED_TYPE_GROUND = 1  # MAV_CMD_DO_CHANGE_SPEED's param 1


def _item(seq: int, command: int, frame: int, params: list) -> dict:
    params = [None if (p is None or (isinstance(p, float) and not math.isfinite(p))) else p for p in params]
    return {"autoContinue": True, "command": command, "doJumpId": seq, "frame": frame, "params": params,
            "type": "SimpleItem"}


def _nav_item(seq: int, command: int, params: list, alt: float) -> dict:
    return {**_item(seq, command, MAV_FRAME_GLOBAL_RELATIVE_ALT, params), "AMSLAltAboveTerrain": None,
            "Altitude": alt, "AltitudeMode": ALTITUDE_MODE_RELATIVE}


def _gimbal_item(seq: int, pitch: float) -> dict:
    # pitch, yaw (deg; yaw relative to the vehicle), pitch rate, yaw rate (NaN: none), flags, -, gimbal id
    return _item(seq, MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, MAV_FRAME_MISSION, [float(pitch), 0.0, None, None, 0, 0, 0])


def qgc_plan(home: np.ndarray, transit: tuple, views_geo: np.ndarray, views_rel_alt: np.ndarray,
             headings: np.ndarray, pitches: np.ndarray, speed: float, hold_s: float,
             via: np.ndarray | None = None) -> dict:
    """The plan as a dict.

    Args:
        home: launch point (lat, lon degrees, AMSL metres): ``plannedHomePosition``.
        transit: (altitude above the launch point, (lat, lon) above the first view, (lat, lon) above the last view):
            the take-off climbs to that altitude and flies level to above the first view; after the last view the
            vehicle climbs back to it before the return to launch.
        views_geo: [V, 2] lat, lon of the views; views_rel_alt: [V] their altitude above the launch point.
        headings: [V] compass headings (degrees, clockwise from north); pitches: [V] camera pitch (degrees, < 0 down).
        speed: the ground speed set after the take-off (and QGC's cruise and hover speed), m/s. hold_s: hold time
            at each view, seconds.
        via: [V, M, 3] lat, lon and altitude above the launch point of the points each move flies through on its
            way to its view (moves along arcs), or None (straight legs): a pass-through waypoint each (no hold, no
            yaw: PX4's default MPC_YAW_MODE 0 turns toward the next waypoint), before views 1 .. V - 1 (the first
            view is reached from the transit).
    """
    lat0, lon0 = float(home[0]), float(home[1])
    alt, first, last = float(transit[0]), transit[1], transit[2]
    items = [_nav_item(1, MAV_CMD_NAV_TAKEOFF, [0, 0, 0, None, lat0, lon0, alt], alt),
             # the vehicle's speed: QGC's cruiseSpeed / hoverSpeed below only feed its own time estimates
             _item(2, MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, [SPEED_TYPE_GROUND, float(speed), -1, 0, 0, 0, 0]),
             _gimbal_item(3, pitches[0]),
             _nav_item(4, MAV_CMD_NAV_WAYPOINT, [0, 0, 0, None, float(first[0]), float(first[1]), alt], alt)]
    for v, ((lat, lon), a, yaw) in enumerate(zip(views_geo, views_rel_alt, headings)):
        if v:  # this view's pitch, set as the vehicle leaves the previous view
            items.append(_gimbal_item(len(items) + 1, pitches[v]))
        for p_lat, p_lon, p_alt in (via[v] if via is not None and v else ()):
            items.append(_nav_item(len(items) + 1, MAV_CMD_NAV_WAYPOINT,
                                   [0, 0, 0, None, float(p_lat), float(p_lon), float(p_alt)], float(p_alt)))
        items.append(_nav_item(len(items) + 1, MAV_CMD_NAV_WAYPOINT,
                               [float(hold_s), 0, 0, float(yaw), float(lat), float(lon), float(a)], float(a)))
    items.append(_nav_item(len(items) + 1, MAV_CMD_NAV_WAYPOINT,
                           [0, 0, 0, None, float(last[0]), float(last[1]), alt], alt))
    items.append(_item(len(items) + 1, MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_FRAME_MISSION, [0, 0, 0, 0, 0, 0, 0]))
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": float(speed),
            "firmwareType": MAV_AUTOPILOT_PX4,
            "globalPlanAltitudeMode": ALTITUDE_MODE_RELATIVE,
            "hoverSpeed": float(speed),
            "items": items,
            "plannedHomePosition": [lat0, lon0, float(home[2])],
            "vehicleType": MAV_TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def write_plan(plan: dict, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps(plan, indent=2, allow_nan=False) + "\n")
    return path
