"""The one interface every NBV policy shares: baselines, greedy and the learned checkpoint policy."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDict


@runtime_checkable
class NBVPolicy(Protocol):
    """Chooses the next view of every env of a task at once.

    ``reset(env)`` is called once after ``env.reset()``; ``act(env, obs)`` returns the next absolute camera poses,
    [N, 5] float32 on ``env.device``: (x, y, z) metres in the world, (pitch, yaw) radians. A policy whose poses come
    from the task's own ``actions_to_poses`` (whatever its action frame) sets ``task_frame = True``; otherwise
    ``evaluate`` checks the task's frame against the planner's (``evaluate.planner_frame``). A policy with an optional
    ``reseed()`` (the seeded baselines) is re-seeded by ``evaluate`` before its ``reset``.
    """

    name: str

    def reset(self, env) -> None: ...

    def act(self, env, obs: TensorDict) -> torch.Tensor: ...
