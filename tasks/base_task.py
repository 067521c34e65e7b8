"""The base task in legged_gym's manner, implementing rsl-rl's ``VecEnv``.

A subclass supplies the physics (here: the sensing simulator) and the named reward terms ``_reward_<name>``; this
class owns the generic buffers and the step order:

    step(actions): pre_physics_step(actions) -> physics_step() -> post_physics_step()
    post_physics_step: episode_length_buf += 1 -> check_termination() -> compute_reward() -> post_reward_step()
                       -> reset_idx(done envs, when auto_reset) -> compute_observations()

The reward is the sum of the ``_reward_<name>`` terms whose scale in ``cfg.rewards.scales`` is non-zero, each term
times its scale; every term's per-episode sum is logged at reset as ``extras["log"]["Episode_Reward/<name>"]``.
"""

from __future__ import annotations

import dataclasses
from abc import abstractmethod

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from gennbv_warp.env_ids import env_indices


class BaseTask(VecEnv):
    """Generic buffers, auto-reset and reward-term bookkeeping of a batched task.

    Attributes (all [N] on ``device``): ``rew_buf`` float, ``reset_buf`` bool (the dones), ``time_out_buf`` bool,
    ``episode_length_buf`` long (re-read every step: rsl-rl's runner may replace it). ``extras`` holds
    ``time_outs`` and ``log`` (a new dict every step, as rsl-rl's logger keeps one reference per step).
    """

    auto_reset: bool = True

    def __init__(self, cfg, num_envs: int, num_actions: int, max_episode_length: int, device: str = "cpu") -> None:
        self.cfg = cfg
        self.device = device
        self.num_envs = int(num_envs)
        self.num_actions = int(num_actions)
        self.max_episode_length = int(max_episode_length)
        n = self.num_envs
        self.rew_buf = torch.zeros(n, dtype=torch.float32, device=device)
        self.reset_buf = torch.zeros(n, dtype=torch.bool, device=device)
        self.time_out_buf = torch.zeros(n, dtype=torch.bool, device=device)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=device)
        self.extras: dict = {"time_outs": self.time_out_buf, "log": {}}
        self._prepare_reward_function()

    # --- reward terms ------------------------------------------------------------------------------------------------
    def _prepare_reward_function(self) -> None:
        """Collect the ``_reward_<name>`` methods of the non-zero scales of ``cfg.rewards.scales``."""
        scales = self.cfg.rewards.scales
        names = [f.name for f in dataclasses.fields(scales)] if dataclasses.is_dataclass(scales) else list(scales)
        self.reward_names, self.reward_scales, self.reward_functions = [], [], []
        for name in names:
            scale = float(getattr(scales, name) if dataclasses.is_dataclass(scales) else scales[name])
            if scale == 0.0:
                continue
            fn = getattr(self, "_reward_" + name, None)
            if fn is None:
                raise AttributeError(f"Reward scale '{name}' is non-zero but {type(self).__name__} has no "
                                     f"_reward_{name}() method.")
            self.reward_names.append(name)
            self.reward_scales.append(scale)
            self.reward_functions.append(fn)
        self.episode_sums = {
            name: torch.zeros(self.num_envs, dtype=torch.float32, device=self.device) for name in self.reward_names
        }

    def compute_reward(self) -> None:
        """rew_buf = sum over terms of scale x _reward_<name>(); per-episode sums accumulate per term."""
        self.rew_buf.zero_()
        for name, scale, fn in zip(self.reward_names, self.reward_scales, self.reward_functions):
            rew = fn() * scale
            self.rew_buf += rew
            self.episode_sums[name] += rew

    def _log_episode_rewards(self, env_ids: torch.Tensor) -> None:
        """Log the finished episodes' per-term sums for ``env_ids`` (``reset_idx`` clears them, logged or not)."""
        for name in self.reward_names:
            self.extras["log"]["Episode_Reward/" + name] = self.episode_sums[name][env_ids].clone()

    # --- the step ----------------------------------------------------------------------------------------------------
    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Apply ``actions`` [N, num_actions] (a tensor, or an array converted with ``torch.as_tensor``); returns
        (obs, rewards [N], dones [N] bool, extras). A wrong shape is refused before any buffer is touched."""
        if not isinstance(actions, torch.Tensor):
            actions = torch.as_tensor(actions)
        if actions.shape != (self.num_envs, self.num_actions):  # no broadcasting: [1, A] would drive every env
            raise ValueError(f"actions must be [N, num_actions] = [{self.num_envs}, {self.num_actions}], got "
                             f"{list(actions.shape)}")
        self.extras["log"] = {}
        self.pre_physics_step(actions)
        self.physics_step()
        self.post_physics_step()
        return self.get_observations(), self.rew_buf, self.reset_buf, self.extras

    def post_physics_step(self) -> None:
        self.episode_length_buf += 1
        self.check_termination()
        self.compute_reward()
        self.post_reward_step()
        if self.auto_reset:  # the dones as a mask: in range by construction, so no range check reads the device
            self.reset_idx(self.reset_buf)
        self.compute_observations()
        self.extras["time_outs"] = self.time_out_buf

    def reset(self) -> TensorDict:
        """Reset every env and return the first observations."""
        self.reset_idx(torch.arange(self.num_envs, device=self.device), log=False)
        self.compute_observations()
        return self.get_observations()

    def env_ids_of(self, env_ids) -> torch.Tensor:
        """``env_ids`` as long ids [M] on ``device``: a bool mask [N] (its True envs, e.g. the dones) or integer ids
        in [0, N), none twice (a tensor, array, list or range; empty: none; ``env_ids.env_indices``, the range read
        on the host). Raises ValueError naming the problem."""
        # an env reset twice would log its episode twice; the auto-reset's mask is not read (no wait on CUDA)
        return env_indices(env_ids, self.num_envs, self.device, assert_on_device=False, distinct=True)

    # --- to implement (abstract: VecEnv is an ABC, so a task missing one of these cannot be instantiated) ------------
    @abstractmethod
    def pre_physics_step(self, actions: torch.Tensor) -> None:
        """Turn ``actions`` into the simulator's command (sanitize, denormalize)."""

    @abstractmethod
    def physics_step(self) -> None:
        """Advance the simulator by one view."""

    @abstractmethod
    def check_termination(self) -> None:
        """Set ``reset_buf`` and ``time_out_buf``."""

    def post_reward_step(self) -> None:
        """Bookkeeping after the rewards and before the resets (episode statistics)."""

    @abstractmethod
    def reset_idx(self, env_ids: torch.Tensor, log: bool = True) -> None:
        """Reset the envs ``env_ids`` (any form ``env_ids_of`` takes: the auto-reset passes the dones mask), the
        per-term episode sums included."""

    @abstractmethod
    def compute_observations(self) -> None:
        """Fill the observation buffers from the simulator."""

    @abstractmethod
    def get_observations(self) -> TensorDict:
        """The current observations (a TensorDict of [N, ...] groups)."""
