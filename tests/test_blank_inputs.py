"""Input ablations: ``blank_observations`` against hand-built blanks, and a blanked policy's actions blind to the
blanked source."""

import os
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict

from gennbv_warp.policies.learned import LearnedPolicy, blank_observations

SHIPPED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "checkpoints", "nbv_houses.pt")


def _obs(channels: int = 7, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    poses = torch.rand(2, 6, 6, generator=g)
    poses[..., 5] = torch.tensor([[1, 1, 1, 0, 0, 0], [1, 0, 0, 0, 0, 0]], dtype=torch.float32)
    poses[poses[..., 5] == 0] = 0.0
    return TensorDict({"grid": torch.rand(2, channels, 3, 3, 3, generator=g),
                       "frames": torch.rand(2, 2, 4, 4, generator=g), "poses": poses}, batch_size=[2])


def test_blanks_are_an_unknown_grid_black_frames_and_the_newest_pose_alone():
    obs = _obs()
    before = obs.clone()
    out = blank_observations(obs, ("grid", "frames", "poses"))
    assert (obs == before).all()  # the input stays as it was
    assert (out["grid"][:, 0] == 0.5).all() and torch.equal(out["grid"][:, 1:4], obs["grid"][:, 1:4])
    assert (out["grid"][:, 4] == 1).all() and not out["grid"][:, 5:].any()
    assert not out["frames"].any()
    expected = torch.zeros_like(obs["poses"])
    expected[0, 0], expected[1, 0] = obs["poses"][0, 2], obs["poses"][1, 0]
    assert torch.equal(out["poses"], expected)
    only_frames = blank_observations(obs, ("frames",))
    assert torch.equal(only_frames["grid"], obs["grid"]) and torch.equal(only_frames["poses"], obs["poses"])
    plain_grid = blank_observations(_obs(channels=4), ("grid",))["grid"]
    assert (plain_grid[:, 0] == 0.5).all() and plain_grid.shape[1] == 4


class _Env:
    """What ``LearnedPolicy.act`` reads of a task: no rejected move, and the actions as the poses."""

    def __init__(self, n: int) -> None:
        self.sim = SimpleNamespace(collided=torch.zeros(n))
        self.device = "cpu"

    def actions_to_poses(self, actions):
        return actions


def test_a_blanked_policy_acts_the_same_whatever_the_blanked_source_holds():
    policy = LearnedPolicy.from_checkpoint(SHIPPED)
    g = torch.Generator().manual_seed(3)
    obs = TensorDict({k: torch.rand(4, *v, generator=g) for k, v in policy.obs_shapes.items()}, batch_size=[4])
    other = obs.clone()
    other["grid"][:, 0] = torch.rand(other["grid"][:, 0].shape, generator=g)
    env = _Env(4)
    assert not torch.allclose(policy.act(env, obs), policy.act(env, other))
    policy.blanking(["grid"])
    assert torch.equal(policy.act(env, obs), policy.act(env, other))
    assert policy.name == "learned, grid blanked"
    assert policy.blanking([]).name == "learned" and policy.blank == ()
    with pytest.raises(ValueError, match="depth is not an observation source"):
        policy.blanking(["depth"])
