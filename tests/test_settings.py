"""``cli.check_settings``: ``--set`` values out of range are refused up front with one line naming the key, and
``set_seed`` refuses a seed numpy cannot take."""

import re

import pytest

from gennbv_warp.cli import UsageError, check_settings
from gennbv_warp.tasks import RunnerCfg, get_task_cfg, set_seed
from gennbv_warp.tasks.config import apply_overrides


def settings(*items):
    task_cfg, runner_cfg = get_task_cfg("nbv_houses"), RunnerCfg()
    task_cfg.env.num_envs = 2
    apply_overrides(task_cfg, runner_cfg, list(items))
    return task_cfg, runner_cfg


@pytest.mark.parametrize("items, named", [
    (["policy.grid_kernels=[100,100]"], "policy.grid_kernels=[100, 100] with sim.grid_res=20: kernel 100 of conv "
                                        "layer 1 is larger than its input (20 wide)"),
    (["policy.grid_kernels=[2,11]"], "kernel 11 of conv layer 2 is larger than its input (10 wide)"),
    (["policy.grid_channels=[16,32,32]"], "policy.grid_channels=[16, 32, 32] and policy.grid_kernels=[2, 2]: 3 "
                                          "channel counts and 2 kernels: needs one of each a conv layer, 1 to 3"),
    (["policy.frame_channels=[8,16,32]", "policy.frame_kernels=[4,2,2]"], "policy.frame_channels=[8, 16, 32] and "
     "policy.frame_kernels=[4, 2, 2]: 3 channel counts and 3 kernels: needs one of each a conv layer, 1 to 2 layers"),
    (["policy.frame_kernels=[4,40]"], "policy.frame_kernels=[4, 40] with sim.obs_res=64: kernel 40 of conv layer 2"),
    (["sim.c_free=5"], "sim.c_free=5: must be < 0"),
    (["sim.c_occ=-1"], "sim.c_occ=-1: must be > 0"),
    (["algorithm.gamma=2"], "algorithm.gamma=2.0: must be in (0, 1]"),
    (["algorithm.gamma=0"], "algorithm.gamma=0.0: must be in (0, 1]"),
    (["algorithm.lam=5"], "algorithm.lam=5.0: must be in [0, 1]"),
    (["algorithm.value_loss_coef=-1"], "algorithm.value_loss_coef=-1.0: must be >= 0"),
    (["algorithm.desired_kl=-0.01"], "algorithm.desired_kl=-0.01: must be > 0"),
    (["domain_rand.scale_range=[2,1]"], "domain_rand.scale_range=[2, 1]: must be [low, high] with 0 < low"),
    (["domain_rand.yaw_range=[1,0]"], "domain_rand.yaw_range=[1, 0]: must be [low, high] with low <= high"),
    (["teacher.envs=5"], "teacher.envs=5: must be <= env.num_envs (2"),
    (["rewards.scales.collision=nan"], "rewards.scales.collision=nan: must be a finite number"),
    (["rewards.scales.coverage=inf"], "rewards.scales.coverage=inf: must be a finite number"),
    (["num_steps_per_env=1"], "algorithm.num_mini_batches=4: more than the rollout's 2 samples "
                              "(num_envs 2 x num_steps_per_env 1)"),
])
def test_out_of_range_settings_are_refused_naming_the_key(items, named):
    check_settings(*settings())  # the defaults (with 2 envs) pass
    with pytest.raises(UsageError, match=re.escape(named)):
        check_settings(*settings(*items))


@pytest.mark.parametrize("items", [
    ["algorithm.gamma=1", "algorithm.lam=0", "algorithm.value_loss_coef=0"],
    ["domain_rand.scale_range=[1,1]"],
    ["teacher.envs=2", "algorithm.teacher_coef=0.5"],
    ["num_steps_per_env=2", "algorithm.num_mini_batches=4"],
    ["sim.grid_res=8", "policy.grid_kernels=[3,3]"],  # layer 2's input: 4 cells
    ["sim.grid_res=40", "policy.grid_channels=[16,32,32]", "policy.grid_kernels=[2,2,2]"],  # a third grid layer
])
def test_settings_at_their_bounds_pass(items):
    check_settings(*settings(*items))


@pytest.mark.parametrize("seed", [-1, 2**32])
def test_a_seed_numpy_cannot_take_is_named(seed):
    with pytest.raises(UsageError, match=re.escape(f"seed {seed} (--seed or --set env.seed): must be between 0 "
                                                   "and 2**32 - 1")):
        set_seed(seed)
    set_seed(2**32 - 1)
