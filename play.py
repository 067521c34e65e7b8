"""Evaluate an NBV policy (a checkpoint or a baseline) with the paper's metrics, batched over scenes.

    python play.py --policy uniform_hemisphere                        # houses-test, 30 views, paper-style table
    python play.py --checkpoint logs/nbv_houses/<run>/model_1500.pt --json eval.json --plot curves.png
    python play.py --policy greedy --scenes path/to/meshes --views 20 --rrd episode.rrd --record_envs 0 3

Every (scene, episode) pair is one env of one simulator. An episode is the fixed top-down first view (not counted)
and then exactly ``--views`` views chosen by the policy; checkpoint policies act with their mean action.
Metrics: Mean AUC (mean of the coverage curve), FCR (its last value), both for the CR of the occupancy grid (the
paper's text) and for the CR of the scanned cells ("scan": GenNBV's released code), accuracy (chamfer distance in cm,
see gennbv_warp/metrics.py), surface coverage and collisions (rejected moves) per episode.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings

from gennbv_warp.cli import warning_line  # noqa: F401  (play.warning_line: the project's warnings as one line)


def parse_args(argv=None) -> argparse.Namespace:
    from gennbv_warp.cli import HelpFormatter, add_res_arg, add_up_arg
    from gennbv_warp.policies import BASELINES, add_policy_args

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", help="a train.py checkpoint (.pt), or a run folder (its newest model); acts with "
                     "the mean action")
    who.add_argument("--policy", choices=list(BASELINES), help="a baseline")
    p.add_argument("--task", default=None, help="task registry key (default: the checkpoint's task, or nbv_houses)")
    p.add_argument("--scenes", default="houses-test", help="a split name (houses-test, shapes-test, ...) or a folder "
                   "of meshes")
    p.add_argument("--num_scenes", type=int, default=None, help="use the first N scenes (default: all of the split)")
    add_up_arg(p)
    p.add_argument("--views", type=int, default=30, help="view budget per episode (the paper: 30 houses, 20 omni)")
    p.add_argument("--episodes", type=int, default=1, help="episodes per scene (run as scenes x episodes envs)")
    p.add_argument("--device", default="cpu", help='warp/torch device: "cpu", "cuda", "cuda:0"')
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, metavar="FILE", help="write the per-scene and mean metrics there")
    rec = p.add_mutually_exclusive_group()
    rec.add_argument("--rrd", default=None, metavar="FILE", help="write a rerun recording there")
    rec.add_argument("--spawn", action="store_true", help="open the rerun viewer and stream the recording")
    p.add_argument("--serve", action="store_true", help="then serve the recording (--rrd, or a temporary file) in "
                   "rerun's web viewer on 127.0.0.1, for machines without a display; Ctrl-C stops it")
    p.add_argument("--record_envs", type=int, nargs="+", default=None,
                   help="envs logged to rerun, with --rrd, --spawn or --serve (default: 0)")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="write the coverage-vs-views curve there")
    p.add_argument("--compare", nargs="+", default=[], metavar="JSON",
                   help="earlier --json outputs whose curves join this one in --plot (needs --plot)")
    p.add_argument("--greedy_candidates", type=int, default=64,
                   help="K candidate views per step for --policy greedy and info_gain")
    p.add_argument("--frame_of", default=None, metavar="CHECKPOINT",
                   help="with --policy greedy_orbit: move in this checkpoint's action frame (its orbit step and arc "
                        "points), the oracle over the moves that policy can make")
    add_res_arg(p)
    add_policy_args(p)
    p.add_argument("--accuracy_voxel", type=float, default=0.05, help="voxel (m) of the scanned cloud for accuracy")
    p.add_argument("--no_progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def checkpoint_frame(path: str, policy, device: str) -> tuple[dict, str]:
    """(task config, task name) of the checkpoint at ``path``, for an orbit-frame baseline to move in its action
    frame (``--frame_of``); ``UsageError`` for a baseline that places absolute poses, or a checkpoint not in the
    orbit frame."""
    from gennbv_warp.cli import UsageError
    from gennbv_warp.evaluate import load_learned, planner_frame

    if planner_frame(policy) != "orbit":
        raise UsageError(f"--frame_of: {policy.name} places absolute poses in the box; only the orbit-frame "
                         "baselines (greedy_orbit) move in a checkpoint's frame")
    _, ref = load_learned(path, device)
    mode = (ref.task_cfg.get("actions") or {}).get("mode")
    if mode != "orbit":
        raise UsageError(f"--frame_of {path}: that checkpoint acts in the {mode!r} frame, not the orbit frame")
    return ref.task_cfg, ref.task_name


def check_outputs(args: argparse.Namespace) -> None:
    """The output files (``--json``, ``--plot`` and the file it writes, ``--rrd``) and ``--serve``'s ports checked
    before anything is evaluated, and ``--record_envs`` refused where nothing is recorded."""
    from gennbv_warp.cli import UsageError, check_distinct_outputs, check_output_file, image_path

    if args.record_envs is not None and not (args.rrd or args.spawn or args.serve):
        raise UsageError("--record_envs goes with --rrd, --spawn or --serve: without one nothing is recorded")
    if args.compare and not args.plot:
        raise UsageError("--compare goes with --plot FILE.png: the compared curves are drawn there, beside this run's")
    for flag in ("json", "plot", "rrd"):
        if getattr(args, flag):
            check_output_file(f"--{flag}", getattr(args, flag))
    if args.plot:
        try:
            written = image_path(args.plot)
        except ValueError as err:
            raise UsageError(f"--plot {err}") from None
        check_output_file("--plot", written)
        check_distinct_outputs(json=args.json, rrd=args.rrd, plot=written)
    else:
        check_distinct_outputs(json=args.json, rrd=args.rrd)
    if args.serve:
        from gennbv_warp.replay.serve import ServeError, check_ports

        try:
            check_ports()
        except ServeError as err:
            raise UsageError(f"--serve: {err} (write FILE with --rrd FILE, without --serve)") from None


def load_compared(paths: list[str]) -> list[tuple]:
    """(label, curve, scanned curve) of each ``--compare`` JSON, read before anything is evaluated: ``UsageError``
    naming the file for one that is missing, unreadable, not JSON or not a ``--json`` record."""
    from gennbv_warp.cli import UsageError
    from gennbv_warp.evaluate import curves_of, read_result_json

    missing = [p for p in paths if not os.path.isfile(p)]
    if missing:
        raise UsageError(f"--compare {missing[0]}: no such file")
    return [curves_of(read_result_json(p, "--compare")) for p in paths]


def plot_with_compared(args: argparse.Namespace, result, loaded: list[tuple]) -> str:
    """``--plot``: this run's curves and those of the ``--compare`` JSONs (``loaded``: :func:`load_compared`), one
    line each; curves that share a label (two ``random`` runs, say) get distinct ones (``random #2``), with one
    warning line saying which is which."""
    from gennbv_warp.evaluate import distinct, plot_curves, result_label

    labels = [name for name, _, _ in loaded] + [result_label(result)]
    shown = distinct(labels)
    if shown != labels:
        sources = [*args.compare, "this run"]
        pairs = ", ".join(f"{src} as '{new}'" for src, old, new in zip(sources, labels, shown) if labels.count(old) > 1)
        print(f"warning: --plot: curves share a label; drawn as {pairs}", file=sys.stderr)
    curves = dict(zip(shown, [c for _, c, _ in loaded] + [result.mean_curve()]))
    scans = dict(zip(shown, [c for _, _, c in loaded] + [result.mean_curve("scan_coverage_curve")]))
    if any(c is None for c in scans.values()):  # a compared JSON from before the scanned CR: one panel
        scans = None
    return plot_curves(curves, args.plot, title=f"{args.scenes}, {args.views} views", scan_curves=scans)


def main(argv=None) -> dict:
    args = parse_args(argv)
    from gennbv_warp.cli import UsageError, check_device, check_task, quiet_startup, require_at_least

    require_at_least(args, 1, "views", "episodes", "num_scenes", "greedy_candidates", "res")
    if args.serve and args.spawn:
        raise UsageError("--serve and --spawn exclude each other")
    compared = load_compared(args.compare)
    if not args.accuracy_voxel > 0:
        raise UsageError(f"--accuracy_voxel {args.accuracy_voxel}: must be > 0")
    if args.frame_of and args.checkpoint:
        raise UsageError("--frame_of goes with --policy greedy_orbit: a --checkpoint acts in its own frame")
    if args.checkpoint and not os.path.exists(args.checkpoint):
        raise UsageError(f"--checkpoint {args.checkpoint}: no such file or folder")
    t0 = time.perf_counter()
    quiet_startup()
    check_device(args.device)
    check_task(args.task)
    check_outputs(args)

    from gennbv_warp.evaluate import build_eval_task, evaluate, format_table, planner_frame, write_json
    from gennbv_warp.tasks import set_seed
    from gennbv_warp.policies import cli_policy
    from gennbv_warp.scenes import load_scenes

    set_seed(args.seed)
    task_cfg, task = None, args.task
    if args.checkpoint:
        from gennbv_warp.evaluate import load_learned

        path, policy = load_learned(args.checkpoint, args.device, args.res)
        if path != args.checkpoint:
            print(f"Checkpoint: {path} (the newest in the folder)")
        args.checkpoint = path
        task_cfg, task = policy.task_cfg, args.task or policy.task_name
    else:
        policy = cli_policy(args.policy, args)
        if args.frame_of:
            task_cfg, ref_task = checkpoint_frame(args.frame_of, policy, args.device)
            task = args.task or ref_task

    scenes = load_scenes(args.scenes, count=args.num_scenes, up=args.up)
    env = build_eval_task(scenes, args.views, args.episodes, task, args.device, task_cfg=task_cfg,
                          res=None if args.checkpoint else args.res, frame=planner_frame(policy) or "box")
    recorder = None
    if args.serve:
        args.rrd = args.rrd or os.path.join(tempfile.mkdtemp(prefix="gennbv_replay_"), "episode.rrd")
    if args.rrd or args.spawn:
        from gennbv_warp.replay import ReplayRecorder

        recorder = ReplayRecorder(env.sim, scenes, env_ids=args.record_envs or [0], path=args.rrd, spawn=args.spawn)
    t_setup = time.perf_counter() - t0

    result = evaluate(env, policy, args.views, recorder=recorder, progress=not args.no_progress,
                      accuracy_voxel=args.accuracy_voxel, checkpoint=args.checkpoint)
    if args.frame_of:
        result.extra["frame_of"] = args.frame_of
    if recorder is not None:
        recorder.close()
    print(format_table(result))
    if result.nonfinite_counts().any():
        print(f"warning: {int(result.nonfinite_counts().sum())} of {result.curves.size} actions were not finite "
              "(NaN or inf; see the non-finite column): the policy is broken, and these numbers describe a camera "
              "that did not follow it", file=sys.stderr)
    print(f"time: {t_setup:.1f} s setup (scenes, simulator), {result.seconds:.1f} s evaluation "
          f"({env.num_envs} envs x {args.views} views)")

    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    if args.plot:
        written = plot_with_compared(args, result, compared)
        print(f"wrote {written}")
    if args.rrd:
        print(f"wrote {args.rrd} (open with: rerun {args.rrd}; without a display: rerun --serve-web {args.rrd})")
    if args.serve:
        from gennbv_warp.replay import serve_web

        serve_web(args.rrd)
    return result.to_json()


if __name__ == "__main__":
    from gennbv_warp.cli import run_cli

    warnings.formatwarning = warning_line  # the command line's own: one line a warning
    sys.exit(run_cli(main, "play.py"))
