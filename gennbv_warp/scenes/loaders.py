"""Loading scenes: ``load_scenes`` (a split, a folder or a file, through the cache) and ``load_mesh`` (one file into
the scene frame). Reading is in ``readers``, folders and dataset names in ``layouts``, file sources in ``sources``,
the process pool in ``preprocess``, writing in ``export``."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import trimesh

from .fitting import DEFAULT_FIT
from .layouts import dataset_layout, find_mesh_files, scene_names
from .preprocess import run_sources
from .readers import SUPPORTED_FORMATS, UP_CLEAR, Y_WINS, SceneError, up_guess_unclear
from .scene import Scene
from .sources import build_file, file_source


def load_mesh(path: str | os.PathLike, fit=DEFAULT_FIT, up: str = "auto") -> tuple[trimesh.Trimesh, np.ndarray]:
    """Read a mesh file (OBJ, PLY, STL, OFF, GLB, GLTF, USD, USDA, USDC) into the scene frame: all parts merged,
    z-up (``up``: "auto" uses USD's up axis, y for glTF, else ``guess_up``), fitted into ``fit`` metres (None: keep
    the file's size, in metres for USD, but centred with the base at z = 0).

    Returns (mesh, per-face albedo [F] float32 in [0, 1]). Raises SceneError naming the file and the reason.
    """
    built = build_file(Path(path), fit, up)  # what load_scenes builds, without the ground truth
    _warn_unclear_up([built.meta], str(path))
    return built.mesh, built.albedo


def _warn_unclear_up(metas: list[dict], where: str) -> None:
    """One warning for the meshes of one load whose up axis ``--up auto`` guessed without a clear-cut margin
    (``readers.up_guess``), naming them (the first 5) and how to force an axis."""
    unclear = [m for m in metas if m.get("up_guess") is not None and up_guess_unclear(m["up_guess"])]
    if not unclear:
        return
    named = ", ".join(f"{Path(m['path']).name} as {m['up']}" for m in unclear[:5])
    more = f" and {len(unclear) - 5} more" if len(unclear) > 5 else ""
    warnings.warn(f"{where}: up axis guessed, but not clear-cut (sloped-area evidence within +-{UP_CLEAR} of the "
                  f"{Y_WINS} where y wins), for {len(unclear)} of {len(metas)} mesh(es): {named}{more}; check them "
                  "with `python -m gennbv_warp.scenes preview` and, if one is wrong, force it with --up y or --up z "
                  "(Python: up='y' or up='z')", stacklevel=3)


def _check_fit(fit):
    if fit is None:
        return None
    fit_t = tuple(float(f) for f in fit)
    if len(fit_t) != 3 or not all(np.isfinite(f) and f > 0 for f in fit_t):
        raise ValueError(f"fit must be None or three positive extents in metres (got {fit!r})")
    return fit_t


def load_scenes(
    spec: str | os.PathLike,
    count: int | None = None,
    fit=DEFAULT_FIT,
    num_samples: int = 100_000,
    fine_voxel_size: float = 0.25,
    cache: bool = True,
    progress: bool = True,
    up: str = "auto",
    seed: int = 0,
    workers: int | None = None,
    outer_surface: bool = True,
) -> list[Scene]:
    """Preprocessed scenes (scene frame, albedo, ground truth) from a split name, a folder or a mesh file.

    Args:
        spec: a split name (``SPLITS``: houses-train, houses-test, shapes-test; ``FILE_SPLITS``: zeroad-train,
            zeroad-val, zeroad-test, see ``zeroad``), a folder (searched recursively for
            every supported format; Houses3K and OmniObject3D layouts get their dataset names) or one mesh file.
        count: how many scenes (split default: 512 / 50 / 20; folder: all usable files). A folder yields the first
            ``count`` usable files in natural path order; a folder, file or file split holding fewer gives what
            it has, with one warning.
        fit: target box (x, y, z) in metres, each scene scaled uniformly into it; None keeps the size.
        num_samples: ground-truth surface samples per scene. fine_voxel_size: fine ground-truth voxel edge
            (<= 0.25 m). seed: seed of the surface sampling.
        cache: use the disk cache (``$GENNBV_CACHE``). progress: tqdm bar when more than 3 scenes need preprocessing.
        up: "auto", "y" or "z" for files (see ``load_mesh``).
        workers: processes that preprocess the cache misses ("spawn" start method, each writes its scenes to the
            cache); None uses ``min(os.cpu_count(), misses)`` when more than 8 scenes miss the cache, else 1
            (in-process). Results are identical to in-process ones; without a usable process pool (or when it
            breaks: call from under ``if __name__ == "__main__":`` in scripts) the rest runs in-process.
        outer_surface: the ground truth of a mesh read from a file (a folder, a file, ``zeroad-*``) is the part
            of its surface that reaches the open air (``outer_surface``); False keeps every face above the ground.
            Procedural scenes drop what lies inside another body either way.

    Returns scenes in a deterministic order with unique names. A folder skips unusable files with one warning that
    lists them, and raises SceneError only when none is usable.
    """
    from .splits import FILE_SPLITS, SPLITS, file_split_sources, gt_params, procedural_source, split_seeds

    gt = gt_params(num_samples, fine_voxel_size, seed, outer_surface)
    fit_t = _check_fit(fit)
    if count is not None and int(count) < 0:
        raise ValueError(f"count must be >= 0 (got {count})")
    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be None or >= 1 (got {workers})")
    if isinstance(spec, str) and spec in SPLITS:
        n = len(split_seeds(spec, count))
        items = [procedural_source(spec, i, fit_t, gt) for i in range(n)]
        return run_sources(items, gt, cache, progress, spec, skip_errors=False, workers=workers)[0]
    if isinstance(spec, str) and spec in FILE_SPLITS:  # e.g. zeroad-test: meshes outside the repo
        items = file_split_sources(spec, count, fit_t, gt)
        return _warn_fewer(spec, count, run_sources(items, gt, cache, progress, spec, skip_errors=False,
                                                    workers=workers)[0])
    path = Path(spec).expanduser()
    if not path.exists():
        raise SceneError(f"{spec}: not a split name ({', '.join([*SPLITS, *FILE_SPLITS])}) and no such file or folder")
    if path.is_file():
        lay = dataset_layout(path)
        item = file_source(path, lay["name"] if lay else path.stem, fit_t, up, gt)
        got = run_sources([item], gt, cache, progress, path.name, skip_errors=False, workers=workers)[0]
        got = got[: count if count is not None else 1]
        _warn_unclear_up([s.meta for s in got], str(path))
        return _warn_fewer(spec, count, got)
    files = find_mesh_files(path)
    if not files:
        raise SceneError(f"{path}: no mesh files ({', '.join(SUPPORTED_FORMATS)}) in this folder or below")
    names = scene_names(files, path)
    want = len(files) if count is None else min(int(count), len(files))
    scenes, bad, nxt = [], [], 0
    stamps: dict = {}  # this load's folder stamps (``sources.file_fingerprint``): each folder is walked once
    while len(scenes) < want and nxt < len(files):
        take = range(nxt, min(len(files), nxt + want - len(scenes)))
        items = []
        for i in take:
            try:
                items.append(file_source(files[i], names[i], fit_t, up, gt, stamps))
            except SceneError as e:
                bad.append((str(files[i]), str(e)))
        got, skipped = run_sources(items, gt, cache, progress, path.name, skip_errors=True, workers=workers)
        scenes += got
        bad += skipped
        nxt = take.stop
    if bad:
        lines = "\n".join(f"  {src}: {why.split(': ', 1)[-1]}" for src, why in bad)
        if not scenes:
            raise SceneError(f"{path}: no usable mesh files ({len(bad)} skipped):\n{lines}")
        warnings.warn(f"{path}: skipped {len(bad)} unusable mesh file(s):\n{lines}", stacklevel=2)
    _warn_unclear_up([s.meta for s in scenes], str(path))
    return _warn_fewer(spec, count, scenes)


def _warn_fewer(spec, count: int | None, scenes: list) -> list:
    """``scenes``, with one warning where ``count`` asked for more than ``spec`` holds."""
    if count is not None and len(scenes) < int(count):
        warnings.warn(f"{spec}: {int(count)} scenes asked for, {len(scenes)} usable; loaded {len(scenes)}",
                      stacklevel=3)
    return scenes
