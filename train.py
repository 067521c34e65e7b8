#!/usr/bin/env python
"""Train a GenNBV policy with rsl-rl PPO, legged_gym style.

    python train.py [--task nbv_houses] [--num_envs N] [--max_iterations I] [--seed S] [--device cuda|cpu]
                    [--resume [--load_run RUN] [--checkpoint IT] | --init_from FILE [--critic_warmup N]]
                    [--experiment_name E] [--run_name R]
                    [--log_root logs] [--logger tensorboard|wandb] [--scenes SPLIT_OR_DIR] [--num_scenes K]
                    [--up auto|y|z] [--set KEY=VALUE ...] [--export] [--verbose_log]

Writes ``<log_root>/<experiment>/<date>_<run>/``: ``model_<it>.pt`` checkpoints (atomic; ``<it>`` the iterations
done), ``config.yaml`` (the resolved task and training config), ``model.txt`` (the actor and critic) and TensorBoard
events; prints one line per iteration (with an ETA), and at the end the model's path and the play.py command for it.
Bad arguments and the project's errors end it with one line and exit code 2. ``--set`` overrides any config value by
dotted key: task sections (``env. sim. actions. observations. rewards. domain_rand. curriculum. scenes. teacher.``) or
the runner (``num_steps_per_env``, ``save_interval``, ``algorithm.<PPO arg>``, ``policy.<model arg>``).

Multi-GPU: ``torchrun --nproc_per_node=K train.py ...`` runs rsl-rl's multi-GPU path, every rank with its own envs
on ``cuda:<LOCAL_RANK>`` (NCCL); with ``--device cpu`` the ranks are CPU processes over gloo.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import os
import sys
import time

import torch
import yaml

from gennbv_warp.checkpoint import find_checkpoint, remove_partial_saves
from gennbv_warp.cli import (HelpFormatter, UsageError, add_up_arg, check_device, check_output_folder,
                             check_settings, quiet_startup, require_at_least, run_cli)
from gennbv_warp.policies.model import export_policy
from gennbv_warp.tasks.mixture import load_mixture
from gennbv_warp.tasks import RunnerCfg, get_task_cfg, make_task, set_seed, task_names
from gennbv_warp.tasks.config import apply_overrides, cfg_to_dict
from gennbv_warp.tasks.runner import NBVOnPolicyRunner

# The CPU quickstart: a run of a few minutes on 2 cores that visibly learns (docs/training.md, "The CPU quickstart"):
# 30-view episodes (the evaluation's), a 32² camera and an fp32 update (a CPU without bf16 units has no fast bf16
# kernels). ``settings`` are --set items applied before the command's own (which win).
CPU_DEFAULTS = {"num_envs": 16, "max_iterations": 150, "num_scenes": 16,
                "settings": ("env.max_episode_length=30", "sim.res=32", "algorithm.use_mixed_precision=false")}
# CUDA: a PPO update of 2 epochs x 2 mini-batches over the 98 k-sample rollout (the task's 5 x 4 takes 2.7 x as long):
# with samples this cheap, the shorter update reaches a given quality sooner in wall-clock time (docs/performance.md,
# T13-T15). The CPU's 384-sample rollouts keep 5 x 4, which learns more from each sample (docs/training.md).
CUDA_DEFAULTS = {"num_envs": 4096, "max_iterations": 1500, "num_scenes": None,
                 "settings": ("algorithm.num_learning_epochs=2", "algorithm.num_mini_batches=2")}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=HelpFormatter)
    p.add_argument("--task", default="nbv_houses", choices=task_names())
    p.add_argument("--num_envs", type=int, help="parallel envs per process (default "
                   f"{CUDA_DEFAULTS['num_envs']} on CUDA, {CPU_DEFAULTS['num_envs']} on CPU)")
    p.add_argument("--max_iterations", type=int, help="PPO iterations to run (default "
                   f"{CUDA_DEFAULTS['max_iterations']} on CUDA, {CPU_DEFAULTS['max_iterations']} on CPU)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--device", help="cuda, cuda:<i> or cpu (default: cuda if available, else cpu)")
    p.add_argument("--headless", action="store_true", help="accepted for legged_gym compatibility (never renders)")
    p.add_argument("--resume", action="store_true", help="continue from a checkpoint (iterations and optimizer)")
    p.add_argument("--load_run", default="-1", help="run folder name or path to resume (-1: the newest)")
    p.add_argument("--checkpoint", type=int, default=-1, help="iteration to resume (-1: the last saved)")
    p.add_argument("--init_from", default=None, metavar="FILE",
                   help="fine-tune: start from this checkpoint's actor (a policy-only file will do) with a fresh "
                        "critic, optimizer and iteration count; the task and rewards come from this command")
    p.add_argument("--critic_warmup", type=int, default=0, metavar="N",
                   help="with --init_from: the first N iterations train only the critic (the actor stays frozen)")
    p.add_argument("--experiment_name", help="default: the task name")
    p.add_argument("--run_name", default="")
    p.add_argument("--log_root", default="logs")
    p.add_argument("--logger", choices=["tensorboard", "wandb"], default="tensorboard")
    p.add_argument("--scenes", help="a split name or a mesh folder (nbv_mesh_folder needs one), or a weighted "
                                    "mixture of them, e.g. houses-train:0.5,structures-train:0.5")
    p.add_argument("--num_scenes", type=int, help="scenes in the pool (default: "
                   f"{CPU_DEFAULTS['num_scenes']} on CPU, the split's on CUDA)")
    add_up_arg(p)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override by dotted key, e.g. sim.res=32 or algorithm.learning_rate=1e-3")
    p.add_argument("--export", action="store_true", help="write exported/policy.pt (TorchScript) and policy.onnx")
    p.add_argument("--max_minutes", type=float, default=None,
                   help="wall-clock budget from start-up: stop after the iteration that spends it, and save it")
    p.add_argument("--verbose_log", action="store_true", help="also print rsl-rl's per-iteration block")
    return p


def resolve_device(requested: str | None, local_rank: int, world_size: int) -> tuple[str, str]:
    """(device, why it was chosen)."""
    if requested is None:
        cuda = torch.cuda.is_available()
        device, why = ("cuda", "CUDA is available") if cuda else ("cpu", "CUDA is not available here")
    else:
        device, why = requested, "--device"
    check_device(device)
    if device.startswith("cuda"):
        if world_size > 1:
            return f"cuda:{local_rank}", f"{why}; rank {local_rank} of {world_size}"
        return ("cuda:0" if device == "cuda" else device), why
    return device, why


def check_args(args: argparse.Namespace) -> None:
    """Refuse out-of-range numbers and contradictory options before anything is built."""
    require_at_least(args, 1, "num_envs", "max_iterations", "num_scenes")
    require_at_least(args, 0, "critic_warmup")
    require_at_least(args, -1, "checkpoint")
    if args.max_minutes is not None and not args.max_minutes >= 0:
        raise UsageError(f"--max_minutes {args.max_minutes}: must be >= 0")
    if args.init_from and args.resume:
        raise UsageError("--init_from starts a new run from an actor; --resume continues a run: give one of them.")
    if args.critic_warmup and not args.init_from:
        raise UsageError("--critic_warmup needs --init_from (a fresh actor has nothing to keep frozen).")
    if not args.resume and (args.load_run != "-1" or args.checkpoint != -1):
        raise UsageError("--load_run and --checkpoint choose what --resume continues: give --resume too.")
    if args.init_from and not os.path.isfile(args.init_from):
        raise UsageError(f"--init_from {args.init_from}: no such file.")
    if args.scenes is not None and not args.scenes.strip():
        raise UsageError(f"--scenes {args.scenes!r}: give a split name, a mesh folder or a mixture (or leave it out)")
    check_output_folder("--log_root", args.log_root)


def check_run_names(runner_cfg) -> None:
    """``UsageError`` for an experiment or run name that would put the run outside ``--log_root``."""
    for flag, name in (("--experiment_name", runner_cfg.experiment_name), ("--run_name", runner_cfg.run_name)):
        if name in (".", "..") or any(sep and sep in name for sep in ("/", os.sep, os.altsep)):
            raise UsageError(f"{flag} {name} (or --set {flag[2:]}): must be a plain folder name (no path "
                             "separators, not '.' or '..'): the run goes in <log_root>/<experiment>/<date>_<run>")


def configure(args: argparse.Namespace, defaults: dict, rank: int, say) -> tuple:
    """The task cfg and the runner cfg from the defaults, the options and the ``--set`` items (checked)."""
    task_cfg = get_task_cfg(args.task)
    runner_cfg = RunnerCfg(experiment_name=args.experiment_name or args.task, run_name=args.run_name,
                           logger=args.logger)
    runner_cfg.max_iterations = defaults["max_iterations"] if args.max_iterations is None else args.max_iterations
    task_cfg.env.num_envs = defaults["num_envs"] if args.num_envs is None else args.num_envs
    if defaults is CPU_DEFAULTS:
        say(f"Running on CPU: {CPU_DEFAULTS['num_envs']} envs, {CPU_DEFAULTS['max_iterations']} iterations, "
            f"{CPU_DEFAULTS['num_scenes']} houses and --set {' '.join(CPU_DEFAULTS['settings'])} by default "
            f"({CUDA_DEFAULTS['num_envs']} envs, {CUDA_DEFAULTS['max_iterations']} iterations and "
            f"--set {' '.join(CUDA_DEFAULTS['settings'])} on CUDA); --num_envs, --max_iterations, --num_scenes and "
            "--set override them.")
    else:
        say(f"On CUDA: --set {' '.join(defaults['settings'])} by default (a short PPO update of the large rollout; "
            "the CPU keeps the task's 5 x 4); --set overrides them.")
    if args.scenes:
        task_cfg.scenes.spec = args.scenes
    if args.num_scenes is not None:
        task_cfg.scenes.count = args.num_scenes
    elif task_cfg.scenes.count is None and defaults["num_scenes"]:  # per entry of a mixture
        task_cfg.scenes.count = defaults["num_scenes"]
    task_cfg.env.seed = args.seed
    for item in (*defaults["settings"], *args.overrides):
        try:
            apply_overrides(task_cfg, runner_cfg, [item])
        except (KeyError, TypeError, ValueError) as err:
            raise UsageError(f"--set {item}: {err.args[0] if isinstance(err, KeyError) else err}") from err
    task_cfg.env.seed += rank  # --seed or --set env.seed: each rank its own
    check_settings(task_cfg, runner_cfg)
    check_run_names(runner_cfg)
    if task_cfg.scenes.spec is None:
        raise UsageError(f"Task '{args.task}' needs --scenes DIR (a folder of meshes).")
    if runner_cfg.logger == "wandb":
        try:
            import wandb  # noqa: F401
        except ModuleNotFoundError:
            raise UsageError("--logger wandb needs the wandb package (pip install wandb), or use --logger tensorboard.")
    return task_cfg, runner_cfg


def new_log_dir(args: argparse.Namespace, experiment: str, run_name: str) -> str:
    """``<log_root>/<experiment>/<date>_<run>`` (with a numeric suffix if that exists already)."""
    stamp = datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S") + (f"_{run_name}" if run_name else "")
    log_dir = base = os.path.join(args.log_root, experiment, stamp)
    suffix = 1
    while os.path.exists(log_dir):
        log_dir, suffix = f"{base}_{suffix}", suffix + 1
    return log_dir


def clean_partial_saves(log_root: str, experiment: str, resume_path: str | None, say) -> None:
    """Remove what killed runs left mid-save: in the run being resumed every partial file, elsewhere in the
    experiment those older than 10 minutes (a younger one may be another live run's save in progress)."""
    root = os.path.join(log_root, experiment)
    resumed = os.path.dirname(os.path.abspath(resume_path)) if resume_path else None
    runs = [os.path.join(root, d) for d in sorted(os.listdir(root))] if os.path.isdir(root) else []
    removed = []
    for run in runs:
        removed += remove_partial_saves(run, 0.0 if os.path.abspath(run) == resumed else 600.0)
    if resumed and resumed not in map(os.path.abspath, runs):
        removed += remove_partial_saves(resumed)
    if removed:
        say(f"Removed {len(removed)} partial checkpoint file(s) left by an interrupted save: "
            + ", ".join(removed[:3]) + (" ..." if len(removed) > 3 else ""))


def main(argv: list[str] | None = None) -> str | None:
    """Run training; returns the run's log folder (None on ranks other than 0)."""
    started = time.monotonic()
    args = build_parser().parse_args(argv)
    check_args(args)
    world_size = int(os.getenv("WORLD_SIZE", "1"))
    rank, local_rank = int(os.getenv("RANK", "0")), int(os.getenv("LOCAL_RANK", "0"))
    say = print if rank == 0 else (lambda *a, **k: None)
    device, why = resolve_device(args.device, local_rank, world_size)
    quiet_startup()
    say(f"Device: {device} ({why})")
    if device != "cpu":
        torch.backends.cuda.matmul.allow_tf32 = True  # TF32 matmuls (cuDNN's convolutions use TF32 by default)
        torch.backends.cudnn.benchmark = True  # fixed shapes: cuDNN picks its fastest convolution algorithms once
    task_cfg, runner_cfg = configure(args, CPU_DEFAULTS if device == "cpu" else CUDA_DEFAULTS, rank, say)

    set_seed(task_cfg.env.seed)  # the one seed: the task's generator and the global ones (policy init, PPO)

    resume_path = None
    if args.resume:
        resume_path = find_checkpoint(args.log_root, runner_cfg.experiment_name, args.load_run, args.checkpoint)
        say(f"Resuming from {resume_path}")
    if rank == 0:
        clean_partial_saves(args.log_root, runner_cfg.experiment_name, resume_path, say)

    # --- env, log folder, runner
    say(f"Task {args.task} on {device}: {task_cfg.env.num_envs} envs"
        f"{f' per rank x {world_size} ranks' if world_size > 1 else ''}, scenes {task_cfg.scenes.spec}"
        f"{f' (count {task_cfg.scenes.count})' if task_cfg.scenes.count else ''}")
    scenes = load_mixture(task_cfg.scenes.spec, count=task_cfg.scenes.count, up=args.up)
    env = make_task(args.task, device=device, cfg=task_cfg, scenes=scenes)
    log_dir = new_log_dir(args, runner_cfg.experiment_name, runner_cfg.run_name) if rank == 0 else None
    train_cfg = runner_cfg.to_rsl(env.obs_groups, env.critic_groups)
    with contextlib.redirect_stdout(io.StringIO()) as model_summary:  # rsl-rl prints both models: to model.txt
        runner = NBVOnPolicyRunner(env, train_cfg, log_dir, device=device, task_name=args.task,
                                   verbose_log=args.verbose_log)
    runner.started = started  # the checkpoints' wall_seconds count from the start of train.py
    runner.add_git_repo_to_log(os.path.abspath(__file__))
    if resume_path is not None:
        runner.load(resume_path)  # before anything is written: a mismatch leaves no empty run folder
        say(f"Continuing after iteration {runner.current_learning_iteration}")
    if args.init_from:
        runner.load_actor(args.init_from)
        runner.set_critic_warmup(args.critic_warmup)
        say(f"Fine-tuning the actor of {args.init_from}"
            f"{f' (critic only for the first {args.critic_warmup} iterations)' if args.critic_warmup else ''}")
    if log_dir is not None:
        os.makedirs(log_dir)
        write_run_config(log_dir, args, argv, env, runner, runner_cfg, device, world_size, resume_path)
        with open(os.path.join(log_dir, "model.txt"), "w") as f:
            f.write(model_summary.getvalue())
        say(f"Logging to {log_dir} (model summary in model.txt)")

    if args.max_minutes is not None:
        runner.logger.deadline = started + 60.0 * args.max_minutes
    # a resumed run too: its envs start at step 0 like a fresh run's, so random first lengths keep resets staggered
    runner.learn(num_learning_iterations=runner_cfg.max_iterations, init_at_random_ep_len=True)
    if log_dir is not None and runner.last_saved is not None:
        done = runner.current_learning_iteration + 1
        say(f"Model after iteration {done}: {runner.last_saved}\n"
            f"Evaluate it with: python play.py --checkpoint {runner.last_saved}")
    if log_dir is not None and args.export:
        paths = export_policy(runner.alg.get_policy(), os.path.join(log_dir, "exported"))
        say(f"Exported {paths['jit']} and {paths['onnx']}")
    if world_size > 1 and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
    if runner.logger.interrupted:
        raise SystemExit(130)  # saved, but stopped by Ctrl-C: the shell's code for an interrupt
    return log_dir


def write_run_config(log_dir, args, argv, env, runner, runner_cfg, device, world_size, resume_path) -> None:
    """``config.yaml``: the resolved task and training config and how the run was started."""
    resolved = {
        "task": args.task,
        "task_cfg": cfg_to_dict(env.cfg),
        "runner_cfg": cfg_to_dict(runner_cfg),
        "train_cfg": runner.checkpoint_infos()["train_cfg"],
        "args": vars(args),
        "device": device,
        "world_size": world_size,
        "resumed_from": resume_path,
        "init_from": args.init_from,
        "num_scenes": len(env.scenes),
        "command": " ".join(sys.argv if argv is None else ["train.py", *argv]),
    }
    with open(os.path.join(log_dir, "config.yaml"), "w") as f:
        yaml.safe_dump(resolved, f, sort_keys=False)


if __name__ == "__main__":
    try:
        sys.exit(run_cli(main, "train.py"))
    except KeyboardInterrupt:  # a second Ctrl-C (the first stops after the iteration and saves it)
        print("\ntrain.py: interrupted; nothing saved since the last snapshot.", file=sys.stderr)
        sys.exit(130)
