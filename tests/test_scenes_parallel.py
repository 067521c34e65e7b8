"""Parallel preprocessing in ``load_scenes(workers=...)``: same scenes as in-process, written to the cache; the
in-process fallback; and ``import gennbv_warp.scenes`` without the optional heavy modules."""

import concurrent.futures
import functools
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import gennbv_warp.scenes.ground_truth as ground_truth
import gennbv_warp.scenes.preprocess as preprocess
import gennbv_warp.scenes.splits as splits
from gennbv_warp.scenes import export_scene, load_scenes
from gennbv_warp.scenes.__main__ import main

ARRAYS = ("vertices", "faces", "face_albedo", "surface_points", "fine_origin", "fine_dims", "fine_voxels")
REPO = Path(__file__).resolve().parents[1]


def _forbid_in_process(monkeypatch):
    """Make ground truth fail in this process: a load that succeeds then computed it in worker processes."""

    def boom(*a, **k):
        raise AssertionError("computed in-process")

    monkeypatch.setattr(ground_truth, "scene_from_trimesh", boom)


def _same(a, b):
    assert [s.name for s in a] == [s.name for s in b]
    for x, y in zip(a, b):
        assert x.source == y.source and x.meta == y.meta and x.fine_voxel_size == y.fine_voxel_size
        for k in ARRAYS:
            u, v = getattr(x, k), getattr(y, k)
            assert u.dtype == v.dtype and np.array_equal(u, v), (x.name, k)


def test_parallel_split_matches_serial_and_fills_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "serial"))
    serial = load_scenes("houses-train", count=4, num_samples=3000, workers=1, progress=False)
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "parallel"))
    with monkeypatch.context() as m:
        _forbid_in_process(m)
        par = load_scenes("houses-train", count=4, num_samples=3000, workers=2, progress=False)
    _same(serial, par)
    assert [s.name for s in par] == [f"houses-train/{i:06d}" for i in range(4)]
    # the workers wrote the same cache entries as the serial run; a reload in-process reads them, computes nothing
    names = lambda d: sorted(p.name for p in (tmp_path / d).iterdir())  # noqa: E731
    assert len([n for n in names("parallel") if n.endswith(".npz")]) == 4 and names("parallel") == names("serial")
    _forbid_in_process(monkeypatch)
    _same(par, load_scenes("houses-train", count=4, num_samples=3000, workers=1, progress=False))


def test_parallel_folder_skips_bad_files_like_serial(tmp_path, monkeypatch):
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))
    src = load_scenes("houses-test", count=3, num_samples=500, workers=1, progress=False)
    folder = tmp_path / "meshes"
    for k, s in enumerate(src):
        export_scene(s, folder / f"m{2 * k}.ply")
    (folder / "m1.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")  # degenerate: skipped with a warning
    runs = {}
    for w in (1, 2):
        with warnings.catch_warnings(record=True) as rec, monkeypatch.context() as m:
            warnings.simplefilter("always")
            if w > 1:
                _forbid_in_process(m)
            runs[w] = load_scenes(folder, num_samples=1000, cache=False, workers=w, progress=False)
        msgs = [str(r.message) for r in rec if "skipped" in str(r.message)]
        assert len(msgs) == 1 and "m1.obj" in msgs[0] and "degenerate" in msgs[0]
    _same(runs[1], runs[2])
    assert [s.name for s in runs[2]] == ["m0", "m2", "m4"]


def test_no_process_pool_falls_back_in_process(tmp_path, monkeypatch):
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))

    def no_pool(*a, **k):
        raise OSError("no semaphores here")

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", no_pool)
    with pytest.warns(UserWarning, match="in-process"):
        got = load_scenes("shapes-test", count=2, num_samples=500, cache=False, workers=2, progress=False)
    _same(load_scenes("shapes-test", count=2, num_samples=500, cache=False, workers=1, progress=False), got)


def test_default_workers_and_validation(tmp_path, monkeypatch):
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert preprocess.num_workers(None, 8) == 1  # few misses: in-process
    assert preprocess.num_workers(None, 9) == min(cpus, 9)
    assert preprocess.num_workers(None, 512) == cpus
    assert preprocess.num_workers(4, 2) == 2 and preprocess.num_workers(1, 100) == 1
    with pytest.raises(ValueError, match="workers"):
        load_scenes("houses-test", count=1, workers=0)
    # the CLI passes --workers through, and reports a bad value as an error
    seen = {}
    monkeypatch.setattr(sys.modules["gennbv_warp.scenes.__main__"], "load_scenes",
                        lambda *a, **k: seen.update(k) or [])
    main(["info", "--split", "houses-test", "--num", "2", "--workers", "3"])
    assert seen["workers"] == 3
    monkeypatch.undo()
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))
    assert main(["info", "--num", "1", "--workers", "0"]) == 2


def test_import_without_optional_modules(tmp_path):
    """pxr, rerun and matplotlib are blocked (``sys.modules[name] = None`` makes their import fail); the scenes package,
    its CLI module and a load still work, and neither warp nor torch is imported (cheap spawn workers)."""
    code = textwrap.dedent("""
        import sys
        for m in ("pxr", "rerun", "matplotlib", "mpl_toolkits"):
            sys.modules[m] = None
        import gennbv_warp.scenes, gennbv_warp.scenes.__main__
        from gennbv_warp.scenes import load_scenes
        s = load_scenes("houses-test", count=1, num_samples=500, progress=False)
        assert len(s) == 1 and len(s[0].surface_points) == 500
        try:
            import matplotlib
        except ImportError:
            pass
        else:
            raise SystemExit("matplotlib not blocked")
        print("heavy:", sorted(m for m in ("warp", "torch") if m in sys.modules))
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO), GENNBV_CACHE=str(tmp_path / "cache"))
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "heavy: []" in r.stdout


def _dies_in_a_worker(parent_pid: int, build):
    """A build function that kills the worker process it runs in (and works in the parent)."""
    if os.getpid() != parent_pid:
        os._exit(3)
    return build()


def test_broken_pool_finishes_in_process(tmp_path, monkeypatch):
    monkeypatch.setenv("GENNBV_CACHE", str(tmp_path / "cache"))
    gt = {"num_samples": 500, "fine_voxel_size": 0.25, "seed": 0, "drop_base": True}
    items = [splits.procedural_source("houses-test", i, gt=gt) for i in range(3)]
    dying = [(k, functools.partial(_dies_in_a_worker, os.getpid(), b), n, s) for k, b, n, s in items]
    with pytest.warns(UserWarning, match="pool failed"):
        got, bad = preprocess.run_sources(dying, gt, False, False, "test", skip_errors=False, workers=2)
    assert bad == []
    _same(preprocess.run_sources(items, gt, False, False, "test", skip_errors=False, workers=1)[0], got)
