"""Batched evaluation of NBV policies with the paper's metrics: Mean AUC, FCR, accuracy (cm), plus surface coverage and
collisions; the paper-style table, the JSON record and coverage-vs-views plots.

Every (scene, episode) pair is one env of one simulator, so evaluating 50 scenes is one batched run. An episode is
the fixed reset view (not counted) followed by exactly ``views`` views chosen by the policy; the coverage curve holds
the coverage after each of them (see :mod:`gennbv_warp.metrics`). A colliding move is rejected by the eval task (the
camera stays, the view adds nothing) and counted.

Compare several policies on one set of scenes::

    python -m gennbv_warp.evaluate --policies random random_hemisphere uniform_hemisphere greedy \\
        --scenes houses-test --views 30 --out eval_out      # eval_out/<policy>.json, eval_out/curves.png
"""

from __future__ import annotations

import argparse
import json
import math
import numbers
import os
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from gennbv_warp import metrics

METRIC_KEYS = ("auc", "final_coverage", "scan_auc", "scan_final_coverage", "surface_coverage", "accuracy_cm",
               "collisions", "nonfinite_actions")


@dataclass
class EvalResult:
    """Per-env results of one evaluation. N = scenes x episodes envs, env ``i`` holds scene ``env_scene[i]``.

    Attributes:
        curves: [N, V] coverage (CR, occupancy: the paper's text) after each chosen view (fractions).
        scan_curves: [N, V] scanned coverage (CR as GenNBV's released code counts it) after each view.
        surface_coverage: [N] final fine surface coverage (fraction).
        accuracy_cm: [N] chamfer accuracy, cm (NaN where nothing was scanned).
        collisions: [N] rejected (colliding) moves per episode.
        nonfinite_actions: [N] views per episode whose action had a NaN or infinite entry (the task kept the camera
            on that axis or clamped it): a policy with broken weights shows here, not as a plausible coverage.
        seconds: wall time of the episode loop (reset to last view, metrics included).
        ms_per_step: wall time of the policy's own ``act`` (its planning) per view, milliseconds, for all envs.
    """

    policy: str
    checkpoint: str | None
    views: int
    scene_names: list[str]
    env_scene: np.ndarray
    curves: np.ndarray
    scan_curves: np.ndarray
    surface_coverage: np.ndarray
    accuracy_cm: np.ndarray
    collisions: np.ndarray
    nonfinite_actions: np.ndarray | None = None
    seconds: float = 0.0
    ms_per_step: float = float("nan")
    extra: dict = field(default_factory=dict)

    def per_scene(self) -> list[dict]:
        """One record per scene, each value the mean over that scene's episodes (NaN accuracies skipped)."""
        out = []
        for s, name in enumerate(self.scene_names):
            m = self.env_scene == s
            if not m.any():
                continue
            curve = self.curves[m].mean(0)
            acc = self.accuracy_cm[m]
            out.append({
                "name": name,
                "auc": float(metrics.mean_auc(self.curves[m]).mean()),
                "final_coverage": float(metrics.final_coverage(self.curves[m]).mean()),
                "scan_auc": float(metrics.mean_auc(self.scan_curves[m]).mean()),
                "scan_final_coverage": float(metrics.final_coverage(self.scan_curves[m]).mean()),
                "surface_coverage": float(self.surface_coverage[m].mean()),
                "accuracy_cm": float(np.nanmean(acc)) if np.isfinite(acc).any() else float("nan"),
                "collisions": float(self.collisions[m].mean()),
                "nonfinite_actions": float(self.nonfinite_counts()[m].mean()),
                "coverage_curve": [float(c) for c in curve],
                "scan_coverage_curve": [float(c) for c in self.scan_curves[m].mean(0)],
            })
        return out

    def nonfinite_counts(self) -> np.ndarray:
        """[N] ``nonfinite_actions``, zeros when the result was built without them."""
        return np.zeros(len(self.env_scene)) if self.nonfinite_actions is None else self.nonfinite_actions

    def mean(self, rows: Sequence[dict] | None = None) -> dict:
        """The mean over scenes of the per-scene records (accuracy over the scenes where it is defined)."""
        rows = self.per_scene() if rows is None else rows
        out = {}
        for k in METRIC_KEYS:
            v = np.array([r[k] for r in rows], np.float64)
            out[k] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
        return out

    def mean_curve(self, key: str = "coverage_curve") -> np.ndarray:
        """[V] the coverage curve (``key``: "coverage_curve" or "scan_coverage_curve") averaged over scenes (each scene
        weighted once)."""
        return np.mean([r[key] for r in self.per_scene()], axis=0)

    def to_json(self) -> dict:
        """The ``--json`` record: ``{"policy", "checkpoint", "views", "ms_per_step", **extra, "scenes": [...], "mean":
        {...}}``; coverage values are fractions, accuracy in cm (``null`` where nothing was scanned)."""
        rows = self.per_scene()
        return _nan_to_none({"policy": self.policy, "checkpoint": self.checkpoint, "views": self.views,
                             "ms_per_step": self.ms_per_step, **self.extra, "scenes": rows, "mean": self.mean(rows)})


