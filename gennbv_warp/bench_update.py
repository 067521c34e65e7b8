"""Benchmark of the learning side of an iteration: batched policy inference over a rollout and the PPO update.

    python -m gennbv_warp.bench_update [--device D] [--num_envs N] [--steps T] [--variants a,b,...] [--json FILE]

It builds rsl-rl's PPO exactly as ``train.py`` does (``RunnerCfg.to_rsl`` -> ``PPO.construct_algorithm``), with the
nbv_houses observation shapes (grid [4, 20, 20, 20], frames [2, 64, 64], poses [101, 6]) filled with random values,
and no simulator (so it runs without Warp). Per variant it times, after a warm-up iteration:

- ``inference``: T x (``alg.act`` + ``alg.process_env_step``) over N envs, as in the rollout;
- ``update``: ``alg.compute_returns`` + ``alg.update()`` (epochs x mini-batches over the N x T samples).

Variants (``VARIANTS``; each sets every option it times):

- ``fp32``: separate encoders, no TF32 anywhere, no cuDNN autotune; ``tf32``: + TF32 and autotune;
  ``tf32_cl``: + channels-last activations (the shipped checkpoint's settings, as train.py runs them now);
- ``shared`` (shared encoders), ``bf16`` (mixed precision), ``bf16_cl``, ``bf16_shared``, ``bf16_shared_half``
  (grid stored as float16), ``cl`` (bf16 + shared + channels-last);
- ``grid_k2`` / ``patch``: kernel = stride convolutions for the grid / grid and frames (bf16 + shared),
  ``patch_half``, ``patch_cl`` (train.py's network on CUDA, with the task's update of 5 epochs x 4 mini-batches, as
  every variant but the next); ``patch_cl_2x2``: train.py's defaults on CUDA (2 epochs x 2 mini-batches);
  ``tanh`` / ``beta``: ``patch_cl`` with the tanh-bounded Gaussian mean / the Beta distribution (every other
  variant: the unbounded Gaussian);
- ``compile`` / ``patch_compile``: + ``torch.compile``; ``patch_cl_compile``: ``patch_cl`` + ``torch.compile``.

``--profile V`` prints V's top CUDA kernels in one update. Compare the rows of one run only: they share the card
and the process.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
import time

import torch
from tensordict import TensorDict

from gennbv_warp.cli import UsageError, check_device, check_output_file, require_at_least, run_cli
from gennbv_warp.tasks.config import RunnerCfg, set_by_path

# every variant states each setting it times (the defaults of RunnerCfg may change)
_BASE = {"algorithm.use_mixed_precision": False, "algorithm.share_cnn_encoders": False,
         "policy.distribution": "gaussian", "policy.bounded_mean": False, "policy.channels_last": False,
         "policy.grid_kernels": [3, 3], "policy.frame_kernels": [8, 4],
         "algorithm.num_learning_epochs": 5, "algorithm.num_mini_batches": 4}
_MP_SHARED = {**_BASE, "algorithm.use_mixed_precision": True, "algorithm.share_cnn_encoders": True}
_PATCH = {"policy.grid_kernels": [2, 2], "policy.frame_kernels": [4, 2]}
_CL = {"policy.channels_last": True}
# name -> (TF32 + cuDNN autotune, train-cfg overrides, grid dtype, torch.compile mode)
VARIANTS = {
    "fp32": (False, _BASE, torch.float32, None),
    "tf32": (True, _BASE, torch.float32, None),
    "tf32_cl": (True, {**_BASE, **_CL}, torch.float32, None),
    "shared": (True, {**_BASE, "algorithm.share_cnn_encoders": True}, torch.float32, None),
    "bf16": (True, {**_BASE, "algorithm.use_mixed_precision": True}, torch.float32, None),
    "bf16_cl": (True, {**_BASE, "algorithm.use_mixed_precision": True, **_CL}, torch.float32, None),
    "bf16_shared": (True, _MP_SHARED, torch.float32, None),
    "bf16_shared_half": (True, _MP_SHARED, torch.float16, None),
    "grid_k2": (True, {**_MP_SHARED, "policy.grid_kernels": [2, 2]}, torch.float32, None),
    "patch": (True, {**_MP_SHARED, **_PATCH}, torch.float32, None),
    "patch_half": (True, {**_MP_SHARED, **_PATCH}, torch.float16, None),
    "patch_cl": (True, {**_MP_SHARED, **_PATCH, **_CL}, torch.float32, None),
    # train.py's update on CUDA (CUDA_DEFAULTS): 2 epochs x 2 mini-batches
    "patch_cl_2x2": (True, {**_MP_SHARED, **_PATCH, **_CL, "algorithm.num_learning_epochs": 2,
                            "algorithm.num_mini_batches": 2}, torch.float32, None),
    "cl": (True, {**_MP_SHARED, **_CL}, torch.float32, None),
    "tanh": (True, {**_MP_SHARED, **_PATCH, **_CL, "policy.bounded_mean": True}, torch.float32, None),
    "beta": (True, {**_MP_SHARED, **_PATCH, **_CL, "policy.distribution": "beta"}, torch.float32, None),
    "compile": (True, _MP_SHARED, torch.float16, "default"),
    "patch_compile": (True, {**_MP_SHARED, **_PATCH}, torch.float16, "default"),
    "patch_cl_compile": (True, {**_MP_SHARED, **_PATCH, **_CL}, torch.float32, "default"),
}


class _ShapeOnlyEnv:
    """What ``PPO.construct_algorithm`` reads of a VecEnv."""

    def __init__(self, num_envs: int, num_actions: int) -> None:
        self.num_envs, self.num_actions = num_envs, num_actions


def make_obs(num_envs: int, device: str, grid_dtype: torch.dtype, gen: torch.Generator) -> TensorDict:
    """Random observations of the nbv_houses shapes (values in the task's ranges)."""
    grid = torch.rand(num_envs, 4, 20, 20, 20, device=device, generator=gen) * 2 - 1
    grid[:, 0] = grid[:, 0].abs()
    frames = torch.rand(num_envs, 2, 64, 64, device=device, generator=gen)
    poses = torch.rand(num_envs, 101, 6, device=device, generator=gen) * 2 - 1
    return TensorDict({"grid": grid.to(grid_dtype), "frames": frames, "poses": poses}, batch_size=[num_envs],
                      device=device)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def run_variant(name: str, num_envs: int, steps: int, device: str, iters: int, keep: dict | None = None) -> dict:
    tf32, overrides, grid_dtype, compile_mode = VARIANTS[name]
    torch.backends.cuda.matmul.allow_tf32 = tf32
    torch.backends.cudnn.allow_tf32 = tf32
    torch.backends.cudnn.benchmark = tf32
    cfg = RunnerCfg(num_steps_per_env=steps)
    for key, value in overrides.items():
        set_by_path(cfg, key, value)
    gen = torch.Generator(device=device).manual_seed(0)
    obs = [make_obs(num_envs, device, grid_dtype, gen) for _ in range(2)]  # the task's two alternating buffers
    train_cfg = cfg.to_rsl(list(obs[0].keys()))
    train_cfg["multi_gpu"] = None
    if compile_mode:
        train_cfg["torch_compile_mode"] = compile_mode
    from rsl_rl.algorithms import PPO

    with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints both models
        alg = PPO.construct_algorithm(obs[0], _ShapeOnlyEnv(num_envs, 5), train_cfg, device)
    alg.train_mode()
    rewards = torch.rand(num_envs, device=device, generator=gen)
    dones = torch.rand(num_envs, device=device, generator=gen) < 0.01
    extras = {"time_outs": torch.zeros(num_envs, device=device)}
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    times = {"inference": [], "update": []}
    losses = {}
    for it in range(iters + 1):
        _sync(device)
        t0 = time.perf_counter()
        with torch.inference_mode():
            for t in range(steps):
                alg.act(obs[t % 2])
                alg.process_env_step(obs[(t + 1) % 2], rewards, dones, extras)
            alg.compute_returns(obs[steps % 2])
        _sync(device)
        t1 = time.perf_counter()
        losses = alg.update()
        _sync(device)
        t2 = time.perf_counter()
        if it > 0:  # iteration 0 warms up (cuDNN autotune, compilation)
            times["inference"].append(t1 - t0)
            times["update"].append(t2 - t1)
    samples = num_envs * steps
    inference, update = min(times["inference"]), min(times["update"])
    out = {
        "variant": name,
        "inference_s": inference,
        "update_s": update,
        "learning_env_steps_per_s": samples / (inference + update),
        "update_samples_per_s": samples / update,
        "losses": {k: float(v) for k, v in losses.items()},
        "peak_gib": torch.cuda.max_memory_allocated() / 2**30 if device.startswith("cuda") else None,
    }
    if keep is not None:  # the caller keeps the filled algorithm (profiling)
        keep["alg"] = alg
        return out
    del alg, obs
    if device.startswith("cuda"):
        torch.cuda.empty_cache()
    return out


def profile_update(name: str, num_envs: int, steps: int, device: str, top: int = 15) -> str:
    """The ``top`` kernels by device time in one PPO update of variant ``name`` (torch.profiler)."""
    from torch.profiler import ProfilerActivity, profile

    holder = {}
    run_variant(name, num_envs, steps, device, iters=1, keep=holder)
    alg = holder["alg"]
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        alg.update()
        _sync(device)
    return prof.key_averages().table(sort_by="self_cuda_time_total" if device.startswith("cuda") else
                                     "self_cpu_time_total", row_limit=top, max_name_column_width=60)


def report(rows: list[dict], num_envs: int, steps: int, device: str, sim_step_ms: float | None) -> str:
    name = torch.cuda.get_device_name() if device.startswith("cuda") else "CPU"
    lines = [f"gennbv-warp update bench: {name}, {num_envs} envs x {steps} steps = {num_envs * steps} "
             "samples/iteration",
             f"{'variant':<18}{'inference s':>12}{'update s':>10}{'learn env-steps/s':>19}{'peak GiB':>10}"
             + (f"{'+ sim: env-steps/s':>20}" if sim_step_ms else "")]
    for r in rows:
        line = (f"{r['variant']:<18}{r['inference_s']:>12.3f}{r['update_s']:>10.3f}"
                f"{r['learning_env_steps_per_s']:>19,.0f}{(r['peak_gib'] or 0):>10.1f}")
        if sim_step_ms:
            total = r["inference_s"] + r["update_s"] + steps * sim_step_ms / 1e3
            line += f"{num_envs * steps / total:>20,.0f}"
        lines.append(line)
    if sim_step_ms:
        lines.append(f"(+ sim: adds {steps} x {sim_step_ms} ms of simulator step per iteration, an estimate)")
    return "\n".join(lines)


def check_args(args: argparse.Namespace) -> list[str]:
    """The variants to time, after ``UsageError`` for a count out of range, a device this machine lacks, a variant
    (of ``--variants`` or ``--profile``) that is not in ``VARIANTS``, no variant at all, or a ``--json`` file that
    cannot be written: before any model is built."""
    check_device(args.device)
    require_at_least(args, 1, "num_envs", "steps", "iters")
    if args.sim_step_ms is not None and not (math.isfinite(args.sim_step_ms) and args.sim_step_ms >= 0):
        raise UsageError(f"--sim_step_ms {args.sim_step_ms}: must be a finite number >= 0")
    names = [v for v in args.variants.split(",") if v.strip()]
    for flag, given in (("--variants", names), ("--profile", [args.profile] if args.profile else [])):
        unknown = [v for v in given if v not in VARIANTS]
        if unknown:
            raise UsageError(f"{flag} {','.join(unknown)}: no such variant; choose from {', '.join(VARIANTS)}")
    if not names:
        raise UsageError(f"--variants {args.variants!r}: names no variant; choose from {', '.join(VARIANTS)}")
    check_output_file("--json", args.json, new_folders=False)  # the JSON is written into an existing folder
    return names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gennbv_warp.bench_update", description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--num_envs", type=int, default=None, help="default: 4096 on CUDA, 32 on CPU")
    ap.add_argument("--steps", type=int, default=24, help="rollout steps per env (RunnerCfg.num_steps_per_env)")
    ap.add_argument("--variants", default="fp32,tf32,tf32_cl,bf16_cl,bf16_shared,patch_cl",
                    help=f"comma-separated, of {', '.join(VARIANTS)}")
    ap.add_argument("--iters", type=int, default=2, help="timed iterations per variant (the best is kept)")
    ap.add_argument("--sim_step_ms", type=float, default=None,
                    help="simulator step time to add per rollout step for an end-to-end estimate")
    ap.add_argument("--profile", default=None, metavar="VARIANT", help="also profile one update of VARIANT")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    names = check_args(args)
    num_envs = args.num_envs or (4096 if args.device.startswith("cuda") else 32)
    rows = []
    for name in names:
        print(f"[bench_update] {name} ...", flush=True)
        rows.append(run_variant(name, num_envs, args.steps, args.device, args.iters))
        r = rows[-1]
        print(f"[bench_update] {name}: inference {r['inference_s']:.3f} s, update {r['update_s']:.3f} s", flush=True)
    print(report(rows, num_envs, args.steps, args.device, args.sim_step_ms))
    if args.profile:
        print(profile_update(args.profile, num_envs, args.steps, args.device))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": args.device, "num_envs": num_envs, "steps": args.steps, "rows": rows}, f, indent=2)
        print(f"[bench_update] wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "python -m gennbv_warp.bench_update"))
