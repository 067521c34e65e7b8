#!/usr/bin/env python
"""Learning check (CPU, seeded, a few minutes): does PPO beat the random policy on a small fixed scene set?

Trains the multi-source policy with rsl-rl PPO on the first ``--scenes`` houses of ``houses-train`` (reduced camera
resolution for CPU speed), then evaluates, on the same scenes in evaluation mode (``--views`` views, colliding moves
rejected and counted), the trained policy's mean action (through ``LearnedPolicy.from_checkpoint``) and its sampled
actions against a random policy (actions uniform in [-1, 1] of the same action frame; ``--episodes`` seeded episodes
per scene for both).
Prints the mean final coverages and exits 1 if PPO's mean action does not beat random (2 on a bad argument).

    PYTHONPATH=. python scripts/learning_check.py [--iterations 50] [--num_envs 32] [--scenes 8] [--views 10]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
import time

import torch

from gennbv_warp.cli import UsageError, check_device, check_settings, project_errors, quiet_startup, require_at_least
from gennbv_warp.evaluate import build_eval_task, evaluate
from gennbv_warp.policies.learned import LearnedPolicy
from gennbv_warp.scenes import load_scenes
from gennbv_warp.tasks import RunnerCfg, get_task_cfg, make_task, set_seed
from gennbv_warp.tasks.config import apply_overrides
from gennbv_warp.tasks.runner import NBVOnPolicyRunner


class ActionPolicy:
    """An ``NBVPolicy`` from a function ``act(env, obs) -> actions [N, 5]`` in [-1, 1] (for ``evaluate``), in the
    task's own action frame, as the trained policy's."""

    task_frame = True

    def __init__(self, name: str, act) -> None:
        self.name, self._act = name, act

    def reset(self, env) -> None:
        pass

    def act(self, env, obs):
        return env.actions_to_poses(self._act(env, obs))


def check(task_name: str, task_cfg: dict, scenes, views: int, episodes: int, policy, device: str) -> dict:
    """``episodes`` episodes per scene of ``policy`` in one batched evaluation task (``gennbv_warp.evaluate``)."""
    env = build_eval_task(scenes, views, episodes, task_name, device, task_cfg=task_cfg)
    r = evaluate(env, policy, views, progress=False)
    rows = r.per_scene()
    return {
        "final_coverage": float(r.curves[:, -1].mean()),  # the occupancy CR whatever the task's: comparable
        "auc": float(r.curves.mean()),
        "scan_final_coverage": float(r.scan_curves[:, -1].mean()),
        "collisions_per_episode": float(r.collisions.mean()),
        "per_scene_final_coverage": [row["final_coverage"] for row in rows],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=50)
    p.add_argument("--num_envs", type=int, default=32)
    p.add_argument("--scenes", type=int, default=8, help="houses-train scenes in the fixed set")
    p.add_argument("--views", type=int, default=10, help="views per evaluation episode")
    p.add_argument("--episodes", type=int, default=4, help="random-policy episodes per scene")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--log_dir", help="where the run is written (default: a temporary folder)")
    p.add_argument("--json", help="write the numbers to this file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config overrides as in train.py (sim.res=..., algorithm.learning_rate=...)")
    args = p.parse_args(argv)
    require_at_least(args, 1, "iterations", "num_envs", "scenes", "views", "episodes")
    check_device(args.device)
    quiet_startup()  # as train.py: no Warp banner or CUDA-driver notice (nor Warp's per-module load lines)

    task = "nbv_houses"
    cfg = get_task_cfg(task)
    cfg.env.num_envs = args.num_envs
    cfg.env.seed = args.seed
    cfg.env.max_episode_length = 2 * args.views  # training episodes: up to twice the evaluation budget
    cfg.sim.res = 32  # CPU budget: 32 x 32 camera and frames, the default 20^3 grid
    cfg.sim.obs_res = 32
    runner_cfg = RunnerCfg(num_steps_per_env=16, save_interval=10_000, experiment_name="learning_check")
    for item in args.overrides:
        try:
            apply_overrides(cfg, runner_cfg, [item])
        except (KeyError, TypeError, ValueError) as err:
            raise UsageError(f"--set {item}: {err.args[0] if isinstance(err, KeyError) else err}") from err
    check_settings(cfg, runner_cfg)

    set_seed(cfg.env.seed)  # as train.py: the task's seed (--seed, or --set env.seed) seeds torch too
    start = time.time()
    scenes = load_scenes("houses-train", count=args.scenes)

    env = make_task(task, device=args.device, scenes=scenes, cfg=cfg)
    log_dir = args.log_dir or tempfile.mkdtemp(prefix="gennbv_learning_check_")
    with contextlib.redirect_stdout(io.StringIO()) as model_summary:  # rsl-rl prints both models: to model.txt
        runner = NBVOnPolicyRunner(env, runner_cfg.to_rsl(env.obs_groups, env.critic_groups), log_dir,
                                   device=args.device, task_name=task)
    os.makedirs(log_dir, exist_ok=True)
    with open(os.path.join(log_dir, "model.txt"), "w") as f:
        f.write(model_summary.getvalue())
    runner.learn(args.iterations, init_at_random_ep_len=True)
    train_s = time.time() - start
    checkpoint = runner.last_saved

    policy = LearnedPolicy.from_checkpoint(checkpoint, device=args.device)
    ppo = check(task, policy.task_cfg, scenes, args.views, 1, policy, args.device)
    torch.manual_seed(cfg.env.seed + 2)
    sampled = check(task, policy.task_cfg, scenes, args.views, args.episodes,
                    ActionPolicy("sampled", lambda e, o: policy.model(o, stochastic_output=True).to(e.device)),
                    args.device)
    gen = torch.Generator(device=args.device).manual_seed(cfg.env.seed + 1)
    rnd = check(task, policy.task_cfg, scenes, args.views, args.episodes,
                ActionPolicy("random", lambda e, o: torch.rand(e.num_envs, 5, generator=gen, device=e.device) * 2 - 1),
                args.device)
    total_s = time.time() - start

    result = {
        "scenes": len(scenes), "views": args.views, "iterations": args.iterations, "num_envs": args.num_envs,
        "env_steps": args.iterations * args.num_envs * runner_cfg.num_steps_per_env, "seed": cfg.env.seed,
        "train_seconds": round(train_s, 1), "total_seconds": round(total_s, 1),
        "ppo": ppo, "ppo_sampled": sampled, "random": rnd,
        "ppo_beats_random": ppo["final_coverage"] > rnd["final_coverage"],
        "checkpoint": checkpoint,
    }
    print(f"\nLearning check: {len(scenes)} scenes, {args.views} views, {args.iterations} PPO iterations "
          f"({result['env_steps']} env-steps, {train_s:.0f} s of training, {total_s:.0f} s in all)")
    for name, r in (("PPO (mean action)", ppo), ("PPO (sampled)", sampled), ("random", rnd)):
        print(f"  {name:18s} mean final coverage {r['final_coverage']:.3f} (scanned {r['scan_final_coverage']:.3f}) | "
              f"mean AUC {r['auc']:.3f} | collisions/episode {r['collisions_per_episode']:.2f}")
    print("  PPO beats random" if result["ppo_beats_random"] else "  PPO does NOT beat random")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0 if result["ppo_beats_random"] else 1


def run(argv: list[str] | None = None) -> int:
    """``main``'s exit code (0: PPO beats random, 1: it does not); a bad argument or setting is one line on stderr
    and exit code 2."""
    try:
        return main(argv)
    except project_errors() as err:
        print(f"learning_check.py: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(run())
