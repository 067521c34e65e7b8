"""A scene curriculum over house complexity, in the manner of legged_gym's terrain curriculum.

The pool's scenes are ranked by a complexity score and cut into ``num_levels`` levels of (nearly) equal size, level 0
the simplest. Every env has a level; it starts in [0, max_init_level]. When an episode ends, the env moves up a
level if its final coverage reached ``promote_coverage``, down one if it stayed below ``demote_coverage``, and an env
that passes the top level goes to a random level (as legged_gym does, so that the easy scenes are not forgotten).
Its next scene is drawn uniformly from its level. All of it is batched torch work on the task's device.

Over a mixture of sources (``tasks/mixture.py``) each source is ranked and cut on its own: level l holds the l-th
complexity band of every source (a source with fewer scenes than levels repeats its scenes over neighbouring
levels). A reset draws the source by the mixture's weights, then a scene uniformly from that source's band of the
env's level, so the weights hold on every level, and scores of different sources (say, fitted and unfitted meshes)
are never compared.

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
    """Per-env levels over a complexity-ranked scene pool, per source of a mixture.

    Args:
        complexity: [S] score of each scene of the pool (higher: harder).
        cfg: the ``CurriculumCfg``.
        num_envs: N.
        generator: the task's torch generator (on ``device``).
        source: [S] the mixture entry of each scene (None: one source). weights: [K] the entries' weights.

    Attributes:
        levels: [N] long, each env's level in [0, num_levels).
        order: [S] long, scene indices, source by source, each from its simplest to its hardest.
        starts / sizes: [L, K] long, the slice of ``order`` of level l of source k.
    """

    def __init__(self, complexity, cfg: CurriculumCfg, num_envs: int, device, generator: torch.Generator,
                 source=None, weights=None) -> None:
        score = torch.as_tensor(complexity, dtype=torch.float64).flatten()
        n_scenes = int(score.numel())
        if n_scenes == 0:
            raise ValueError("SceneCurriculum needs at least one scene.")
        if int(cfg.num_levels) < 1:
            raise ValueError(f"curriculum.num_levels must be >= 1, got {cfg.num_levels}")
        if not 0.0 <= cfg.demote_coverage <= cfg.promote_coverage <= 1.0:
            raise ValueError("curriculum: need 0 <= demote_coverage <= promote_coverage <= 1, got "
                             f"{cfg.demote_coverage} and {cfg.promote_coverage}")
        source = torch.zeros(n_scenes, dtype=torch.long) if source is None else torch.as_tensor(source).long()
        weights = torch.ones(1) if weights is None else torch.as_tensor(weights, dtype=torch.float64)
        counts = torch.bincount(source, minlength=len(weights))
        if len(source) != n_scenes or len(counts) != len(weights) or bool((counts == 0).any()):
            raise ValueError(f"curriculum: source [{len(source)}] must give each of the {len(weights)} weights' "
                             f"sources at least one of the {n_scenes} scenes")
        self.cfg = cfg
        self.num_levels = min(int(cfg.num_levels), int(counts.max()))
        self.generator = generator
        self.weights = (weights / weights.sum()).float().to(device)
        # rank by (source, score): stable sorts keep ties in pool order
        by_score = torch.argsort(score, stable=True)
        order = by_score[torch.argsort(source[by_score], stable=True)]
        first = torch.cumsum(counts, 0) - counts  # [K] where each source begins in ``order``
        lvl = torch.arange(self.num_levels + 1)[:, None]
        edges = torch.div(lvl * counts[None, :], self.num_levels, rounding_mode="floor")  # [L + 1, K]
        starts = torch.minimum(edges[:-1], counts - 1)
        sizes = torch.maximum(edges[1:] - starts, torch.ones_like(starts))  # at least one scene per band
        self.order = order.to(device)
        self.starts = (first[None, :] + starts).to(device)
        self.sizes = sizes.to(device)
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
        """Scene indices [M] (long): a source by the weights, then a scene drawn uniformly from its band of each
        env's level."""
        level = self.levels[env_ids]
        src = torch.zeros_like(level)
        if len(self.weights) > 1:
            src = torch.multinomial(self.weights, len(level), replacement=True, generator=self.generator)
        size = self.sizes[level, src]
        u = torch.rand(level.shape, generator=self.generator, device=level.device)
        offset = (u * size).long().clamp(max=size - 1)
        return self.order[self.starts[level, src] + offset]

    def mean_level(self) -> torch.Tensor:
        return self.levels.float().mean()

    def state_dict(self) -> dict:
        """What a training checkpoint keeps: the envs' levels."""
        return {"levels": self.levels.cpu().clone()}

    def load_state_dict(self, state: dict) -> None:
        """Restore ``state_dict()``'s levels (clamped to this pool's levels); for another env count each env takes
        the level of a random saved env."""
        levels = torch.as_tensor(state["levels"]).long().to(self.levels.device).clamp(0, self.num_levels - 1)
        if len(levels) != len(self.levels):
            pick = torch.randint(0, len(levels), self.levels.shape, generator=self.generator, device=levels.device)
            levels = levels[pick]
        self.levels.copy_(levels)
