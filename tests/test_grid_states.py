"""``observations.grid_states``: the grid's three state channels (unknown / free / occupied) against the simulator's
own voxel classes, and an actor trained without them starting a fine-tune with them (``train.py --init_from``)."""

import os

import pytest
import torch
from tensordict import TensorDict

from gennbv_warp.checkpoint import CheckpointMismatchError, with_grid_states
from gennbv_warp.policies.learned import LearnedPolicy
from gennbv_warp.tasks import make_task

from test_train import TINY, runs, train  # noqa: F401  (the module's tiny runs, shared)


def _task(grid_states: bool):
    cfg = {"observations": {"grid_states": grid_states}, "sim": {"res": 24, "obs_res": 24}, "scenes": {"count": 3},
           "env": {"seed": 5}}
    return make_task("nbv_houses", scenes="houses-train", num_envs=3, device="cpu", cfg=cfg)


def test_the_state_channels_are_the_voxel_classes_one_hot_and_leave_the_rest_as_it_was():
    plain_task, task = _task(False), _task(True)
    torch.manual_seed(0)
    for _ in range(4):
        actions = torch.rand(3, 5) * 2.0 - 1.0
        plain_obs = plain_task.step(actions)[0]
        obs = task.step(actions)[0]
    grid = obs["grid"]
    assert grid.shape == (3, 7, 20, 20, 20) and plain_obs["grid"].shape == (3, 4, 20, 20, 20)
    assert torch.equal(grid[:, :4], plain_obs["grid"])
    cls = task.sim.voxel_class  # 0 unknown, 1 free, 2 occupied
    one_hot = torch.stack([cls == k for k in range(3)], dim=1).float()
    assert torch.equal(grid[:, 4:], one_hot)
    assert all(int((cls == k).sum()) > 0 for k in range(3))  # every state occurs in the compared grids


def test_an_actor_without_states_starts_a_run_with_them_acting_as_it_did(runs, tmp_path):  # noqa: F811
    _, first, _ = runs
    src = os.path.join(first, "model_2.pt")
    args = [*TINY, "--log_root", str(tmp_path / "logs"), "--init_from", src, "--critic_warmup", "2"]
    run = train.main([*args, "--set", "observations.grid_states=true", "--run_name", "states"])
    out = os.path.join(run, "model_2.pt")
    before, after = (torch.load(p, weights_only=True) for p in (src, out))
    w0, w1 = before["actor_state_dict"]["cnns.grid.conv.0.weight"], after["actor_state_dict"]["cnns.grid.conv.0.weight"]
    assert w0.shape[1] == 4 and w1.shape[1] == 7
    assert torch.equal(w1[:, :4], w0) and not w1[:, 4:].any()  # frozen by the warm-up: still the start
    assert after["infos"]["obs_shapes"]["grid"] == [7, 8, 8, 8]
    assert after["infos"]["task_cfg"]["observations"]["grid_states"] is True

    old, new = LearnedPolicy.from_checkpoint(src), LearnedPolicy.from_checkpoint(out)
    g = torch.Generator().manual_seed(1)
    obs = {k: torch.rand(5, *v, generator=g) for k, v in new.obs_shapes.items()}
    states = torch.randint(0, 3, (5, 8, 8, 8), generator=g)
    obs["grid"][:, 4:] = torch.stack([states == k for k in range(3)], dim=1).float()
    with torch.no_grad():
        a_new = new.model(TensorDict(obs, batch_size=[5]))
        a_old = old.model(TensorDict({**obs, "grid": obs["grid"][:, :4]}, batch_size=[5]))
    assert torch.allclose(a_new, a_old, atol=1e-6)

    with pytest.raises(CheckpointMismatchError):  # no way back: the states' weights would be dropped
        train.main([*TINY, "--log_root", str(tmp_path / "logs"), "--init_from", out, "--run_name", "back"])


def test_with_grid_states_leaves_every_other_checkpoint_as_it_is():
    weight = torch.ones(2, 4, 2, 2, 2)
    data = {"actor_state_dict": {"cnns.grid.conv.0.weight": weight}, "infos": {"obs_shapes": {"grid": [4, 8, 8, 8]}}}
    for now in ([4, 8, 8, 8], [7, 10, 10, 10], [5, 8, 8, 8], None):
        current = {"obs_shapes": {} if now is None else {"grid": now}}
        assert with_grid_states(data, current) is data
    grown = with_grid_states(data, {"obs_shapes": {"grid": [7, 8, 8, 8]}})
    assert grown["actor_state_dict"]["cnns.grid.conv.0.weight"].shape == (2, 7, 2, 2, 2)
    assert data["infos"]["obs_shapes"]["grid"] == [4, 8, 8, 8]  # the input is not changed in place