def _nan_to_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nan_to_none(v) for v in x]
    return x


def _env_transforms(sim):
    from gennbv_warp.policies.baselines import env_transforms

    return env_transforms(sim)


@torch.no_grad()
def evaluate(env, policy, views: int | None = None, recorder=None, progress: bool = True,
             accuracy_voxel: float = 0.05, checkpoint: str | None = None) -> EvalResult:
    """Run one batched evaluation episode on every env of the eval task ``env`` (built with ``eval_views``).

    Args:
        env: an evaluation task (``make_task(..., eval_views=V)``); ``env.sim`` its simulator.
        policy: an :class:`~gennbv_warp.policies.base.NBVPolicy`.
        views: the view budget V (default: the task's ``cfg.env.eval_views``).
        recorder: an optional :class:`~gennbv_warp.replay.ReplayRecorder` (logs view 0 = reset, then each view).
        progress: show a tqdm bar over the views, then one over the accuracy step (an ETA for both).
        accuracy_voxel: voxel edge (metres) of the scanned cloud for the accuracy.

    A policy with ``reseed()`` (the seeded baselines) is re-seeded first, so that evaluating one policy object twice
    gives the same numbers. ``ValueError`` for a training task, ``views`` < 1 or an ``accuracy_voxel`` that is not a
    finite length > 0 (``_check_inputs``).
    """
    _check_inputs(env, views, accuracy_voxel)
    sim = env.sim
    frame = planner_frame(policy)
    if frame is not None and getattr(env, "orbit", False) != (frame == "orbit"):
        raise ValueError(f"policy {policy.name}: its poses are moves of the {frame} action frame; evaluate it on a "
                         f"task with actions.mode={frame!r}")
    views = int(views or env.cfg.env.eval_views)
    scenes = list(sim.scenes)
    n = sim.num_envs
    start = time.perf_counter()
    obs = env.reset()
    if callable(getattr(policy, "reseed", None)):  # a seeded baseline draws the same numbers in every evaluation
        policy.reseed()
    policy.reset(env)
    t, yaw, scale = _env_transforms(sim)
    scan = metrics.ScanAccumulator(t, yaw, scale, voxel=accuracy_voxel)
    far = float(sim.cfg.far)
    scan.add(sim.hits, sim.depth < far)  # the reset view is part of the scan
    if recorder is not None:
        recorder.log_view(0)
    curves = torch.zeros(n, views, dtype=torch.float32)
    scan_curves = torch.zeros(n, views, dtype=torch.float32)
    collisions = torch.zeros(n, dtype=torch.int64)
    nonfinite = torch.zeros(n, dtype=torch.int64, device=env.device)
    bar = tqdm(total=views, desc=f"{policy.name} ({n} envs)", unit="view", disable=not progress, leave=True)
    act_seconds = 0.0
    for v in range(views):
        t_act = time.perf_counter()
        poses = policy.act(env, obs)
        if poses.is_cuda:
            torch.cuda.synchronize(poses.device)
        act_seconds += time.perf_counter() - t_act
        actions = env.poses_to_actions(poses)
        nonfinite += (~torch.isfinite(actions)).any(dim=-1)
        obs, _, _, _ = env.step(actions)
        curves[:, v] = sim.occupancy_coverage.detach().float().cpu()
        scan_curves[:, v] = sim.scanned_coverage.detach().float().cpu()
        collisions += sim.collided.detach().cpu().long()
        scan.add(sim.hits, sim.depth < far)
        if recorder is not None:
            recorder.log_view(v + 1)
        bar.set_postfix(coverage=f"{float(curves[:, v].mean()):.3f}", refresh=False)
        bar.update(1)
    bar.close()
    env_scene = sim.scene_ids.detach().cpu().numpy().astype(np.int64)
    accuracy = _accuracy(scan, scenes, env_scene, progress)
    seconds = time.perf_counter() - start
    return EvalResult(
        policy=policy.name, checkpoint=checkpoint, views=views, scene_names=[sc.name for sc in scenes],
        env_scene=env_scene, curves=curves.numpy().astype(np.float64),
        scan_curves=scan_curves.numpy().astype(np.float64),
        surface_coverage=sim.surface_coverage.detach().cpu().numpy().astype(np.float64),
        accuracy_cm=accuracy, collisions=collisions.numpy().astype(np.float64),
        nonfinite_actions=nonfinite.cpu().numpy().astype(np.float64), seconds=seconds,
        ms_per_step=1000.0 * act_seconds / max(views, 1),
    )


