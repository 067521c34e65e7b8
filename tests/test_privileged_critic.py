"""``observations.privileged_critic``: the critic's ground-truth grid against the depth points and the ground-truth
mask, a critic that borrows the actor's encoders and adds its own, and a run whose policy acts without it."""

import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from gennbv_warp.checkpoint import CheckpointMismatchError
from gennbv_warp.kernels.occupancy import END_BIAS
from gennbv_warp.policies.learned import LearnedPolicy
from gennbv_warp.policies.model import MultiSourceModel
from gennbv_warp.tasks import make_task
from gennbv_warp.tasks.config import RunnerCfg

from test_train import TINY, runs, train  # noqa: F401  (the module's tiny runs, shared)


def _task(metric: str = "scanned"):
    cfg = {"observations": {"privileged_critic": True}, "scenes": {"count": 3}, "env": {"seed": 3},
           "sim": {"res": 24, "obs_res": 24, "store_hits": True, "coverage_metric": metric}}
    return make_task("nbv_houses", scenes="houses-train", num_envs=3, device="cpu", cfg=cfg)


def _hit_cells(task, sure: set, near: set, eps: float = 1e-4) -> None:
    """Add the grid cells (env, k, j, i) of the current view's depth points to ``sure`` (nudged by END_BIAS towards
    +, as the marks are), and those of the points moved by up to ``eps`` of a cell more along each axis to ``near``
    (a point on a cell face may be marked in either cell)."""
    cfg = task.sim.cfg
    lo, hi = np.asarray(cfg.grid_lo, np.float64), np.asarray(cfg.grid_hi, np.float64)
    depth, hits = task.sim.depth.numpy(), task.sim.hits.numpy().astype(np.float64)
    for n in range(task.num_envs):
        u = (hits[n][depth[n] < cfg.far] - lo) / (hi - lo) * cfg.grid_res + END_BIAS
        for cells, offsets in ((sure, [np.zeros(3)]), (near, [np.array(o) * eps for o in np.ndindex(3, 3, 3)])):
            for o in offsets:
                ijk = np.floor(u + (o if cells is sure else o - eps)).astype(int)
                ijk = ijk[((ijk >= 0) & (ijk < cfg.grid_res)).all(axis=1)]
                cells.update((n, int(k), int(j), int(i)) for i, j, k in ijk)


def _mask(cells: set, shape) -> np.ndarray:
    out = np.zeros(shape, bool)
    for c in cells:
        out[c] = True
    return out


def test_the_privileged_grid_is_the_ground_truth_less_the_cells_a_depth_point_fell_in():
    task = _task()
    sure, near = set(), set()
    _hit_cells(task, sure, near)  # the first view, rendered at reset
    torch.manual_seed(0)
    for _ in range(3):
        obs = task.step(torch.rand(3, 5) * 2.0 - 1.0)[0]
        _hit_cells(task, sure, near)
    grid = obs["privileged"]
    r = task.sim.cfg.grid_res
    assert grid.dtype == torch.uint8 and grid.shape == (3, 2, r, r, r)
    gt = task.sim.gt_mask.numpy().astype(bool)
    np.testing.assert_array_equal(grid[:, 1].numpy().astype(bool), gt)
    uncovered = grid[:, 0].numpy().astype(bool)
    surely_left, maybe_left = gt & ~_mask(near, gt.shape), gt & ~_mask(sure, gt.shape)
    assert (surely_left <= uncovered).all() and (uncovered <= maybe_left).all()
    assert (maybe_left & ~surely_left).sum() < 0.02 * gt.sum()  # only cells on faces where a point lies
    remaining = grid[:, 0].flatten(1).sum(1).float() / grid[:, 1].flatten(1).sum(1).float()
    assert torch.allclose(1.0 - remaining, task.sim.scanned_coverage, atol=1e-6)
    assert 0.05 < float(remaining.min()) and float(remaining.max()) < 0.95
    assert "privileged" not in task.obs_groups and task.critic_groups == ["privileged"]


def test_with_the_occupancy_metric_the_cells_to_cover_are_those_not_yet_occupied():
    task = _task("occupancy")
    torch.manual_seed(1)
    obs = task.step(torch.rand(3, 5) * 2.0 - 1.0)[0]
    gt = task.sim.gt_mask.bool()
    occupied = task.sim.voxel_class == 2
    assert torch.equal(obs["privileged"][:, 0].bool(), gt & ~occupied)
    left = obs["privileged"][:, 0].flatten(1).sum(1).float() / gt.flatten(1).sum(1).float()
    assert torch.allclose(1.0 - left, task.sim.occupancy_coverage, atol=1e-6)


