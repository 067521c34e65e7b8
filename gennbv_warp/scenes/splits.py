"""Named splits of procedural scenes, with disjoint seed ranges, and the procedural scene builder."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from . import cache as _cache
from .houses import DEFAULT_FIT, build_house
from .scene import Scene
from .shapes import build_shape
from .structures import build_structure


@dataclass(frozen=True)
class Split:
    """A named split: scene ``i`` is generator seed ``seed_offset + i``, for ``0 <= i < max_count``."""

    name: str
    generator: str  # "house", "shape" or "structure"
    seed_offset: int
    default_count: int
    max_count: int
    description: str


SPLITS: dict[str, Split] = {
    s.name: s
    for s in (
        Split("houses-train", "house", 0, 512, 1_000_000, "procedural houses for training"),
        Split("houses-test", "house", 1_000_000, 50, 1_000_000, "held-out procedural houses (disjoint seeds)"),
        Split("houses-val", "house", 3_000_000, 20, 1_000_000,
              "held-out procedural houses for picking a checkpoint (disjoint from train and test)"),
        Split("shapes-test", "shape", 2_000_000, 20, 1_000_000,
              "cross-domain non-house objects (stacked boxes, domes, arches, stepped towers, bridges)"),
        Split("structures-train", "structure", 10_000_000, 512, 1_000_000,
              "churches, rotundas, temples, towers, gates, compounds, halls; own fit box, off-centre"),
        Split("structures-val", "structure", 11_000_000, 20, 1_000_000, "held-out structures for picking a checkpoint"),
        Split("structures-test", "structure", 12_000_000, 35, 1_000_000, "held-out structures (disjoint seeds)"),
    )
}


def gt_params(num_samples: int = 100_000, fine_voxel_size: float = 0.25, seed: int = 0,
              outer_surface: bool = True) -> dict:
    """Validated ground-truth parameters (the part of the cache key that is not the mesh). ``outer_surface``: the
    ground truth of a mesh read from a file is its outer surface (``outer_surface.OuterSurface``)."""
    if int(num_samples) <= 0:
        raise ValueError(f"num_samples must be > 0 (got {num_samples})")
    if not 0.0 < float(fine_voxel_size) <= 0.25:
        raise ValueError(f"fine_voxel_size must be in (0, 0.25] metres (got {fine_voxel_size})")
    return {"num_samples": int(num_samples), "fine_voxel_size": float(fine_voxel_size), "seed": int(seed),
            "drop_base": True, "outer_surface": bool(outer_surface)}


def split_seeds(split: str, count: int | None = None) -> np.ndarray:
    """Generator seeds of the first ``count`` scenes of ``split`` (default: its default count)."""
    if split not in SPLITS:
        raise KeyError(f"unknown split {split!r} (known: {', '.join(SPLITS)})")
    sp = SPLITS[split]
    count = sp.default_count if count is None else int(count)
    if not 0 <= count <= sp.max_count:
        raise ValueError(f"{split}: count must be in [0, {sp.max_count}] (got {count})")
    return sp.seed_offset + np.arange(count, dtype=np.int64)


def _generator_code(generator: str = "house") -> str:
    extra = ("structures", "structures_parts") if generator == "structure" else ()
    return _cache.scene_code("houses", "shapes", "fitting", *extra)


def build_procedural(split: str, index: int, fit=DEFAULT_FIT) -> _cache.Built:
    """Mesh, albedo, meta and burial of scene ``index`` of ``split`` (before ground truth); top level, so that
    ``functools.partial(build_procedural, ...)`` pickles into a process-pool worker."""
    sp = SPLITS[split]
    seed = sp.seed_offset + int(index)
    obj = {"house": build_house, "shape": build_shape, "structure": build_structure}[sp.generator](seed, fit)
    ext = np.ptp(obj.mesh.vertices, axis=0)
    meta = {**obj.spec.as_meta()} if sp.generator == "house" else obj.as_meta()
    meta.update(split=split, index=int(index), fit=fit, scale=float(obj.scale),
                size_m=[round(float(e), 3) for e in ext], bodies=len(obj.assembly.labels))
    tag = "buried:" + _cache.source_key(obj.assembly.face_offsets)
    return _cache.Built(obj.mesh, obj.albedo, meta, obj.buried, tag, obj.assembly.burial.exclude,
                        getattr(obj, "color", None))


def procedural_source(split: str, index: int, fit=DEFAULT_FIT, gt: dict | None = None):
    """(source key, build function, name, source string) of scene ``index`` of ``split``; the build function is a
    picklable ``functools.partial``."""
    sp = SPLITS[split]
    if not 0 <= int(index) < sp.max_count:
        raise ValueError(f"{split}: index must be in [0, {sp.max_count}) (got {index})")
    seed = sp.seed_offset + int(index)
    fit_t = None if fit is None else tuple(float(f) for f in fit)
    gt = gt_params() if gt is None else gt
    build = partial(build_procedural, split, int(index), fit_t)
    skey = _cache.source_key("procedural", sp.generator, seed, fit_t, _generator_code(sp.generator), gt)
    return skey, build, f"{split}/{int(index):06d}", f"procedural:{split}:{seed}"


def house_scene(seed: int, split: str = "houses-train", fit=DEFAULT_FIT, num_samples: int = 100_000,
                fine_voxel_size: float = 0.25, gt_seed: int = 0, cache: bool = True) -> Scene:
    """Scene ``seed`` of a procedural split (``seed`` is the index within the split: houses-test/000003 is generator
    seed 1,000,003), with ground truth, through the disk cache."""
    if split not in SPLITS:
        raise KeyError(f"unknown split {split!r} (known: {', '.join(SPLITS)})")
    gt = gt_params(num_samples, fine_voxel_size, gt_seed)
    skey, build, name, source = procedural_source(split, seed, fit, gt)
    return _cache.get_or_build(skey, build, gt, name, source, use_cache=cache)[0]


# ------------------------------------------------------------------------ file splits (meshes from outside the repo)
@dataclass(frozen=True)
class FileSplit:
    """A named split of scenes read from files outside the repo: ``sources`` names the ``"module:function"`` of
    this package (imported on first use) that returns its load items, ``function(split, count, fit, gt)``."""

    name: str
    sources: str
    description: str


FILE_SPLITS: dict[str, FileSplit] = {}


def register_file_split(name: str, sources: str, description: str) -> None:
    FILE_SPLITS[name] = FileSplit(name, sources, description)


def file_split_sources(split: str, count: int | None, fit, gt: dict) -> list:
    """Load items (source key, build, name, source) of a file split, for ``load_scenes``."""
    import importlib

    module, function = FILE_SPLITS[split].sources.split(":")
    return getattr(importlib.import_module(f".{module}", __package__), function)(split, count, fit, gt)


for _part, _what in (("train", "training"), ("val", "picking a checkpoint"), ("test", "testing")):
    register_file_split(f"zeroad-{_part}", "zeroad:split_sources",
                        f"0 A.D.'s artist-made buildings for {_what} (needs Debian's 0ad-data)")
