"""Every command line answers a user error with one line and exit code 2, never a traceback; CI's slow subset."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from evgrasp.cli import run_cli

ROOT = Path(__file__).resolve().parent.parent


def _run(args):
    r = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    return r.returncode, r.stderr


@pytest.mark.parametrize("args, says", [
    (["-m", "evgrasp.detect.evaluate", "{tmp}/no_runs", "{tmp}/no_dataset"], "no checkpoint at"),
    (["-m", "evgrasp.detect.train", "{tmp}/no_dataset", "--out", "{tmp}/run"], "not found"),
    (["-m", "evgrasp.studies.frequency", "--object", "no_such_object", "--out", "{tmp}/f.png", "--json",
      "{tmp}/f.json"], "unknown object 'no_such_object'"),
    (["-m", "evgrasp.bench", "no_such_bench"], "unrecognized arguments: no_such_bench"),
    (["-m", "evgrasp.bench.sampling", "--step", "no_such_step"], "--step 'no_such_step' is not a step of this rig"),
    (["-m", "evgrasp.bench.sampling", "--msaa", "-1"], "--msaa at least 0"),
    (["-m", "evgrasp.studies.folds", "{tmp}/f0.json", "{tmp}/f1.json"], "No such file or directory"),
    (["-m", "evgrasp.studies.antipodal", "{tmp}/no_runs", "{tmp}/no_dataset", "{tmp}/no_episodes"],
     "No such file or directory"),
    (["-m", "evgrasp.studies.antipodal", "{tmp}/r", "{tmp}/d", "{tmp}/e", "--every", "0"], "every must be at least 1"),
    (["-m", "evgrasp.detect.train", "{tmp}/no_dataset", "--out", "{tmp}/run", "--threads", "-1"],
     "--threads must be >= 0"),
    (["-m", "evgrasp.detect.train", "{tmp}/no_dataset", "--out", "{tmp}/run", "--device", "foo"],
     "'foo' is not a torch device"),
    (["-m", "evgrasp.detect.infer", "{tmp}/no_run"], "no checkpoint or run folder at"),
    (["-m", "evgrasp.detect.infer", "{tmp}/no_run", "-n", "0"], "-n must be at least 1"),
    (["-m", "evgrasp.detect.evaluate", "{tmp}/r", "{tmp}/d", "--split", "all", "--fold", "3"],
     "--fold picks a test fold"),
    (["-m", "evgrasp.detect.execute", "{tmp}/r", "{tmp}/d", "{tmp}/e", "--workers", "0"],
     "--workers and --every must be at least 1"),
    (["-m", "evgrasp.detect.execute", "{tmp}/r", "{tmp}/d", "{tmp}/e"], "no episode files (*.h5) in"),
    (["-m", "evgrasp.detect.execute", "--labels", "{tmp}/e", "--every", "5"],
     "--labels executes every labelled grasp; --every applies to RUN DATASET EPISODES only: drop it"),
    (["-m", "evgrasp.detect.execute", "--labels", "{tmp}/e", "--split", "object_wise", "--seed", "1"],
     "--split, --seed apply to RUN DATASET EPISODES only: drop them"),
    (["-m", "evgrasp.dataset", "figures", "{tmp}", "--objects", "0"], "--objects must be at least 1"),
    (["-m", "evgrasp.tracking.evaluate", "{tmp}", "--trials", "0"], "--trials must be at least 1"),
    (["-m", "evgrasp.tracking.evaluate", "{tmp}", "--noise-hz", "abc"], "--noise-hz takes comma-separated rates"),
    (["-m", "evgrasp.tracking.evaluate", "{tmp}"], "no *.h5 episode files under"),
    (["-m", "evgrasp.bench.record", "--seconds", "-1"], "--seconds must be a positive number"),
    (["-m", "evgrasp.bench.record", "--step", "no_such_step", "--seconds", "0.1"],
     "--step 'no_such_step' is not a step of this rig"),
    (["-m", "sim.envs.catalogue", "list", "abc"], "bad generated-object range 'gen:abc'"),
    (["-m", "sim.envs.catalogue", "list", "0-3", "--difficulty", "2", "1"], "--difficulty LO HI needs LO < HI"),
    (["-m", "evgrasp.tracking.study", "--report", "{tmp}", "--out", "{tmp}/run"], "is a folder; name the markdown page"),
    (["-m", "evgrasp.formats.chain", "{tmp}/rec.aedat4", "--steps", "{tmp}/s.json", "--out", "{tmp}/run", "--width",
      "240"], "--width and --height go together"),
    (["-m", "evgrasp.formats.chain", "{tmp}/rec.aedat4", "--steps", "{tmp}/s.json", "--out", "{tmp}/run", "--periods",
      "abc"], "--periods takes comma-separated periods"),
    (["-m", "evgrasp.tracking.study", "--methods", "smp,smp", "--out", "{tmp}/run"], "names a method more than once"),
    (["generate.py", "reproduce", "--objects", "0", "--out", "{tmp}/paper"], "--objects and --workers must be at least 1"),
    (["-m", "evgrasp.formats.aedat4_child", "{tmp}/rec.aedat4"], "the AEDAT 4 reader's child process, not a command"),
])
def test_stage_commands_answer_user_errors_in_one_line(tmp_path, args, says):
    code, err = _run([a.format(tmp=tmp_path) for a in args])
    assert code == 2 and "Traceback" not in err, err
    assert "RuntimeWarning" not in err, err  # e.g. runpy's, for a module the package has already imported
    assert says in err.strip().splitlines()[-1]
    assert not (tmp_path / "run").exists() and not (tmp_path / "paper").exists()  # nothing made for a bad call


@pytest.mark.parametrize("args, old", [
    (["-m", "evgrasp.detect.execute", "--labels", "{tmp}/e", "--json", "{tmp}/old.json"], "old.json"),
    (["-m", "evgrasp.studies.antipodal", "{tmp}/r", "{tmp}/d", "{tmp}/e", "--json", "{tmp}/old.json"], "old.json"),
    (["-m", "evgrasp.studies.event_stats", "{tmp}/ep.h5", "--out", "{tmp}/o"], "o/event_stats.json"),
    (["-m", "evgrasp.tracking.evaluate", "{tmp}/e", "--out", "{tmp}/o"], "o/results.json"),
])
def test_result_writers_keep_an_earlier_result_unless_overwrite(tmp_path, args, old):
    """A command whose result file exists refuses before any work, in one line naming --overwrite, and leaves the
    file as it was (detect.evaluate's case, with a real run and dataset: tests/test_detect_train.py)."""
    (tmp_path / "o").mkdir()
    (tmp_path / "ep.h5").write_bytes(b"")  # passes event_stats' is-a-file check; the refusal comes first
    (tmp_path / old).write_text("earlier")
    code, err = _run([a.format(tmp=tmp_path) for a in args])
    assert code == 2 and "Traceback" not in err, err
    assert f"{tmp_path / old} exists" in err and "--overwrite" in err.strip().splitlines()[-1]
    assert (tmp_path / old).read_text() == "earlier"
    code, err = _run([a.format(tmp=tmp_path) for a in args] + ["--overwrite"])
    assert "exists, an earlier run's result" not in err  # with --overwrite it goes on (and fails on the missing input)


def test_run_cli_maps_user_errors_and_keeps_bugs(capsys):
    def bad_value(argv):
        raise ValueError("--x must be positive")

    def missing(argv):
        raise FileNotFoundError(2, "No such file or directory", "/nowhere")

    def bug(argv):
        raise ZeroDivisionError("a bug keeps its traceback")

    assert run_cli(bad_value) == 2 and capsys.readouterr().err == "error: --x must be positive\n"
    assert run_cli(missing) == 2 and "/nowhere" in capsys.readouterr().err
    assert run_cli(lambda argv: None) == 0 and run_cli(lambda argv: 3) == 3
    with pytest.raises(ZeroDivisionError):
        run_cli(bug)