def test_uncovered_into_refuses_a_buffer_it_cannot_write_in_one_line():
    task = _task()
    r = task.sim.cfg.grid_res
    for bad in (torch.zeros(3, 2, r, r, r), torch.zeros(2, 2, r, r, r, dtype=torch.uint8),
                torch.zeros(3, 2, r, r, 2 * r, dtype=torch.uint8)[..., ::2]):
        with pytest.raises(ValueError, match="contiguous uint8 buffer of shape"):
            task.sim.uncovered_into(bad)


def test_an_evaluation_task_has_no_privileged_group():
    cfg = {"observations": {"privileged_critic": True}, "scenes": {"count": 2}, "sim": {"res": 24, "obs_res": 24}}
    task = make_task("nbv_houses", scenes="houses-train", num_envs=2, device="cpu", cfg=cfg, eval_views=3)
    assert "privileged" not in task.get_observations().keys() and task.critic_groups == []


def _models(obs: TensorDict):
    train_cfg = RunnerCfg().to_rsl(["grid", "poses"], ["privileged"])
    groups, model = train_cfg["obs_groups"], dict(train_cfg["critic"])
    model.pop("class_name")
    actor = MultiSourceModel(obs, groups, "actor", 5, **{k: v for k, v in train_cfg["actor"].items()
                                                          if k != "class_name"})
    critic = MultiSourceModel(obs, groups, "critic", 1, cnns=actor.cnns, **model)
    return actor, critic


def test_the_critic_borrows_the_actors_encoders_and_owns_the_privileged_one():
    g = torch.Generator().manual_seed(0)
    obs = TensorDict({"grid": torch.rand(4, 4, 8, 8, 8, generator=g), "poses": torch.rand(4, 3, 6, generator=g),
                      "privileged": torch.randint(0, 2, (4, 2, 8, 8, 8), generator=g, dtype=torch.uint8)},
                     batch_size=[4])
    actor, critic = _models(obs)
    assert critic.cnns["grid"] is actor.cnns["grid"] and "privileged" not in actor.cnns
    shared = {id(p) for p in actor.parameters()}
    own = [p for p in critic.parameters()]
    assert not any(id(p) in shared for p in own)
    assert {id(p) for p in critic.cnns["privileged"].parameters()} <= {id(p) for p in own}
    with torch.no_grad():
        a, v = actor(obs), critic(obs)
        handed = critic(obs)  # no handoff this time: the critic encodes the shared groups itself
        other = obs.clone()
        other["privileged"] = 1 - other["privileged"]
        a2, v2 = actor(other), critic(other)
        actor(obs)
        v_after_handoff = critic(obs)
    assert torch.allclose(v, handed) and torch.allclose(v, v_after_handoff)
    assert torch.equal(a, a2) and not torch.allclose(v, v2)  # only the critic reads it
    assert set(critic.state_dict()) >= {"cnns.privileged.linear.0.weight", "cnns.grid.linear.0.weight"}


def test_a_run_with_a_privileged_critic_ships_a_policy_that_acts_without_it(runs, tmp_path):  # noqa: F811
    _, plain, _ = runs
    args = [*TINY, "--log_root", str(tmp_path / "logs"), "--set", "observations.privileged_critic=true"]
    tuned = train.main([*args, "--init_from", f"{plain}/model_2.pt", "--critic_warmup", "1", "--run_name", "tuned"])
    resumed = train.main([*args, "--resume", "--load_run", os.path.basename(tuned), "--run_name", "resumed"])
    data = torch.load(f"{resumed}/model_4.pt", weights_only=True)
    assert any(k.startswith("cnns.privileged.") for k in data["critic_state_dict"])
    assert not any("privileged" in k for k in data["actor_state_dict"])
    assert "privileged" not in data["infos"]["obs_shapes"]
    policy = LearnedPolicy.from_checkpoint(f"{resumed}/model_4.pt")
    env = make_task(policy.task_name, scenes="houses-train", eval_views=2, cfg=policy.task_cfg, num_envs=2)
    obs = env.reset()
    policy.reset(env)
    assert policy.act(env, obs).shape == (2, 5)
    with pytest.raises(CheckpointMismatchError):  # its critic has the privileged encoder, a plain run's has not
        train.main([*TINY, "--log_root", str(tmp_path / "logs"), "--resume", "--load_run", os.path.basename(tuned)])
