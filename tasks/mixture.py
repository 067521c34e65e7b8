"""Training on a weighted mixture of scene sources: ``houses-train:0.4,structures-train:0.3,~/data/zeroad:0.3``.

Each entry is a split name or a folder / mesh file (``gennbv_warp.scenes.load_scenes``) and its weight; the weights
are normalised to sum to 1. The pool holds every entry's scenes (``count`` scenes per entry), and a reset draws
source k with probability w_k, then one of its scenes uniformly: scene s of source k has probability w_k / n_k. A spec
without weights (one entry) is a single source of weight 1, the uniform draw over the pool.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch


@dataclass
class SceneMixture:
    """The scene pool of a mixture: ``scenes`` [S], ``source`` [S] (the entry each scene came from), ``weights`` [K]
    (normalised) and the entries' ``names`` [K]. Iterates and measures like the list of scenes."""

    scenes: list
    source: np.ndarray
    weights: np.ndarray
    names: list[str]

    def __len__(self) -> int:
        return len(self.scenes)

    def __iter__(self):
        return iter(self.scenes)

    def scene_probs(self) -> np.ndarray:
        """[S] float64: the probability of each scene at a reset, w_k / n_k for a scene of source k."""
        counts = np.bincount(self.source, minlength=len(self.weights))
        return self.weights[self.source] / counts[self.source]


def _error(spec: str, why: str):
    from gennbv_warp.scenes import SceneError

    return SceneError(f"scene mixture {spec!r}: {why}")


def parse_mixture(spec: str) -> list[tuple[str, float]]:
    """``"name:weight,name:weight"`` -> [(name, weight)] with the weights normalised; a single entry may omit its
    weight. Names must be split names or existing files / folders. Raises ``SceneError`` naming the entry."""
    from gennbv_warp.scenes.splits import FILE_SPLITS, SPLITS

    known = [*SPLITS, *FILE_SPLITS]
    entries = [e.strip() for e in str(spec).split(",")]
    out: list[tuple[str, float]] = []
    for entry in entries:
        if not entry:
            raise _error(spec, "an entry is empty (a comma too many?)")
        name, sep, tail = entry.rpartition(":")
        if not sep or (entry in known or Path(entry).expanduser().exists()):
            if len(entries) > 1:
                raise _error(spec, f"entry {entry!r} has no weight (write name:weight)")
            name, weight = entry, 1.0
        else:
            try:
                weight = float(tail)
            except ValueError:
                raise _error(spec, f"weight {tail!r} of {name!r} is not a number") from None
            if not (math.isfinite(weight) and weight > 0.0):
                raise _error(spec, f"weight {tail!r} of {name!r} must be a finite number > 0")
        name = name.strip()
        if not name:
            raise _error(spec, "an entry has no name")
        if name not in known and not Path(name).expanduser().exists():
            raise _error(spec, f"{name!r} is not a split name ({', '.join(known)}) and no such file or folder")
        if name in [n for n, _ in out]:
            raise _error(spec, f"{name!r} is listed twice")
        out.append((name, weight))
    total = sum(w for _, w in out)
    return [(n, w / total) for n, w in out]


def load_mixture(spec: str, count: int | None = None, **load_kwargs) -> SceneMixture:
    """The scenes of every entry of ``spec`` (the first ``count`` of each; ``load_kwargs`` go to ``load_scenes``)."""
    from gennbv_warp.scenes import load_scenes

    entries = parse_mixture(spec)  # every entry checked before the first one loads
    scenes, source = [], []
    for k, (name, _) in enumerate(entries):
        part = load_scenes(name, count=count, **load_kwargs)
        if not part:
            raise _error(spec, f"{name!r} gave no scenes (count {count})")
        scenes += part
        source += [k] * len(part)
    return SceneMixture(scenes, np.asarray(source, np.int64), np.array([w for _, w in entries]),
                        [n for n, _ in entries])


def as_mixture(scenes) -> SceneMixture:
    """A ``SceneMixture`` as is; a plain list of scenes as one source of weight 1."""
    if isinstance(scenes, SceneMixture):
        return scenes
    scenes = list(scenes)
    return SceneMixture(scenes, np.zeros(len(scenes), np.int64), np.ones(1), ["scenes"])


class MixtureSampler:
    """Scene indices for resets, by the mixture's weights: ``torch.multinomial`` over the per-scene probabilities
    (one source: ``torch.randint``, the uniform draw)."""

    def __init__(self, mixture: SceneMixture, device) -> None:
        self.num_scenes = len(mixture)
        self.uniform = len(mixture.weights) == 1
        self.probs = torch.as_tensor(mixture.scene_probs(), dtype=torch.float32, device=device)

    def __call__(self, m: int, generator: torch.Generator) -> torch.Tensor:
        if self.uniform:
            return torch.randint(0, self.num_scenes, (m,), generator=generator, device=self.probs.device)
        return torch.multinomial(self.probs, m, replacement=True, generator=generator)
