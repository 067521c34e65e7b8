"""Scan missions from a building's mesh: plan the views in the simulator's box with any policy, fly them in metres.

>>> from gennbv_warp.mission import MissionCfg, plan_mission, write_mission
>>> m = plan_mission(MissionCfg("building.glb", "out", (47.3977, 8.5456, 488.0), policy="uniform_hemisphere",
...                             meters_per_unit=0.01))
>>> write_mission(m)               # into "out": views.csv, views.json, contact_sheet.png, mission.plan, mission.kml

The command line: ``python -m gennbv_warp.mission -h``. Frames and units: :mod:`gennbv_warp.mission.frames`.
"""

from .frames import MeshFrame, enu_to_wgs84, mesh_frame
from .run import Mission, MissionCfg, MissionError, plan_mission, write_mission

__all__ = ["MeshFrame", "Mission", "MissionCfg", "MissionError", "enu_to_wgs84", "mesh_frame", "plan_mission",
           "write_mission"]
