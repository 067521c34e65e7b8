"""Config modules import nothing heavy: the task cfg, SimCfg and bench_update load (and bench_update runs) without
Warp; the task cfg without torch or rsl-rl. Each check runs in a fresh interpreter and reads ``sys.modules``."""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEAVY = ("warp", "torch", "rsl_rl", "tensordict")


def loaded_after(code: str) -> set:
    """The HEAVY modules in ``sys.modules`` after running ``code`` in a new interpreter on this checkout."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    env = dict(os.environ, PYTHONPATH=ROOT)
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("module", ["gennbv_warp.tasks.config", "gennbv_warp.sim_config"])
def test_config_modules_import_no_heavy_module(module):
    assert loaded_after(f"import {module}") == set()


def test_task_cfg_names_the_model_class_it_would_import():
    from gennbv_warp.policies.model import MODEL_CLASS
    from gennbv_warp.tasks.config import PolicyCfg

    assert PolicyCfg().class_name == MODEL_CLASS


def test_simcfg_keeps_its_old_import_path():
    from gennbv_warp.sim_config import SimCfg
    from gennbv_warp.simulator import SimCfg as Reexported
    from gennbv_warp.tasks.config import NBVTaskCfg

    assert Reexported is SimCfg and isinstance(NBVTaskCfg().sim, SimCfg)


def test_bench_update_runs_without_warp(tmp_path):
    path = tmp_path / "u.json"
    args = ["--device", "cpu", "--num_envs", "4", "--steps", "2", "--iters", "1", "--variants", "fp32",
            "--json", str(path)]
    assert "warp" not in loaded_after(f"from gennbv_warp import bench_update\nbench_update.main({args!r})")
    assert json.loads(path.read_text())["rows"][0]["variant"] == "fp32"
