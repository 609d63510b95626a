"""The reproduce pipeline's process runner: side-by-side stages, one log each, loud failures."""
import sys

import pytest

from evgrasp.reproduce import _run_parallel


def test_run_parallel_runs_side_by_side_and_logs_each(tmp_path):
    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    # each waits for the other's file: only concurrent processes finish
    code = ("import pathlib, sys, time; d = pathlib.Path(sys.argv[1]); (d / sys.argv[2]).touch(); "
            "t = time.time()\nwhile not (d / sys.argv[3]).exists():\n    assert time.time() - t < 20; time.sleep(0.01)\n"
            "print('done', sys.argv[2])")
    _run_parallel([[sys.executable, "-c", code, tmp_path, "x", "y"], [sys.executable, "-c", code, tmp_path, "y", "x"]],
                  logs)
    assert "done x" in logs[0].read_text() and "done y" in logs[1].read_text()


def test_run_parallel_failure_names_the_command(tmp_path):
    with pytest.raises(SystemExit, match="stage failed \\(3\\).*exit\\(3\\)"):
        _run_parallel([[sys.executable, "-c", "print('ok')"], [sys.executable, "-c", "import sys; sys.exit(3)"]],
                      [tmp_path / "a.log", tmp_path / "b.log"])
