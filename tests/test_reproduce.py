"""The reproduce pipeline's process runner: side-by-side stages, one log each, loud failures."""
import json
import sys

import pytest

import evgrasp

from evgrasp.reproduce import ROOT, StageFailed, _run_parallel, main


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
    with pytest.raises(StageFailed, match="stage failed \\(3\\).*exit\\(3\\)"):
        _run_parallel([[sys.executable, "-c", "print('ok')"], [sys.executable, "-c", "import sys; sys.exit(3)"]],
                      [tmp_path / "a.log", tmp_path / "b.log"])
    (tmp_path / "c.log").write_text("an earlier run's error\n")  # logs are appended to across runs
    with pytest.raises(StageFailed) as e:
        _run_parallel([[sys.executable, "-c", "import sys; print('this run'); sys.exit(4)"]], [tmp_path / "c.log"])
    assert "this run" in str(e.value) and "earlier" not in str(e.value)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_stages_end_when_the_pipeline_is_killed(tmp_path):
    """A pipeline killed with SIGKILL leaves none of its stages running (a resumed run would race them)."""
    import subprocess
    import textwrap
    from tests.test_distributed import kill_and_list_survivors
    stage = (f"import os, time; open(os.path.join({str(tmp_path)!r}, f'pid{{os.getpid()}}'), 'w').write(str(os.getpid())); "
             "time.sleep(120)")
    (tmp_path / "run.py").write_text(textwrap.dedent(f"""
        import sys
        from evgrasp.reproduce import _run_parallel
        _run_parallel([[sys.executable, "-c", {stage!r}]] * 2, [{str(tmp_path / 'a.log')!r}, {str(tmp_path / 'b.log')!r}])
    """))
    proc = subprocess.Popen([sys.executable, str(tmp_path / "run.py")], cwd=ROOT)
    assert not kill_and_list_survivors(proc, tmp_path, 2), "stages outlived their pipeline"


def _all_done(tmp_path):
    """The outputs of every stage in tmp_path, as a finished run leaves them (hand-made, small)."""
    for done in ("data/README.md", "tracking/results.json", "dataset/splits.json", "detect/image_wise/finished.json",
                 "detect/image_wise_blocked/finished.json", "detect/object_wise/finished.json",
                 "detect/family_wise/finished.json", "detect_eval/results.json", "detect_eval_tracked/results.json",
                 "detect_execute.json"):
        (tmp_path / done).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / done).write_text("{}")
    (tmp_path / "frequency.json").write_text("{}")
    # the executed grasps' table, from a hand-made result of evgrasp.detect.execute: 9 of 10 top-1s lifted
    from evgrasp.detect.execute import rate
    ok = rate([{"success": i < 9} for i in range(10)])
    (tmp_path / "detect_execute.json").write_text(json.dumps({"runs": [
        {"split_name": "object-wise", "checkpoint": "detect/object_wise/last.pt", "n_frames": 10,
         "executed": {"detector": ok, "mean_centre": rate([{"success": False}] * 10)}, "rectangle": ok,
         "antipodal": ok, "labelled_good": rate([{"success": True}] * 10), "ratio_to_labelled": 0.9}]}))
    (tmp_path / "data" / "manifest.json").write_text(json.dumps({"episodes": {"a-00": {"evgrasp_version": "0.3.0"},
                                                                         "b-00": {"evgrasp_version": "0.4.0"}}}))


def test_report_goes_into_the_work_folder_unless_asked(tmp_path):
    """With every stage done, reproduce only writes the report: into OUT, never into the repository's docs/."""
    _all_done(tmp_path)
    docs = ROOT / "docs" / "validation.md"
    before = docs.stat().st_mtime_ns if docs.exists() else None
    assert main(["--out", str(tmp_path)]) == 0
    text = (tmp_path / "validation.md").read_text()
    assert "# Validation" in text and f"Code: evgrasp {evgrasp.__version__}" in text
    assert "its 2 episodes were recorded by evgrasp 0.3.0, 0.4.0." in text
    assert "| object-wise | object_wise | 10 | 90.0 [" in text and "| 0.90 | 0.0 [" in text
    assert (docs.stat().st_mtime_ns if docs.exists() else None) == before
    custom = tmp_path / "elsewhere" / "report.md"
    assert main(["--out", str(tmp_path), "--report", str(custom)]) == 0 and custom.exists()


