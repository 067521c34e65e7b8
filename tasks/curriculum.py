"""A scene curriculum over house complexity, in the manner of legged_gym's terrain curriculum.

The pool's scenes are ranked by a complexity score and cut into ``num_levels`` levels of (nearly) equal size, level 0
the simplest. Every env has a level; it starts in [0, max_init_level]. When an episode ends, the env moves up a
level if its final coverage reached ``promote_coverage``, down one if it stayed below ``demote_coverage``, and an env
that passes the top level goes to a random level (as legged_gym does, so that the easy scenes are not forgotten).
Its next scene is drawn uniformly from its level. All of it is batched torch work on the task's device.

The default score is the ground-truth surface area (``scene_complexity``): the scenes are fitted to one size, so a
larger surface means more wings, courtyards and details to see and to hide each other.
"""

from __future__ import annotations

import torch

from .config import CurriculumCfg


def scene_complexity(scene) -> float:
    """Ground-truth surface area of ``scene``, m²: fine surface voxels x voxel face area."""
    return float(len(scene.fine_voxels)) * float(scene.fine_voxel_size) ** 2


class SceneCurriculum:
    """Per-env levels over a complexity-ranked scene pool.

    Args:
        complexity: [S] score of each scene of the pool (higher: harder).
        cfg: the ``CurriculumCfg``.
        num_envs: N.
        generator: the task's torch generator (on ``device``).

    Attributes:
        levels: [N] long, each env's level in [0, num_levels).
        order: [S] long, scene indices from the simplest to the hardest.
        starts / sizes: [L] long, each level's slice of ``order``.
    """

    def __init__(self, complexity, cfg: CurriculumCfg, num_envs: int, device, generator: torch.Generator) -> None:
        score = torch.as_tensor(complexity, dtype=torch.float64).flatten()
        n_scenes = int(score.numel())
        if n_scenes == 0:
            raise ValueError("SceneCurriculum needs at least one scene.")
        if int(cfg.num_levels) < 1:
            raise ValueError(f"curriculum.num_levels must be >= 1, got {cfg.num_levels}")
        if not 0.0 <= cfg.demote_coverage <= cfg.promote_coverage <= 1.0:
            raise ValueError("curriculum: need 0 <= demote_coverage <= promote_coverage <= 1, got "
                             f"{cfg.demote_coverage} and {cfg.promote_coverage}")
        self.cfg = cfg
        self.num_levels = min(int(cfg.num_levels), n_scenes)
        self.generator = generator
        self.order = torch.argsort(score, stable=True).to(device)
        edges = torch.div(torch.arange(self.num_levels + 1) * n_scenes, self.num_levels, rounding_mode="floor")
        self.starts = edges[:-1].to(device)
        self.sizes = (edges[1:] - edges[:-1]).to(device)
        top_init = min(int(cfg.max_init_level), self.num_levels - 1)
        self.levels = torch.randint(0, top_init + 1, (num_envs,), generator=generator, device=device)

    def update(self, env_ids: torch.Tensor, final_coverage: torch.Tensor) -> None:
        """Move the envs ``env_ids`` [M] whose episodes ended with ``final_coverage`` [M] (in [0, 1])."""
        level = self.levels[env_ids]
        level = level + (final_coverage >= self.cfg.promote_coverage).long() \
            - (final_coverage < self.cfg.demote_coverage).long()
        passed = level >= self.num_levels
        random_level = torch.randint(0, self.num_levels, level.shape, generator=self.generator, device=level.device)
        self.levels[env_ids] = torch.where(passed, random_level, level.clamp(min=0))

    def sample(self, env_ids: torch.Tensor) -> torch.Tensor:
        """Scene indices [M] (long): one drawn uniformly from each env's level."""
        level = self.levels[env_ids]
        u = torch.rand(level.shape, generator=self.generator, device=level.device)
        offset = (u * self.sizes[level]).long().clamp(max=self.sizes[level] - 1)
        return self.order[self.starts[level] + offset]

    def mean_level(self) -> torch.Tensor:
        return self.levels.float().mean()
