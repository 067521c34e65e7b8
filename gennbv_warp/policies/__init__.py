"""NBV policies: the paper's baselines, a greedy reference and the learned actor-critic."""

from .base import NBVPolicy

__all__ = ["NBVPolicy"]