def test_redo_reruns_exactly_the_named_stage(tmp_path, monkeypatch):
    """With every stage done, ``--redo S`` runs the commands of stage S and no other, for every choice of
    --redo (the modules each stage runs, written out by hand); the report is rewritten either way."""
    import evgrasp.reproduce as rp
    _all_done(tmp_path)
    expected = {"generate": ["generate.py"], "frequency": ["evgrasp.studies.frequency"],
                "tracking": ["evgrasp.tracking.evaluate"], "dataset": ["evgrasp.dataset"] * 3,
                "train": ["evgrasp.detect.train"] * 4, "evaluate": ["evgrasp.detect.evaluate"] * 2,
                "execute": ["evgrasp.detect.execute"]}
    assert set(rp.STAGES) == set(expected)
    for name, mods in expected.items():
        calls = []
        monkeypatch.setattr(rp, "_run_parallel", lambda cmds, logs: calls.extend([str(x) for x in c] for c in cmds))
        monkeypatch.setattr(rp, "_run", lambda cmd, log: calls.append([str(x) for x in cmd]))
        (tmp_path / "validation.md").unlink(missing_ok=True)
        assert main(["--out", str(tmp_path), "--redo", name]) == 0, name
        assert [c[2] if c[1] == "-m" else c[1] for c in calls] == mods, name
        assert (tmp_path / "validation.md").exists()


def test_independent_stages_run_side_by_side_and_the_build_uses_the_workers(tmp_path, monkeypatch):
    """With two workers the frequency study and the tracking evaluation are one side-by-side call, the dataset
    build gets --workers 2, and the trainings go two at a time; with one worker everything runs in turn."""
    import evgrasp.reproduce as rp
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "README.md").write_text("generated")
    for workers in (2, 1):
        calls = []
        monkeypatch.setattr(rp, "_run_parallel", lambda cmds, logs: calls.append([[str(x) for x in c] for c in cmds]))
        monkeypatch.setattr(rp, "_run", lambda cmd, log: calls.append([[str(x) for x in cmd]]))
        assert main(["--out", str(tmp_path), "--workers", str(workers)]) == 0
        mods = [[c[2] if c[1] == "-m" else c[1] for c in call] for call in calls]
        build = next(c for call in calls for c in call if c[2:4] == ["evgrasp.dataset", "build"])
        assert build[build.index("--workers") + 1] == str(workers)
        if workers == 2:
            assert mods[0] == ["evgrasp.studies.frequency", "evgrasp.tracking.evaluate"]
            assert [len(m) for m in mods if m[0] == "evgrasp.detect.train"] == [2, 2]
        else:
            assert mods[:2] == [["evgrasp.studies.frequency"], ["evgrasp.tracking.evaluate"]]
            assert [len(m) for m in mods if m[0] == "evgrasp.detect.train"] == [1, 1, 1, 1]


def test_report_figures_come_in_split_order_as_palette_pngs(tmp_path):
    """Of several runs' figures the report shows object-wise first (the substring image_wise must not rank
    image_wise_blocked), and copies each as a palette PNG: exact for a figure of few colours."""
    import cv2
    import numpy as np
    from PIL import Image

    from evgrasp.reproduce import _figs
    src = tmp_path / "run"
    three = np.zeros((20, 30, 3), np.uint8)
    three[:, 10:20] = (255, 0, 0)
    three[:, 20:] = (17, 200, 99)
    ramp = np.dstack([*np.meshgrid(np.arange(256), np.arange(64) * 4), np.full((64, 256), 7)]).astype(np.uint8)
    for split in ("family_wise", "image_wise", "image_wise_blocked", "object_wise"):
        (src / split).mkdir(parents=True)
        cv2.imwrite(str(src / f"fig15_{split}.png"), three)
        cv2.imwrite(str(src / split / "loss.png"), ramp)
    report = tmp_path / "docs" / "validation.md"
    assert _figs(src, report, "fig15*.png", 2) == ["![fig15_object_wise](figures/validation/fig15_object_wise.png)",
                                                  "![fig15_image_wise_blocked](figures/validation/"
                                                  "fig15_image_wise_blocked.png)"]
    assert [line.split("(")[1] for line in _figs(src, report, "*/loss.png", 4)] == [
        f"figures/validation/{s}_loss.png)" for s in ("object_wise", "image_wise_blocked", "family_wise", "image_wise")]
    out = tmp_path / "docs" / "figures" / "validation"
    with Image.open(out / "fig15_object_wise.png") as im:
        assert im.mode == "P"
        assert np.array_equal(np.asarray(im.convert("RGB"))[..., ::-1], three)
    with Image.open(out / "object_wise_loss.png") as im:  # 256 × 64 distinct colours in at most 256
        assert im.mode == "P" and len(im.getcolors(1 << 16)) <= 256 and im.size == (256, 64)
    assert not list(out.glob("*.tmp"))


def test_tables_name_the_dataset_relative_to_the_working_folder(tmp_path, monkeypatch):
    from evgrasp.io import shown_path
    monkeypatch.chdir(tmp_path)
    assert shown_path(tmp_path / "runs" / "paper" / "dataset") == "runs/paper/dataset"
    assert shown_path("runs/x") == "runs/x"
    assert shown_path(tmp_path.parent / "elsewhere") == str(tmp_path.parent / "elsewhere")
