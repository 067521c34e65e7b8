"""Command line for the scene library: ``python -m gennbv_warp.scenes {preview,export,info}``.

  preview  contact sheet PNG of N scenes (16 by default) from a split or a folder (what the policy trains on)
  export   write scene meshes (.obj / .ply / .glb / .usd / .usda / .usdc) with their albedo
  info     triangles, fitted and raw sizes, samples, voxel and ground-truth counts and kind per scene
export and info take every scene of the split (its default count), folder or file unless --num says otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ..cli import UsageError, file_in_the_way
from .ground_truth import grid_surface_voxels
from .export import EXPORT_FORMATS, export_scene
from .fitting import DEFAULT_FIT
from .loaders import load_scenes
from .readers import SceneError
from .splits import SPLITS


PROG = "python -m gennbv_warp.scenes"
DEFAULT_SPLIT = "houses-train"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Preview, export and inspect gennbv-warp scenes: procedural splits "
        f"({', '.join(SPLITS)}), a folder of meshes, or one mesh file.",
    )
    sub = p.add_subparsers(dest="cmd", required=True)

    def common(sp: argparse.ArgumentParser, num: int | None) -> None:
        sp.add_argument("spec", nargs="?", help="split name, folder or mesh file (default: --split)")
        sp.add_argument("--split", default=None,
                        help=f"split name, folder or mesh file (default: {DEFAULT_SPLIT}); or give it as the "
                             "positional, not both")
        sp.add_argument("--num", "-n", type=int, default=num,
                        help=f"number of scenes (default: {num or 'the whole split, folder or file'})")
        sp.add_argument("--fit", type=float, nargs=3, default=list(DEFAULT_FIT), metavar=("X", "Y", "Z"),
                        help="target box in metres (default: 15 15 8)")
        sp.add_argument("--no-fit", action="store_true", help="keep each mesh's own size (only recentre)")
        sp.add_argument("--up", choices=("auto", "y", "z"), default="auto", help="up axis of mesh files")
        sp.add_argument("--samples", type=int, default=100_000, help="ground-truth surface samples per scene")
        sp.add_argument("--fine-voxel", type=float, default=0.25, help="fine ground-truth voxel edge, m (<= 0.25)")
        sp.add_argument("--no-cache", action="store_true", help="do not read or write the scene cache")
        sp.add_argument("--workers", "-j", type=int, default=None,
                        help="processes that preprocess cache misses (default: one per CPU above 8 misses, else 1)")

    pv = sub.add_parser("preview", help="render a contact sheet PNG (16 tiles unless --num)")
    common(pv, 16)
    pv.add_argument("--out", "-o", default="scenes.png",
                    help="image file (default: %(default)s); a name without a suffix gets .png, an existing folder "
                         "(or a path ending in /) gets scenes.png inside it, and any other suffix must be a format "
                         "matplotlib writes (png, jpg, pdf, svg, ...); an existing file is overwritten")
    pv.add_argument("--cols", type=int, default=None,
                    help="tiles per row, >= 1 (default: about the square root of --num)")
    pv.add_argument("--elev", type=float, default=28.0, help="view elevation, degrees")
    pv.add_argument("--azim", type=float, default=-58.0, help="view azimuth, degrees")

    ex = sub.add_parser("export", help="write meshes")
    common(ex, None)
    ex.add_argument("--out", "-o", default="scenes_export",
                    help="output folder, made if missing; files of the same names in it are overwritten "
                         "(default: %(default)s)")
    ex.add_argument("--format", "-f", default="obj", choices=[s[1:] for s in EXPORT_FORMATS])

    inf = sub.add_parser("info", help="print triangles, sizes and ground-truth counts")
    common(inf, None)
    inf.add_argument("--grid-res", type=int, default=20, help="coarse grid cells per axis, >= 1")
    inf.add_argument("--grid-box", type=float, nargs=3, default=(20.0, 20.0, 10.0), metavar=("X", "Y", "Z"),
                     help="coarse grid box in metres, each > 0: X by Y centred in x, y, from z = 0 to Z "
                          "(default: the simulator's grid, 20 20 10)")
    inf.add_argument("--json", action="store_true", help="one JSON object per scene instead of a table")
    return p


def _load(args) -> list:
    return load_scenes(
        args.spec or args.split,
        count=args.num,
        fit=None if args.no_fit else tuple(args.fit),
        num_samples=args.samples,
        fine_voxel_size=args.fine_voxel,
        cache=not args.no_cache,
        up=args.up,
        workers=args.workers,
    )


def _describe(meta: dict) -> str:
    if meta.get("generator") == "house":
        det = ",".join(k for k, v in meta.get("details", {}).items() if v)
        return f"{meta['footprint']} {'/'.join(meta['roofs'])} {det}".strip()
    if meta.get("generator") == "shape":
        return meta["kind"]
    return meta.get("dataset", "")


def _info(scenes: list, args) -> None:
    box = np.array(args.grid_box)
    lo, hi = np.array([-box[0] / 2, -box[1] / 2, 0.0]), np.array([box[0] / 2, box[1] / 2, box[2]])
    rows = []
    for s in scenes:
        ext = np.ptp(s.vertices, axis=0)
        grid = len(grid_surface_voxels(s.surface_points, lo, hi, args.grid_res))
        rows.append({
            "name": s.name, "triangles": s.num_triangles, "bodies": s.meta.get("bodies"),
            "size_m": [round(float(e), 2) for e in ext],
            "raw_size_m": s.meta.get("raw_size_m") or s.meta.get("raw_size"),
            "samples": len(s.surface_points), "fine_voxels": len(s.fine_voxels), "fine_voxel_m": s.fine_voxel_size,
            "grid_voxels": grid, "hidden_surface_share": s.meta.get("hidden_surface_share"),
            "kind": _describe(s.meta), "source": s.source,
        })
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return
    w = max(len(r["name"]) for r in rows)
    print(f"{'name':<{w}}  {'tris':>6}  {'size x*y*z (m)':>17}  {'raw (m)':>17}  {'samples':>8}  "
          f"{'fine vox':>8}  {f'grid {args.grid_res}^3':>9}  {'hidden':>6}  kind")
    for r in rows:
        raw = "x".join(f"{e:.1f}" for e in r["raw_size_m"]) if r["raw_size_m"] else "-"
        hidden = "-" if r["hidden_surface_share"] is None else f"{100 * r['hidden_surface_share']:.0f}%"
        print(f"{r['name']:<{w}}  {r['triangles']:>6}  {'x'.join(f'{e:.1f}' for e in r['size_m']):>17}  {raw:>17}  "
              f"{r['samples']:>8}  {r['fine_voxels']:>8}  {r['grid_voxels']:>9}  {hidden:>6}  {r['kind']}")
    tris = np.array([r["triangles"] for r in rows])
    print(f"{len(rows)} scenes: {tris.sum()} triangles (mean {tris.mean():.0f}), fine voxels of "
          f"{rows[0]['fine_voxel_m']} m, grid over {box[0]:g}x{box[1]:g}x{box[2]:g} m at {args.grid_res}^3")


def _check_folder(folder: Path, option: str) -> None:
    """``UsageError`` where ``folder`` (to be made if missing) is a file, or the nearest of its parents that exists
    is."""
    above = file_in_the_way(str(folder))
    if above is not None:
        raise UsageError(f"{option} {folder}: {'it' if above == str(folder) else above} is a file, not a folder")


def _check_common(args) -> None:
    """``UsageError`` naming the flag for the options every command shares (the loader's own errors would name its
    parameters), and for scenes given twice (the positional and another ``--split``); ``args.spec`` gets what is
    loaded."""
    if args.spec is not None and args.split is not None and args.spec != args.split:
        raise UsageError(f"{args.spec} and --split {args.split}: give the scenes once (the positional or --split)")
    args.spec = args.spec or args.split or DEFAULT_SPLIT
    for flag, value, low in (("--num", args.num, 1), ("--samples", args.samples, 1), ("--workers", args.workers, 1)):
        if value is not None and value < low:
            raise UsageError(f"{flag} {value}: must be >= {low}")
    if not (np.isfinite(args.fine_voxel) and 0 < args.fine_voxel <= 0.25):
        raise UsageError(f"--fine-voxel {args.fine_voxel:g}: must be in (0, 0.25] metres")
    if not args.no_fit and not all(np.isfinite(e) and e > 0 for e in args.fit):
        raise UsageError(f"--fit {' '.join(f'{e:g}' for e in args.fit)}: each extent must be a positive number of "
                         "metres (or --no-fit)")


def _check_args(args) -> None:
    """Refuse, before any scene is loaded, what would fail after the slow work or print nonsense; give preview's
    ``--out`` the path it will be written to."""
    _check_common(args)
    if args.cmd == "preview":
        from .preview import sheet_path

        if args.cols is not None and args.cols < 1:
            raise UsageError(f"--cols {args.cols}: must be >= 1")
        for flag, angle in (("--elev", args.elev), ("--azim", args.azim)):
            if not np.isfinite(angle):
                raise UsageError(f"{flag} {angle}: must be a finite number of degrees")
        try:
            args.out = sheet_path(args.out)
        except ValueError as e:
            raise UsageError(f"--out {e}") from None
    elif args.cmd == "export":
        _check_folder(Path(args.out), "--out")
    else:
        if args.grid_res < 1:
            raise UsageError(f"--grid-res {args.grid_res}: must be >= 1")
        if not all(np.isfinite(e) and e > 0 for e in args.grid_box):
            box = " ".join(f"{e:g}" for e in args.grid_box)
            raise UsageError(f"--grid-box {box}: each extent must be a positive number of metres")


def _file_names(names: list[str]) -> list[str]:
    """File stems for scene names, '/' made '_', unique (case-insensitively): a clash gets ``_2``, ``_3``, ..."""
    taken, out = set(), []
    for name in names:
        base = stem = name.replace("/", "_")
        k = 1
        while stem.casefold() in taken:
            k += 1
            stem = f"{base}_{k}"
        taken.add(stem.casefold())
        out.append(stem)
    return out


def _run(args) -> None:
    _check_args(args)
    scenes = _load(args)
    if not scenes:
        raise UsageError(f"{args.spec or args.split}: no scenes")
    if args.cmd == "preview":
        from .preview import contact_sheet

        out = contact_sheet(scenes, args.out, cols=args.cols, elev=args.elev, azim=args.azim)
        print(f"wrote {out} ({len(scenes)} scenes)")
    elif args.cmd == "export":
        folder = Path(args.out)
        names = _file_names([s.name for s in scenes])
        for s, name in zip(scenes, names):
            export_scene(s, folder / f"{name}.{args.format}")
        renamed = sum(n != s.name.replace("/", "_") for s, n in zip(scenes, names))
        note = f" ({renamed} renamed with a numeric suffix: their names clash once '/' becomes '_')" if renamed else ""
        print(f"wrote {len(set(names))} .{args.format} files to {folder}{note}")
    else:
        _info(scenes, args)


def main(argv: list[str] | None = None) -> int:
    """Exit code 2 with one line ``<prog>: error: <input>: <reason>`` for the project's errors (``UsageError`` is a
    ValueError; the classes of ``cli.project_errors`` less ``CheckpointError``, whose import costs torch and which
    no scenes command raises), and for an output path the system cannot write (OSError)."""
    args = _parser().parse_args(argv)
    try:
        _run(args)
    except (SceneError, ValueError, KeyError, OSError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"{PROG}: error: {msg}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
