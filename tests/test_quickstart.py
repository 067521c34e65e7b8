"""The CPU quickstart's defaults are what the README's quickstart says they are (no training: config only)."""

import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import train  # noqa: E402

# The README's quickstart sentence, e.g. "On a CPU it says so and uses 16 envs, 16 houses, 30-view episodes at a
# 32² camera and 150 iterations, with an fp32 update and the orbit action frame".
README_CPU = re.compile(r"On a CPU it says so and uses (\d+) envs, (\d+) houses, (\d+)-view episodes at a (\d+)² "
                        r"camera and (\d+) iterations, with an (fp32|bf16) update and the (box|orbit) action "
                        r"frame".replace(" ", r"\s+"))


def readme_cpu_numbers() -> dict:
    with open(os.path.join(ROOT, "README.md")) as f:
        found = README_CPU.search(f.read())
    assert found, "README's quickstart no longer says what the CPU run uses"
    *counts, update, frame = found.groups()
    keys = ("num_envs", "num_scenes", "max_episode_length", "res", "max_iterations")
    return {**dict(zip(keys, map(int, counts))), "bf16": update == "bf16", "frame": frame}


def configure_cpu(*argv: str):
    args = train.build_parser().parse_args(list(argv))
    lines = []
    task_cfg, runner_cfg = train.configure(args, train.CPU_DEFAULTS, 0, lines.append)
    return task_cfg, runner_cfg, lines


def test_cpu_defaults_are_what_the_readme_says():
    readme = readme_cpu_numbers()
    task_cfg, runner_cfg, lines = configure_cpu()
    assert {"num_envs": task_cfg.env.num_envs, "num_scenes": task_cfg.scenes.count,
            "max_episode_length": task_cfg.env.max_episode_length, "res": task_cfg.sim.res,
            "max_iterations": runner_cfg.max_iterations, "bf16": runner_cfg.algorithm.use_mixed_precision,
            "frame": task_cfg.actions.mode} == readme
    assert len(lines) == 1 and lines[0].startswith("Running on CPU:")  # said once
    for setting in train.CPU_DEFAULTS["settings"]:
        assert setting in lines[0]


def test_command_line_overrides_the_cpu_defaults_and_cuda_changes_only_the_update():
    task_cfg, runner_cfg, _ = configure_cpu("--num_envs", "4", "--max_iterations", "3", "--num_scenes", "2",
                                            "--set", "env.max_episode_length=7", "--set", "sim.res=24")
    assert (task_cfg.env.num_envs, runner_cfg.max_iterations, task_cfg.scenes.count) == (4, 3, 2)
    assert (task_cfg.env.max_episode_length, task_cfg.sim.res) == (7, 24)
    args = train.build_parser().parse_args([])
    lines = []
    cuda_cfg, cuda_runner = train.configure(args, train.CUDA_DEFAULTS, 0, lines.append)
    fresh = train.get_task_cfg("nbv_houses")
    assert len(lines) == 1 and lines[0].startswith("On CUDA:")
    assert cuda_runner.max_iterations == 1500 and cuda_cfg.env.num_envs == 4096
    # the short PPO update of the large rollout is CUDA's alone; the CPU keeps the task's
    assert (cuda_runner.algorithm.num_learning_epochs, cuda_runner.algorithm.num_mini_batches) == (2, 2)
    assert (runner_cfg.algorithm.num_learning_epochs, runner_cfg.algorithm.num_mini_batches) == (
        train.RunnerCfg().algorithm.num_learning_epochs, train.RunnerCfg().algorithm.num_mini_batches)
    assert (cuda_cfg.env.max_episode_length, cuda_cfg.sim.res) == (fresh.env.max_episode_length, fresh.sim.res)
