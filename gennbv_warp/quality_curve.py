"""Quality against training time: every snapshot of one run scored on a validation split, or on a validation
mixture of several, plotted against the wall-clock minutes since ``train.py`` started; the best snapshot there
(scanned Mean AUC, over a mixture its weighted mean) is then scored once on each test split.

    python -m gennbv_warp.quality_curve RUN_DIR [--scenes houses-val] [--views 30] [--test houses-test]
                                        [--out OUT_DIR] [--device cpu] [--num_scenes N] [--from_iteration I]
    python -m gennbv_warp.quality_curve RUN_DIR --scenes houses-val,structures-val,zeroad-val \
                                        --test houses-test,structures-test,zeroad-test
    python -m gennbv_warp.quality_curve --compare LABEL=quality.json [--compare ...] --out OUT_DIR

``--scenes`` is a split or mesh folder, or a mixture of them as train.py takes it (``name:weight,...``; without
weights, equal ones). Writes ``OUT_DIR/quality.json`` (a row per snapshot: iterations, env-steps, minutes, the
validation metrics, over a mixture their weighted means with each split's own under ``splits``; the test results of
the picked snapshot; how the run trained and the device that scored it) and ``OUT_DIR/quality.png`` (scanned and
occupancy Mean AUC and FCR against minutes, the paper's 91.19 / 98.26 % dashed). Snapshots are the run's
``model_<iterations>.pt`` (``save_interval``); a checkpoint written without a wall-clock time (before it was
recorded) is placed by iterations only. ``--compare``
draws several runs' ``quality.json`` curves in one figure (``OUT_DIR/compare.png``), e.g. two settings' runs.
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Sequence

from tqdm import tqdm

from gennbv_warp.checkpoint import CheckpointError, MODEL_FILE_RE

PAPER_AUC, PAPER_FCR = 91.19, 98.26  # GenNBV on Houses3K (CVPR 2024, Table 1), the time-to-quality target


def run_snapshots(run_dir: str) -> list[tuple[int, str]]:
    """(iterations, path) of every ``model_<it>.pt`` in ``run_dir``, by iterations; ``CheckpointError`` if none."""
    if not os.path.isdir(run_dir):
        raise CheckpointError(f"{run_dir}: no such run folder")
    found = sorted((int(m.group(1)), os.path.join(run_dir, m.group(0)))
                   for m in map(MODEL_FILE_RE.match, os.listdir(run_dir)) if m)
    if not found:
        raise CheckpointError(f"{run_dir}: no model_<it>.pt snapshot in it")
    return found


def score(path: str, scenes, views: int, device: str) -> tuple[dict, dict]:
    """The mean metrics (``EvalResult.mean``, fractions) of the checkpoint at ``path`` on ``scenes``, and the infos
    the checkpoint records (``env_steps``, ``wall_seconds`` where it has them)."""
    from gennbv_warp.evaluate import build_eval_task, evaluate, load_learned

    _, policy = load_learned(path, device)
    env = build_eval_task(scenes, views, 1, policy.task_name, device, task_cfg=policy.task_cfg)
    return evaluate(env, policy, views, progress=False, checkpoint=path).mean(), policy.infos


def validation_mixture(spec: str) -> list[tuple[str, float]]:
    """``--scenes``: [(split or folder, weight)], the weights normalised; several entries without weights weigh the
    same. ``SceneError`` naming a bad entry (``tasks.mixture.parse_mixture``)."""
    from gennbv_warp.tasks.mixture import parse_mixture

    entries = [e.strip() for e in str(spec).split(",")]
    if len(entries) > 1 and not any(":" in e for e in entries):
        spec = ",".join(f"{e}:1" for e in entries)
    return parse_mixture(spec)


def mixture_mean(by_split: dict[str, dict], weights: dict[str, float]) -> dict:
    """The weighted mean of each metric the splits all report (a single split: its own metrics)."""
    first = next(iter(by_split.values()))
    keys = [k for k in first if all(isinstance(m.get(k), (int, float)) for m in by_split.values())]
    return {k: sum(weights[s] * m[k] for s, m in by_split.items()) for k in keys}


def quality_rows(snapshots: Sequence[tuple[int, str]], splits: dict[str, list], weights: dict[str, float], views: int,
                 device: str) -> tuple[list[dict], dict]:
    """One row per snapshot: iterations, env-steps, minutes (None if unrecorded), its metrics over the ``splits``
    ({name: scenes}) weighted by ``weights`` and, under ``splits``, each split's own; and the run's training settings
    (``training_settings`` of the last snapshot)."""
    rows, infos = [], {}
    for it, path in tqdm(snapshots, desc="scoring snapshots", unit="snapshot"):
        by_split = {}
        for name, scenes in splits.items():
            by_split[name], infos = score(path, scenes, views, device)
        seconds = infos.get("wall_seconds")
        rows.append({"iterations": it, "checkpoint": path, "env_steps": infos.get("env_steps"),
                     "minutes": None if seconds is None else seconds / 60.0, **mixture_mean(by_split, weights),
                     "splits": by_split})
    return rows, training_settings(infos)


def training_settings(infos: dict) -> dict:
    """What a reader of the curve needs to know of how the run trained, from a checkpoint's infos: envs, scenes,
    action frame, gamma and the PPO update (rollout steps, epochs, mini-batches)."""
    task, train = infos.get("task_cfg") or {}, infos.get("train_cfg") or {}
    algorithm = train.get("algorithm") or {}
    return {"task": infos.get("task"), "num_envs": (task.get("env") or {}).get("num_envs"),
            "scenes": (task.get("scenes") or {}).get("spec"), "actions_mode": (task.get("actions") or {}).get("mode"),
            "gamma": algorithm.get("gamma"), "num_steps_per_env": train.get("num_steps_per_env"),
            "num_learning_epochs": algorithm.get("num_learning_epochs"),
            "num_mini_batches": algorithm.get("num_mini_batches")}


def plot_quality(runs: dict[str, Sequence[dict]], path: str, title: str) -> None:
    """Mean AUC and FCR against minutes (iterations where a row has none), one line per run: the scanned CR solid,
    and for a single run its occupancy CR dotted too."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    timed = all(r["minutes"] is not None for rows in runs.values() for r in rows)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=120)
    for ax, (scan, occ, target, name) in zip(axes, (("scan_auc", "auc", PAPER_AUC, "Mean AUC"),
                                                     ("scan_final_coverage", "final_coverage", PAPER_FCR, "FCR"))):
        for label, rows in runs.items():
            x = [r["minutes"] if timed else r["iterations"] for r in rows]
            ax.plot(x, [100 * r[scan] for r in rows], marker="o", markersize=3, label=f"{label}, scanned CR")
            if len(runs) == 1:
                ax.plot(x, [100 * r[occ] for r in rows], marker=".", linestyle=":", label=f"{label}, occupancy CR")
        ax.axhline(target, color="grey", linestyle="--", linewidth=1, label=f"GenNBV (paper) {target}")
        ax.set_xlabel("wall-clock minutes since train.py started" if timed else "iterations")
        ax.set_ylabel(f"{name} (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        ax.set_title(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def scoring_device(device: str) -> str:
    """The card (or "cpu") the snapshots are scored on, by name."""
    import torch

    return torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else "cpu"


def output_folder(path: str) -> str:
    """Create the folder ``path`` (where it is not one yet) and return it; ``UsageError`` naming it where it cannot be
    (a file there, no permission), before any snapshot is scored."""
    from gennbv_warp.cli import UsageError

    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        raise UsageError(f"{path}: cannot be the output folder ({err.strerror or err})") from err
    return path


def load_compared(items: Sequence[str]) -> dict[str, dict]:
    """``LABEL=quality.json`` items -> {label: the report}; ``UsageError`` naming a bad item."""
    from gennbv_warp.cli import UsageError

    reports = {}
    for item in items:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise UsageError(f"--compare {item}: expected LABEL=PATH/quality.json")
        try:
            with open(path) as f:
                report = json.load(f)
        except (OSError, ValueError) as err:
            raise UsageError(f"--compare {item}: cannot read it ({err})") from err
        if not isinstance(report, dict) or {"rows", "scenes", "views"} - set(report):
            raise UsageError(f"--compare {item}: not a quality_curve quality.json (it needs rows, scenes and views)")
        reports[label] = report
    return reports


def main(argv: Sequence[str] | None = None) -> dict:
    from gennbv_warp.cli import HelpFormatter, UsageError, check_device, quiet_startup, require_at_least
    from gennbv_warp.tasks import set_seed
    from gennbv_warp.scenes import load_scenes

    p = argparse.ArgumentParser(prog="python -m gennbv_warp.quality_curve", description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("run_dir", nargs="?", help="a train.py run folder (its model_<it>.pt snapshots)")
    p.add_argument("--scenes", default="houses-val",
                   help="the split (or mesh folder) every snapshot is scored on, or a validation mixture of them "
                        "(a,b,c or a:w,b:w: picked by the weighted mean)")
    p.add_argument("--num_scenes", type=int, default=None,
                   help="the first N scenes of each validation split (default: all; --test splits are scored whole)")
    p.add_argument("--views", type=int, default=30)
    p.add_argument("--from_iteration", type=int, default=0, metavar="I", help="score only snapshots from I on")
    p.add_argument("--test", default=None, help="test splits to score the best snapshot on, once each (a,b,c)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="output folder (default: RUN_DIR/quality)")
    p.add_argument("--compare", action="append", metavar="LABEL=JSON",
                   help="instead of scoring a run: plot the scanned curves of these runs' quality.json files in one "
                        "figure, OUT/compare.png (repeat the option, one a run)")
    args = p.parse_args(argv)
    require_at_least(args, 1, "views", "num_scenes")
    if args.compare:
        if args.run_dir or not args.out:
            raise UsageError("--compare plots quality.json files: give --out OUT_DIR and no RUN_DIR")
        reports = load_compared(args.compare)
        path = os.path.join(output_folder(args.out), "compare.png")
        scored_on = sorted({f"{r['scenes']}, {r['views']} views" for r in reports.values()})
        plot_quality({label: r["rows"] for label, r in reports.items()}, path, " / ".join(scored_on))
        print(f"wrote {path}")
        return {"compare": path}
    if not args.run_dir:
        raise UsageError("give a RUN_DIR (a train.py run folder), or --compare LABEL=JSON ... --out OUT_DIR")
    check_device(args.device)
    weights = dict(validation_mixture(args.scenes))
    tests = [name for name, _ in validation_mixture(args.test)] if args.test else []  # names checked before scoring
    quiet_startup()
    set_seed(args.seed)
    snapshots = [(it, path) for it, path in run_snapshots(args.run_dir) if it >= args.from_iteration]
    if not snapshots:
        raise UsageError(f"--from_iteration {args.from_iteration}: no snapshot of {args.run_dir} from there on")
    out = output_folder(args.out or os.path.join(args.run_dir, "quality"))
    splits = {name: load_scenes(name, count=args.num_scenes) for name in weights}
    rows, trained = quality_rows(snapshots, splits, weights, args.views, args.device)
    best = max(rows, key=lambda r: r["scan_auc"])
    report = {"run_dir": args.run_dir, "scenes": args.scenes, "weights": weights, "views": args.views,
              "trained": trained, "scored_on": scoring_device(args.device), "rows": rows, "picked": best["checkpoint"],
              "test": [{"scenes": t, **score(best["checkpoint"], load_scenes(t), args.views, args.device)[0]}
                       for t in tests]}
    with open(os.path.join(out, "quality.json"), "w") as f:
        json.dump(report, f, indent=1)
    run_name = os.path.basename(os.path.normpath(args.run_dir))
    plot_quality({run_name: rows}, os.path.join(out, "quality.png"), f"{run_name}, {args.scenes}, {args.views} views")
    print(format_report(report))
    if any(r["minutes"] is None for r in rows):
        print("note: some snapshots record no wall-clock time (written before it was recorded): plotted by iterations")
    print(f"wrote {out}/quality.json and {out}/quality.png")
    return report


def format_report(report: dict) -> str:
    """The rows as a table (scanned / occupancy Mean AUC and FCR, %; over a mixture the weighted means, then each
    split's scanned Mean AUC / FCR), then the picked snapshot and its test scores."""
    several = list(report.get("weights", {})) if len(report.get("weights", {})) > 1 else []
    lines = [f"{'iterations':>10} {'env-steps':>12} {'minutes':>8}  {'AUC scan':>8} {'FCR scan':>8} {'AUC':>7} "
             f"{'FCR':>7}" + "".join(f"  {s + ' (scan)':>22}" for s in several)]
    for r in report["rows"]:
        minutes = "-" if r["minutes"] is None else f"{r['minutes']:.2f}"
        steps = "-" if r["env_steps"] is None else f"{r['env_steps']:,}"
        pct = [100 * r[k] for k in ("scan_auc", "scan_final_coverage", "auc", "final_coverage")]
        per_split = "".join(f"  {100 * r['splits'][s]['scan_auc']:>13.2f} / "
                            f"{100 * r['splits'][s]['scan_final_coverage']:.2f}" for s in several)
        lines.append(f"{r['iterations']:>10} {steps:>12} {minutes:>8}  {pct[0]:>7.2f}% {pct[1]:>7.2f}% {pct[2]:>6.2f}% "
                     f"{pct[3]:>6.2f}%" + per_split)
    if report.get("trained"):
        lines.append("trained: " + ", ".join(f"{k} {v}" for k, v in report["trained"].items() if v is not None)
                     + f"; scored on {report['scored_on']}")
    lines.append(f"picked on {report['scenes']}: {report['picked']}")
    for t in report["test"]:
        lines.append(f"{t['scenes']} (once): scanned Mean AUC {100 * t['scan_auc']:.2f} %, FCR "
                     f"{100 * t['scan_final_coverage']:.2f} %; occupancy {100 * t['auc']:.2f} / "
                     f"{100 * t['final_coverage']:.2f} %")
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    from gennbv_warp.cli import run_cli

    sys.exit(run_cli(main, "python -m gennbv_warp.quality_curve"))
