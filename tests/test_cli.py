"""The command lines' shared error handling (``gennbv_warp.cli``): one line and exit code 2 for a project error or a
file that cannot be written, 130 for Ctrl-C, and the output checks made before any work."""

import os

import pytest

from gennbv_warp.cli import UsageError, check_distinct_outputs, check_output_file, check_output_folder, run_cli


def _raise(exc):
    def main(argv):
        raise exc
    return main


@pytest.mark.parametrize("exc, code, line", [
    (UsageError("--views 0: must be >= 1"), 2, "prog: error: --views 0: must be >= 1"),
    (PermissionError(13, "Permission denied", "/data/out.json"), 2, "prog: error: /data/out.json: Permission denied"),
    (KeyboardInterrupt(), 130, "prog: interrupted"),
])
def test_run_cli_reports_one_line(capsys, exc, code, line):
    assert run_cli(_raise(exc), "prog", []) == code
    err = capsys.readouterr().err
    assert err.strip() == line and "Traceback" not in err


def test_run_cli_lets_other_errors_through():
    with pytest.raises(ZeroDivisionError):
        run_cli(_raise(ZeroDivisionError("a bug")), "prog", [])


def test_output_file_checks(tmp_path):
    (tmp_path / "afile").write_text("x")
    check_output_file("--json", str(tmp_path / "new" / "deeper" / "out.json"))  # created when written
    check_output_file("--json", None)
    with pytest.raises(UsageError, match="--json .*: names a folder, not a file to write"):
        check_output_file("--json", str(tmp_path))
    with pytest.raises(UsageError, match="--json .*/new/: names a folder, not a file to write"):
        check_output_file("--json", f"{tmp_path}/new/")
    with pytest.raises(UsageError, match="afile is a file, not a folder"):
        check_output_file("--rrd", str(tmp_path / "afile" / "x.rrd"))
    locked = tmp_path / "locked"
    locked.mkdir()
    os.chmod(locked, 0o500)
    try:
        if os.access(locked, os.W_OK) and os.geteuid() == 0:  # root writes anywhere a mode allows; /proc refuses
            with pytest.raises(UsageError, match="cannot write in /proc"):
                check_output_file("--plot", "/proc/x.png")
        else:
            with pytest.raises(UsageError, match="cannot write in"):
                check_output_file("--plot", str(locked / "x.png"))
    finally:
        os.chmod(locked, 0o700)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc, where no file can be made")
def test_output_folder_checks(tmp_path):
    (tmp_path / "afile").write_text("x")
    check_output_folder("--out", str(tmp_path / "new" / "run"))
    with pytest.raises(UsageError, match="--out .*afile: is a file, not a folder"):
        check_output_folder("--out", str(tmp_path / "afile"))
    with pytest.raises(UsageError, match="--log_root /proc/runs: cannot write in /proc"):
        check_output_folder("--log_root", "/proc/runs")


def test_distinct_outputs(tmp_path):
    check_distinct_outputs(json=str(tmp_path / "a.json"), rrd=str(tmp_path / "a.rrd"), plot=None)
    with pytest.raises(UsageError, match="--json and --rrd both write"):
        check_distinct_outputs(json=str(tmp_path / "a.rrd"), rrd=str(tmp_path / "sub" / ".." / "a.rrd"))
