"""scripts/: what their command lines print and how they end (each in a fresh interpreter, as a user runs it)."""

import importlib.util
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the smallest learning check: one scene, two envs, one iteration, two-view episodes (a few seconds on a CPU)
TINY_CHECK = ["--iterations", "1", "--num_envs", "2", "--scenes", "1", "--views", "2", "--episodes", "1"]


def script(name: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=ROOT)
    return subprocess.run([sys.executable, os.path.join(ROOT, "scripts", name), *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_generalization_table_plot_without_a_family_is_a_one_line_error():
    done = script("generalization_table.py", "--plot")
    assert done.returncode == 2
    assert done.stdout == ""  # no summary tables in its place
    assert done.stderr.count("\n") == 1
    assert done.stderr.startswith("generalization_table.py: error: --plot needs --family NAME")


def test_generalization_table_prints_its_summary():
    done = script("generalization_table.py")
    assert done.returncode == 0 and done.stderr == ""
    assert done.stdout.startswith("Scanned CR, Mean AUC / FCR (%)") and "Margins" in done.stdout


def test_learning_check_is_as_quiet_as_train_py(tmp_path):
    """No Warp banner, no per-module kernel-load lines, no model dump (that goes to model.txt): the per-iteration
    line and the results only."""
    done = script("learning_check.py", *TINY_CHECK, "--log_dir", str(tmp_path / "run"))
    out = done.stdout + done.stderr
    assert done.returncode in (0, 1), out  # 1: PPO does not beat random after one iteration (it may not)
    for noise in ("Warp ", "CUDA driver", "Kernel cache", "Module ", "Actor Model", "Critic Model",
                  "Resolved observation sets", "---"):
        assert noise not in out, noise
    assert done.stderr == ""
    lines = done.stdout.strip().splitlines()
    assert lines[0].startswith("[it 1/1]") and "" in lines
    results = lines[lines.index("") + 1:]
    assert results[0].startswith("Learning check: 1 scenes, 2 views, 1 PPO iterations")
    assert [r.split(" mean final")[0].strip() for r in results[1:4]] == ["PPO (mean action)", "PPO (sampled)",
                                                                         "random"]
    assert results[4] in ("  PPO beats random", "  PPO does NOT beat random") and len(results) == 5
    summary = (tmp_path / "run" / "model.txt").read_text()
    assert "Actor Model" in summary and "Critic Model" in summary


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(f"scripts_{name}", os.path.join(ROOT, "scripts", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("args, message", [
    (["--iterations", "0"], "--iterations 0: must be >= 1"),
    (["--scenes", "0"], "--scenes 0: must be >= 1"),
    (["--device", "tpu"], "--device tpu: expected cuda, cuda:<i> or cpu"),
    (["--set", "foo=1"], "--set foo=1: Unknown config key 'foo'"),
    (["--set", "sim.res=0"], "sim.res=0: must be >= 1"),
])
def test_learning_check_refuses_bad_arguments_in_one_line(args, message, capsys):
    assert load_script("learning_check").run(args) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1, err
    assert err.startswith(f"learning_check.py: error: {message}"), err