def _check_inputs(env, views, accuracy_voxel) -> None:
    """One-line ``ValueError`` naming the argument of ``evaluate`` that cannot give an evaluation: a training task
    (it auto-resets and randomises), a view budget below 1, an accuracy voxel that is not a finite length > 0."""
    if not getattr(env, "eval_mode", False):
        raise ValueError("evaluate: env is a training task (no eval_views: it auto-resets and randomises); build an "
                         "evaluation task with make_task(..., eval_views=V) or build_eval_task")
    if views is not None and (isinstance(views, bool) or not isinstance(views, numbers.Integral) or views < 1):
        raise ValueError(f"evaluate: views must be an integer >= 1 (or None: the task's eval_views), got {views!r}")
    if isinstance(accuracy_voxel, bool) or not isinstance(accuracy_voxel, numbers.Real) \
            or not math.isfinite(accuracy_voxel) or accuracy_voxel <= 0:
        raise ValueError(f"evaluate: accuracy_voxel must be a finite number of metres > 0, got {accuracy_voxel!r}")


def _accuracy(scan: metrics.ScanAccumulator, scenes, env_scene: np.ndarray, progress: bool) -> np.ndarray:
    """[N] accuracy (cm) of every env, on a bar of its own with an ETA: a KD-tree query per env, up to half of the
    evaluation's time (a minute for 500 envs)."""
    n = len(env_scene)
    with tqdm(total=n, desc=f"accuracy of {n} envs (KD-tree queries)", unit="env", disable=not progress,
              leave=True) as bar:
        return scan.accuracy_cm([sc.surface_points for sc in scenes], env_scene, on_env=lambda: bar.update(1))


def _pct(x: float) -> str:
    return "NaN" if not math.isfinite(x) else f"{100 * x:6.2f}%"


def _acc(x: float) -> str:
    return "NaN (nothing scanned)" if not math.isfinite(x) else f"{x:7.2f}"


def _metrics_row(r: Mapping) -> str:
    return (f"{_pct(r['auc']):>8}  {_pct(r['final_coverage']):>8}  {_pct(r['scan_auc']):>8}  "
            f"{_pct(r['scan_final_coverage']):>8}  {_pct(r['surface_coverage']):>8}  {_acc(r['accuracy_cm']):>8}  "
            f"{r['collisions']:>10.2f}  {r['nonfinite_actions']:>10.2f}")


