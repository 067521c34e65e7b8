"""``python -m gennbv_warp.mission``: plan a scan mission for one building mesh and write it, at the real size.

    python -m gennbv_warp.mission building.glb --checkpoint checkpoints/nbv_houses.pt \\
        --geo_origin 47.3977,8.5456,488 --units cm --out OUT/
    python -m gennbv_warp.mission building.obj --policy uniform_hemisphere --geo_origin 47.3977,8.5456,488 \\
        --min_standoff 4 --speed 3 --out OUT/

Writes OUT/views.csv, views.json, contact_sheet.png, mission.plan (QGroundControl) and mission.kml; --rrd FILE a
rerun recording. A mission that comes closer than --min_standoff metres to the building is refused (exit 2, no
.plan or .kml) unless --allow_close.
"""

from __future__ import annotations

import argparse
import re
import sys

from .frames import UNITS
from .run import MissionCfg, MissionError, check_cfg, plan_mission, prepare_outputs, write_mission


def _floats(n: int, name: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(v) for v in text.split(","))
        except ValueError:
            vals = ()
        if len(vals) != n:
            raise argparse.ArgumentTypeError(f"{name} must be {n} comma-separated numbers (got {text!r})")
        return vals

    return parse


LIST_FLAGS = ("--geo_origin", "--launch")  # the comma-list flags whose value may begin with a minus sign


def join_negative_lists(argv: list[str]) -> list[str]:
    """``--launch -30,-10`` as ``--launch=-30,-10`` for the comma-list flags: argparse reads a value that begins with
    a minus sign and is not one plain number as a flag, and refuses the flag for lack of a value."""
    out, rest = [], list(argv)
    while rest:
        arg = rest.pop(0)
        if arg == "--":  # what follows is positional
            return out + [arg] + rest
        if arg in LIST_FLAGS and rest and re.match(r"-(\.?\d|inf|nan)", rest[0], re.I):
            arg = f"{arg}={rest.pop(0)}"
        out.append(arg)
    return out


