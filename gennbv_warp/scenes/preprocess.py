"""Preprocessing the cache misses of ``load_scenes``: in-process or in a "spawn" process pool, in a stable order."""

from __future__ import annotations

import os
import warnings

from . import cache as _cache
from .readers import SceneError
from .scene import Scene

PARALLEL_MIN = 8  # load_scenes(workers=None) uses processes above this many cache misses


def preprocess(skey: str | None, build, name: str, source: str, gt: dict, use_cache: bool) -> Scene:
    """One cache miss: build, ground truth, write to the cache (``cache.get_or_build``). Top level, so that a
    "spawn" process pool can run it."""
    return _cache.get_or_build(skey, build, gt, name, source, use_cache=use_cache)[0]


def num_workers(workers: int | None, misses: int) -> int:
    if workers is None:
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        return min(cpus, misses) if misses > PARALLEL_MIN else 1
    return max(1, min(int(workers), misses))


def _run_pool(items, misses: list[int], gt: dict, use_cache: bool, workers: int, on_done) -> list[int]:
    """Preprocess ``items[i]`` for ``i`` in ``misses`` in ``workers`` "spawn" processes, calling ``on_done(i, scene
    or SceneError)`` as each finishes. Returns the indices left undone when no pool could start or it broke (a worker
    died, or the main script re-ran without an ``if __name__ == "__main__"`` guard): those run in-process."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    left = set(misses)
    try:  # "spawn": safe after CUDA or threads started in this process, and the same on every OS
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    except (OSError, ImportError, NotImplementedError, ValueError) as e:
        warnings.warn(f"scene preprocessing runs in-process: no process pool ({type(e).__name__}: {e})", stacklevel=4)
        return misses
    try:
        futures = {pool.submit(preprocess, *items[i], gt, use_cache): i for i in misses}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in sorted(done, key=futures.get):
                i = futures[fut]
                try:
                    res = fut.result()
                except SceneError as e:
                    res = e
                left.discard(i)
                on_done(i, res)
    except (BrokenProcessPool, OSError, AssertionError) as e:  # AssertionError: a daemonic process has no children
        warnings.warn(f"scene process pool failed ({type(e).__name__}: {e}); preprocessing {len(left)} scene(s) "
                      "in-process", stacklevel=4)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return sorted(left)


def run_sources(items, gt: dict, use_cache: bool, progress: bool, label: str, skip_errors: bool,
                workers: int | None = None):
    """Build the scenes of ``items`` (source key, build, name, source) in order: cache hits first, then the misses
    under a progress bar, in ``workers`` processes (see ``load_scenes``). Returns (scenes, [(source, reason)] of
    skipped items), both in the order of ``items`` whatever order the workers finish in."""
    from tqdm.auto import tqdm

    out: list[Scene | None] = [None] * len(items)
    misses = []
    for i, (skey, build, name, source) in enumerate(items):
        scene = _cache.cached_source(skey, build, name, source) if use_cache else None
        if scene is not None:
            out[i] = scene
        else:
            misses.append(i)
    n = num_workers(workers, len(misses))
    errors: dict[int, SceneError] = {}
    bar = tqdm(total=len(misses), desc=f"preprocessing {label}" + (f" ({n} processes)" if n > 1 else ""),
               unit="scene", disable=not progress or len(misses) <= 3)

    def done(i: int, res) -> None:
        if isinstance(res, SceneError):
            if not skip_errors:
                raise res
            errors[i] = res
        else:
            out[i] = res
        bar.update(1)

    try:
        todo = _run_pool(items, misses, gt, use_cache, n, done) if n > 1 else misses
        for i in todo:
            try:
                res = preprocess(*items[i], gt, use_cache)
            except SceneError as e:
                res = e
            done(i, res)
    finally:
        bar.close()
    bad = [(items[i][3], str(errors[i])) for i in sorted(errors)]
    return [s for s in out if s is not None], bad