def format_table(result: EvalResult, per_scene: bool = True) -> str:
    """The paper-style table: one row per scene (means over episodes) and the mean over scenes."""
    rows = result.per_scene()
    width = max([len("mean")] + [len(r["name"]) for r in rows]) if per_scene else 4
    head = (f"{'scene':<{width}}  {'Mean AUC':>8}  {'FCR':>8}  {'AUC scan':>8}  {'FCR scan':>8}  {'surf.cov':>8}  "
            f"{'Acc.(cm)':>8}  {'collisions':>10}  {'non-finite':>10}")
    lines = [f"{result.policy}" + (f" ({result.checkpoint})" if result.checkpoint else "")
             + f", {result.views} views, {len(rows)} scenes x {len(result.env_scene) // max(len(rows), 1)} episodes",
             head, "-" * len(head)]

    def line(name, r):
        return f"{name:<{width}}  {_metrics_row(r)}"

    if per_scene:
        lines += [line(r["name"], r) for r in rows]
        lines.append("-" * len(head))
    lines.append(line("mean", result.mean(rows)))
    return "\n".join(lines)


def policy_label(policy: str, checkpoint: str | None, frame_of: str | None = None, folder: bool = False) -> str:
    """A baseline's name, or ``learned (<checkpoint file>)``; a ``model_<it>.pt`` file (every run folder has one of
    that name) is named with its run folder, ``learned (<run>/model_<it>.pt)``. ``frame_of`` (an orbit-frame baseline
    moved in a checkpoint's frame) gives ``greedy_orbit (frame of <checkpoint file>)``. Labels of several results can
    still meet (two ``random`` runs, two ``ckpt.pt`` of two folders): ``folder`` names every checkpoint with its
    folder, and :func:`distinct` tells the rest apart."""
    if frame_of:
        return f"{policy} (frame of {_checkpoint_name(frame_of, folder)})"
    return f"{policy} ({_checkpoint_name(checkpoint, folder)})" if checkpoint else policy


def _checkpoint_name(path: str, folder: bool = False) -> str:
    """The file name of ``path``, after its folder's name where ``folder`` or the file is a run's ``model_<it>.pt``."""
    name = os.path.basename(path)
    above = os.path.basename(os.path.dirname(os.path.abspath(path)))
    return f"{above}/{name}" if (folder or re.fullmatch(r"model_\d+\.pt", name)) and above else name


def distinct(names: Sequence[str], fallbacks: Sequence[str] | None = None, suffix: str = " #{}") -> list[str]:
    """``names`` made distinct: a name shared by several entries becomes that entry's fallback (same position), and a
    name still taken gets ``suffix`` with a count (``"random"``, ``"random #2"``)."""
    names = list(names)
    if fallbacks is not None:
        shared = {n for n in names if names.count(n) > 1}
        names = [f if n in shared else n for n, f in zip(names, fallbacks)]
    out: list[str] = []
    for name in names:
        pick, k = name, 1
        while pick in out or (pick != name and pick in names):
            k += 1
            pick = name + suffix.format(k)
        out.append(pick)
    return out


def result_label(result: EvalResult) -> str:
    return policy_label(result.policy, result.checkpoint, result.extra.get("frame_of"))


def result_labels(results: Sequence[EvalResult]) -> list[str]:
    """:func:`result_label` of each result, distinct (:func:`distinct`): the comparison's rows and the plot's lines."""
    return distinct([result_label(r) for r in results],
                    [policy_label(r.policy, r.checkpoint, r.extra.get("frame_of"), folder=True) for r in results])