def parse_args(argv=None) -> argparse.Namespace:
    from gennbv_warp.policies import BASELINES, ORBIT_FRAME_BASELINES

    p = argparse.ArgumentParser(prog="python -m gennbv_warp.mission", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("mesh", help="the building's mesh file (OBJ, PLY, STL, OFF, GLB, GLTF, USD)")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", help="a train.py checkpoint (.pt); acts with the mean action")
    who.add_argument("--policy", choices=[b for b in BASELINES if b not in ORBIT_FRAME_BASELINES],
                     help="a baseline (planned in the box frame)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--geo_origin", required=True, type=_floats(3, "--geo_origin"), metavar="LAT,LON,ALT",
                   help="WGS84 position of the mesh file's origin: latitude, longitude (degrees) and height above mean "
                        "sea level (metres; not the GNSS ellipsoid height)")
    p.add_argument("--views", type=int, default=30, help="views the policy chooses after the first top-down one")
    p.add_argument("--up", choices=("auto", "y", "z"), default="auto", help="the file's up axis")
    units = p.add_mutually_exclusive_group()
    units.add_argument("--units", choices=list(UNITS), help="the file's length unit (default: what the file says; "
                       "USD's metersPerUnit, else metres as glTF specifies)")
    units.add_argument("--meters_per_unit", type=float, help="the file's length unit in metres")
    p.add_argument("--heading_deg", type=float, default=0.0,
                   help="compass bearing of the mesh's +y axis (z-up; a y-up file: -z): 0 puts +x east, +y north")
    p.add_argument("--launch", type=_floats(2, "--launch"), metavar="EAST,NORTH", default=None,
                   help="launch point, metres from the geo origin (default: 2 standoffs from the building on the "
                        "mesh's -y side, south at --heading_deg 0)")
    p.add_argument("--min_standoff", type=float, default=3.0, help="refuse paths closer to the building (metres)")
    p.add_argument("--allow_close", action="store_true", help="write the mission even if it comes closer")
    p.add_argument("--speed", type=float, default=5.0, help="flight speed (m/s) for the time estimate and the plan")
    p.add_argument("--hold_s", type=float, default=2.0, help="hold at each view (seconds)")
    p.add_argument("--order", choices=("auto", "policy", "shortest"), default="auto",
                   help="auto: the shortest tour for the order-free baselines, the policy's order otherwise")
    p.add_argument("--rrd", default=None, metavar="FILE", help="write a real-size rerun recording there")
    p.add_argument("--device", default="cpu", help='warp/torch device: "cpu", "cuda", "cuda:0"')
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--greedy_candidates", type=int, default=64, help="K candidate views per step for greedy")
    p.add_argument("--no_progress", action="store_true", help="no progress bar")
    return p.parse_args(join_negative_lists(sys.argv[1:] if argv is None else argv))


def config(args: argparse.Namespace) -> MissionCfg:
    mpu = UNITS[args.units] if args.units else args.meters_per_unit
    return MissionCfg(mesh=args.mesh, out=args.out, geo_origin=args.geo_origin, checkpoint=args.checkpoint,
                      policy=args.policy, views=args.views, up=args.up, meters_per_unit=mpu,
                      heading_deg=args.heading_deg, launch=args.launch, min_standoff=args.min_standoff,
                      allow_close=args.allow_close, speed=args.speed, hold_s=args.hold_s, order=args.order,
                      device=args.device, seed=args.seed, greedy_candidates=args.greedy_candidates, rrd=args.rrd,
                      progress=not args.no_progress)


def report(m) -> str:
    """The command's closing lines: what was flown, safety and cost, the files."""
    r = m.report
    lines = [f"{m.policy}: {len(m.metric)} views, {m.order} order"
             + (f", each move along its arc through {m.via.shape[1]} waypoints" if m.via is not None else "")
             + (f" ({m.dropped} rejected views dropped)" if m.dropped else "")
             + (f"; the simulator rejected {m.rerender_rejected} moves of this order (their images and coverage are "
                "the view before's)" if m.rerender_rejected else ""),
             f"coverage {100 * m.coverage[-1]:.1f} % (scanned {100 * m.scan_coverage[-1]:.1f} %)",
             f"path {r.length:.1f} m, about {r.flight_time / 60:.1f} min at {m.cfg.speed:g} m/s "
             f"({m.cfg.hold_s:g} s at each view)",
             f"closest approach {r.min_clearance:.2f} m (views: {r.view_clearance.min():.2f} m; sampled every "
             f"{r.step:.2f} m), min standoff {m.cfg.min_standoff:g} m"]
    lines += [f"wrote {p}" for p in m.files.values()]
    return "\n".join(lines)


PROG = "python -m gennbv_warp.mission"


def _main(argv) -> None:
    from gennbv_warp.cli import check_device, quiet_startup

    args = parse_args(argv)
    quiet_startup()
    check_device(args.device)
    cfg = config(args)
    check_cfg(cfg)
    prepare_outputs(cfg)  # an --out or --rrd that cannot be written is refused before the planning
    m = plan_mission(cfg)
    write_mission(m)
    print(report(m))
    if 2 * m.dropped > m.cfg.views:
        print(f"{PROG}: warning: {m.dropped} of the policy's {m.cfg.views} views were rejected (their moves came "
              f"within --min_standoff {m.cfg.min_standoff:g} m of the building) and are not flown", file=sys.stderr)
    if m.refused is not None and not m.cfg.allow_close:
        raise MissionError(f"refused: {m.refused}; no mission.plan written (--allow_close writes it)")
    if m.refused is not None:
        print(f"{PROG}: warning: {m.refused} (--allow_close)", file=sys.stderr)


def main(argv=None) -> int:
    """The command: 0 when the mission is written, 2 for a mistaken input or a refused mission (one line on stderr),
    130 on Ctrl-C."""
    from gennbv_warp.cli import run_cli

    return run_cli(_main, PROG, argv)


if __name__ == "__main__":
    sys.exit(main())
