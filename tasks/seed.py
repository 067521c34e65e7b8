"""One seed for a run's global generators (python, numpy, torch), as legged_gym's ``set_seed``."""

import random

import numpy as np
import torch

from gennbv_warp.cli import UsageError


def set_seed(seed: int) -> None:
    """Seed python's, numpy's and torch's global generators (every device), as legged_gym's ``set_seed``: train.py
    calls it with ``cfg.env.seed`` before building the task and the policy, the evaluation, play.py and the missions
    with their ``--seed``. ``make_task`` leaves the global generators alone; the task draws from its own generator,
    seeded from ``cfg.env.seed``. ``UsageError`` for a seed numpy cannot take, before any generator is seeded."""
    if not 0 <= seed <= 2**32 - 1:
        raise UsageError(f"seed {seed} (--seed or --set env.seed): must be between 0 and 2**32 - 1")
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