def format_comparison(results: Sequence[EvalResult]) -> str:
    """One row per policy: the means over scenes, and the evaluation time."""
    labels = result_labels(results)
    width = max(len(label) for label in labels)
    head = (f"{'policy':<{width}}  {'Mean AUC':>8}  {'FCR':>8}  {'AUC scan':>8}  {'FCR scan':>8}  {'surf.cov':>8}  "
            f"{'Acc.(cm)':>8}  {'collisions':>10}  {'non-finite':>10}  {'time (s)':>8}  {'ms/step':>8}")
    lines = [head, "-" * len(head)]
    for label, r in zip(labels, results):
        lines.append(f"{label:<{width}}  {_metrics_row(r.mean())}  {r.seconds:>8.1f}  {r.ms_per_step:>8.1f}")
    lines.append("Mean AUC / FCR: CR of the occupancy grid (the paper's text); scan: CR of the scanned cells (GenNBV's "
                 "released code, which gave the paper's numbers)")
    return "\n".join(lines)


def write_json(result: EvalResult, path: str) -> None:
    """Write :meth:`EvalResult.to_json` to ``path`` (creating its folder)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(result.to_json(), f, indent=2)


def read_result_json(path: str, flag: str = "--compare") -> dict:
    """The record of a JSON written by :func:`write_json`, checked before any work: ``UsageError`` naming ``flag`` and
    ``path`` for a file that cannot be read, is not JSON, or is not such a record (a policy, scenes with coverage
    curves of one length)."""
    from gennbv_warp.cli import UsageError

    try:
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
    except (OSError, ValueError) as err:  # a missing file, not UTF-8, not JSON
        reason = err.strerror if isinstance(err, OSError) and err.strerror else err
        raise UsageError(f"{flag} {path}: cannot read it as JSON ({reason})") from None
    scenes = d.get("scenes") if isinstance(d, dict) else None
    curves = [s.get("coverage_curve") if isinstance(s, dict) else None for s in scenes or [None]]
    if (not isinstance(d, dict) or not isinstance(d.get("policy"), str) or not scenes
            or not all(isinstance(c, list) and c and len(c) == len(curves[0]) for c in curves)):
        raise UsageError(f"{flag} {path}: not a play.py --json record (it needs a policy, and scenes with coverage "
                         "curves of one length)")
    return d


def curves_of(d: dict) -> tuple[str, np.ndarray, np.ndarray | None]:
    """(label, mean occupancy curve [V], mean scanned curve [V]) of a :func:`write_json` record; the scanned curve is
    None in a JSON from before the scanned CR."""
    def mean(key):
        return np.mean([s[key] for s in d["scenes"]], axis=0) if all(key in s for s in d["scenes"]) else None

    label = policy_label(d["policy"], d.get("checkpoint"), d.get("frame_of"))
    return label, mean("coverage_curve"), mean("scan_coverage_curve")


def load_curves(path: str) -> tuple[str, np.ndarray, np.ndarray | None]:
    """:func:`curves_of` the JSON at ``path`` (:func:`read_result_json`)."""
    return curves_of(read_result_json(path))


def plot_curves(curves: Mapping[str, np.ndarray], path: str, title: str | None = None,
                scan_curves: Mapping[str, np.ndarray] | None = None) -> str:
    """Coverage-vs-views plot, one line per policy: ``curves`` maps a label to its mean curve [V] (fractions); the
    legend gives each line's Mean AUC and FCR. With ``scan_curves`` (same labels, scanned CR) a second panel.
    Returns the file written (``cli.image_path``: ``.png`` added to a name without a suffix)."""
    from gennbv_warp.cli import image_path

    path = image_path(path)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    panels = [(curves, "coverage ratio, occupancy (%)")]
    if scan_curves is not None:
        panels.append((scan_curves, "coverage ratio, scanned (%)"))
    below = len(curves) > 6  # many lines: the legend goes under the axes, where it hides no curve
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4 + 0.22 * len(curves) * below), dpi=120,
                             squeeze=False)
    colors = plt.get_cmap("tab10" if len(curves) <= 10 else "tab20")  # one colour a line
    for ax, (cs, ylabel) in zip(axes[0], panels):
        for k, (label, c) in enumerate(cs.items()):
            c = np.asarray(c, np.float64)
            x = np.arange(1, len(c) + 1)
            ax.plot(x, 100 * c, marker="o", markersize=2.5, color=colors(k % colors.N),
                    label=f"{label} (AUC {100 * c.mean():.1f}%, FCR {100 * c[-1]:.1f}%)")
        ax.set_xlabel("views")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # views are counted: no tick at 2.5 views
        ax.set_ylabel(ylabel)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        if below:
            ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16))
        else:
            ax.legend(fontsize=8, loc="lower right")
        if title:
            ax.set_title(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------------------------------------------------
# Building the evaluation (shared by play.py and the multi-policy command line)


PLANNER_ACTIONS = {"mode": "box"}  # planners choose absolute poses: the task must read actions as GenNBV's box


def planner_frame(policy) -> str | None:
    """The action frame a planner's poses are moves of ("box" for the absolute planners, "orbit" for those in
    ``policies.ORBIT_FRAME_BASELINES``); None for a policy with ``task_frame = True`` (the learned one: its actions
    go through the task's own ``actions_to_poses``, in the frame its task config says)."""
    from gennbv_warp.policies import ORBIT_FRAME_BASELINES

    if getattr(policy, "task_frame", False):
        return None
    name = getattr(policy, "name", "")
    return "orbit" if name in ORBIT_FRAME_BASELINES else "box"


def build_eval_task(scenes, views: int, episodes: int = 1, task: str | None = None, device: str = "cpu",
                    task_cfg=None, res: int | None = None, frame: str = "box"):
    """The eval task over ``scenes`` with ``len(scenes) * episodes`` envs (env i holds scene i % S).

    ``task_cfg``: the task cfg saved with a checkpoint (its sim and observation settings are kept; only the eval
    overrides apply); without one (a planner) the task is in the action frame ``frame`` (``planner_frame``): GenNBV's
    box, where the planners place their absolute poses, or the orbit frame of ``greedy_orbit``. ``res``: the
    camera's resolution (default: the task's)."""
    from gennbv_warp.tasks import make_task

    kw = {"actions": {**PLANNER_ACTIONS, "mode": frame}} if task_cfg is None else {"cfg": task_cfg}
    if res is not None:
        kw["sim"] = {"res": int(res)}
    return make_task(task or "nbv_houses", num_envs=len(scenes) * episodes, device=device, scenes=scenes,
                     eval_views=views, **kw)


def load_learned(path: str, device: str, res: int | None = None) -> tuple:
    """(file, LearnedPolicy) of a checkpoint file or run folder (its newest model), refused where ``--res`` asks it
    for another camera than the one it was trained with."""
    from gennbv_warp.checkpoint import newest_checkpoint
    from gennbv_warp.cli import check_res
    from gennbv_warp.policies.learned import LearnedPolicy

    path = newest_checkpoint(path) if os.path.isdir(path) else path
    policy = LearnedPolicy.from_checkpoint(path, device)
    check_res(res, policy.task_cfg)
    return path, policy


def json_names(policies: Sequence[str], checkpoints: Sequence[str], blank: Sequence[str] = ()) -> list[str]:
    """The ``--out`` file of each baseline (``<policy>.json``) then each checkpoint (``<file stem>.json``, with
    ``blank``: ``<file stem>_blank-<sources>.json``), distinct: a shared stem becomes ``<run folder>_<stem>``, one
    still taken gets ``_2``, ``_3``."""
    tag = f"_blank-{'-'.join(blank)}" if blank else ""
    stems = [os.path.splitext(os.path.basename(c))[0] + tag for c in checkpoints]
    folders = [os.path.basename(os.path.dirname(os.path.abspath(c))) for c in checkpoints]
    return [f"{n}.json" for n in distinct([*policies, *stems], [*policies, *(f"{d}_{n}" for d, n in
                                                                          zip(folders, stems))], "_{}")]


def _parser() -> argparse.ArgumentParser:
    from gennbv_warp.cli import HelpFormatter, add_res_arg, add_up_arg
    from gennbv_warp.policies import BASELINES, BLANKABLE, add_policy_args

    p = argparse.ArgumentParser(prog="python -m gennbv_warp.evaluate", description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--policies", nargs="*", default=list(BASELINES), choices=list(BASELINES),
                   help="baselines to evaluate (default: all; `--policies` alone: none, only --checkpoint)")
    p.add_argument("--checkpoint", nargs="+", default=[],
                   help="learned checkpoints (files, or run folders: their newest model) to evaluate too")
    p.add_argument("--task", default=None, help="task registry key (default nbv_houses)")
    p.add_argument("--scenes", default="houses-test", help="a split name or a folder of meshes")
    p.add_argument("--num_scenes", type=int, default=None, help="use the first N scenes (default all)")
    add_up_arg(p)
    p.add_argument("--views", type=int, default=30)
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--greedy_candidates", type=int, default=64, help="K candidates per step (greedy, info_gain)")
    p.add_argument("--frame_of", default=None, metavar="CHECKPOINT",
                   help="greedy_orbit moves in this checkpoint's action frame (default: the --checkpoint's, where "
                        "exactly one in the orbit frame is given; else the default orbit frame)")
    p.add_argument("--blank", nargs="+", default=[], choices=list(BLANKABLE), metavar="SOURCE",
                   help="an input ablation: evaluate each --checkpoint with these observation sources blanked (grid, "
                        "frames, poses: the grid all unknown, black frames, the newest pose alone); its JSON is "
                        "<file stem>_blank-<sources>.json")
    add_res_arg(p)
    add_policy_args(p)
    p.add_argument("--out", default="eval_out", help="folder for <policy>.json and curves.png")
    p.add_argument("--per_scene", action="store_true", help="print the per-scene table of every policy")
    return p


def _check_args(args: argparse.Namespace) -> None:
    """The checks that need nothing loaded: counts, repeated policies, ``--frame_of`` without an orbit-frame
    baseline, ``--out`` (``cli.check_output_folder``), device and task."""
    from gennbv_warp.cli import UsageError, check_device, check_output_folder, check_task, require_at_least
    from gennbv_warp.policies import ORBIT_FRAME_BASELINES

    require_at_least(args, 1, "views", "episodes", "num_scenes", "greedy_candidates", "res")
    twice = sorted({n for n in args.policies if args.policies.count(n) > 1})
    if twice:
        raise UsageError(f"--policies {' '.join(args.policies)}: {', '.join(twice)} given twice (each runs once)")
    if args.blank and not args.checkpoint:
        raise UsageError(f"--blank {' '.join(args.blank)}: blanks the inputs of a learned policy; give --checkpoint")
    if args.frame_of and not any(n in ORBIT_FRAME_BASELINES for n in args.policies):
        raise UsageError(f"--frame_of {args.frame_of}: goes with --policies {' '.join(ORBIT_FRAME_BASELINES)}, the "
                         "baselines that move in a checkpoint's action frame")
    check_output_folder("--out", args.out)
    check_device(args.device)
    check_task(args.task)


def _check_out_files(args: argparse.Namespace, names: Sequence[str], learned: Sequence[tuple]) -> None:
    """``UsageError`` for a checkpoint given twice, or a file to write under ``--out`` that is a folder."""
    from gennbv_warp.cli import UsageError

    real = [os.path.realpath(c) for c, _ in learned]
    for i, (c, _) in enumerate(learned):
        if real.index(real[i]) != i:
            raise UsageError(f"--checkpoint {c}: given twice (as {learned[real.index(real[i])][0]} too)")
    for name in [*names, "curves.png"]:
        if os.path.isdir(os.path.join(args.out, name)):
            raise UsageError(f"--out {args.out}: {os.path.join(args.out, name)} is a folder, not a file to write")


def orbit_frame(args: argparse.Namespace, learned: Sequence[tuple]) -> tuple | None:
    """(checkpoint, task cfg, task name) whose action frame the orbit-frame baselines move in: ``--frame_of``'s, else
    that of the only ``--checkpoint`` where it acts in the orbit frame; None: the default orbit frame."""
    from gennbv_warp.cli import UsageError

    if args.frame_of:
        path, ref = load_learned(args.frame_of, args.device)
    elif len(learned) == 1:
        path, ref = learned[0]
    else:
        return None
    mode = (ref.task_cfg.get("actions") or {}).get("mode")
    if mode == "orbit":
        return path, ref.task_cfg, ref.task_name
    if args.frame_of:
        raise UsageError(f"--frame_of {args.frame_of}: that checkpoint acts in the {mode!r} frame, not the orbit "
                         "frame")
    return None


def main(argv: Sequence[str] | None = None) -> list[EvalResult]:
    from gennbv_warp.cli import quiet_startup
    from gennbv_warp.policies import ORBIT_FRAME_BASELINES, cli_policy
    from gennbv_warp.scenes import load_scenes

    p = _parser()
    args = p.parse_args(argv)
    if not args.policies and not args.checkpoint:
        p.error("nothing to evaluate: give --policies NAME ... and/or --checkpoint FILE ...")
    _check_args(args)
    quiet_startup()
    from gennbv_warp.tasks import set_seed

    set_seed(args.seed)
    learned = [load_learned(c, args.device, args.res) for c in args.checkpoint]  # refused before any baseline runs
    learned = [(c, policy.blanking(args.blank)) for c, policy in learned]
    names = json_names(args.policies, [c for c, _ in learned], args.blank)
    _check_out_files(args, names, learned)
    orbit_baselines = any(n in ORBIT_FRAME_BASELINES for n in args.policies)
    framed = orbit_frame(args, learned) if orbit_baselines else None
    if orbit_baselines:
        print(f"greedy_orbit moves in the action frame of {framed[0]}" if framed else
              "greedy_orbit moves in the default orbit frame (--frame_of CHECKPOINT: in a checkpoint's)")
    scenes = load_scenes(args.scenes, count=args.num_scenes, up=args.up)
    results = []
    envs = {}  # one eval task per action frame the planners move in
    for name, file in zip(args.policies, names):
        policy = cli_policy(name, args)
        frame = planner_frame(policy)
        cfg, task = (framed[1], args.task or framed[2]) if framed and frame == "orbit" else (None, args.task)
        if frame not in envs:
            envs[frame] = build_eval_task(scenes, args.views, args.episodes, task, args.device, res=args.res,
                                          frame=frame, task_cfg=cfg)
        r = evaluate(envs[frame], policy, args.views)
        if cfg is not None:
            r.extra["frame_of"] = framed[0]
        results.append(r)
        write_json(r, os.path.join(args.out, file))
        if args.per_scene:
            print(format_table(r))
    for (ckpt, policy), file in zip(learned, names[len(args.policies):]):
        cenv = build_eval_task(scenes, args.views, args.episodes, args.task or policy.task_name, args.device,
                               task_cfg=policy.task_cfg)
        r = evaluate(cenv, policy, args.views, checkpoint=ckpt)
        results.append(r)
        write_json(r, os.path.join(args.out, file))
    print(format_comparison(results))
    labels = result_labels(results)
    plot_curves(dict(zip(labels, (r.mean_curve() for r in results))),
                os.path.join(args.out, "curves.png"), title=f"{args.scenes}, {args.views} views",
                scan_curves=dict(zip(labels, (r.mean_curve("scan_coverage_curve") for r in results))))
    print(f"wrote {', '.join(os.path.join(args.out, n) for n in names)} and {os.path.join(args.out, 'curves.png')}")
    return results


if __name__ == "__main__":
    import sys

    import warnings

    from gennbv_warp.cli import run_cli, warning_line

    warnings.formatwarning = warning_line  # the command line's own: one line a warning
    sys.exit(run_cli(main, "python -m gennbv_warp.evaluate"))
