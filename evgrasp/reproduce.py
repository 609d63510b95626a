"""Reproduce the paper from the twin in one command (``python generate.py reproduce``).

Chain: generation -> frequency study -> LED tracking with both filters -> annotation and
encodings (the assembled dataset) -> detector training (image-wise, image-wise blocked, object-wise,
family-wise) ->
evaluation -> executed grasps -> the report.  Every stage is resumable: a stage whose outputs exist is skipped
unless ``--redo STAGE``.

    python generate.py reproduce --quick            # a small subset, ~15 min here (what CI's paper target runs)
    python generate.py reproduce                    # the paper protocol (91 objects, 40 tracking trials)
    python generate.py reproduce --objects 20 --train-minutes 60
"""
from __future__ import annotations

import argparse
import functools
import io
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

from evgrasp.distributed import die_with_parent
from evgrasp.io import write_bytes_atomic, write_text_atomic

ROOT = Path(__file__).resolve().parent.parent
STAGES = ("generate", "frequency", "tracking", "dataset", "train", "evaluate", "execute")  # the report is always rewritten


class StageFailed(RuntimeError):
    """A stage's command exited non-zero; the message names it and ends with its log's tail."""


def _run(cmd: list, log: Path) -> None:
    """Run one stage as its own process (its own CLI), teeing output to ``log``; fail loudly."""
    _run_parallel([cmd], [log])


def _run_parallel(cmds: list, logs: list, extra_env: dict | None = None) -> None:
    """Run commands side by side (one log each), wait for all; fail loudly naming the first that failed.
    The stages end with this process if it is killed (on Linux), so a resumed run finds no orphan at work."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONPATH": str(ROOT), **(extra_env or {})}
    guard = functools.partial(die_with_parent, os.getpid())
    procs = []
    for cmd, log in zip(cmds, logs):
        print("$ " + " ".join(shlex.quote(str(c)) for c in cmd), flush=True)
        f = open(log, "a")
        f.write("$ " + " ".join(map(str, cmd)) + "\n")
        f.flush()
        start = f.tell()  # the log is appended to: its tail on failure is this command's output only
        procs.append((cmd, log, start, f, subprocess.Popen([str(c) for c in cmd], cwd=ROOT, env=env, stdout=f,
                                                           stderr=subprocess.STDOUT, preexec_fn=guard)))
    codes = [p.wait() for *_, p in procs]
    for (*_, f, _) in procs:
        f.close()
    for (cmd, log, start, _, _), rc in zip(procs, codes):
        if rc != 0:
            with open(log, "rb") as f:
                f.seek(start)
                tail = f.read().decode(errors="replace").splitlines()[-15:]
            raise StageFailed(f"stage failed ({rc}): {' '.join(map(str, cmd))}\n" + "\n".join(tail))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="generate.py reproduce", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a small subset of every stage (CI)")
    ap.add_argument("--out", default=None, help="work folder (default runs/paper or runs/paper-quick)")
    ap.add_argument("--objects", type=int, default=None, help="objects to generate (default 91; quick 4)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1,
                    help="worker processes of the generation and the dataset build; with 2 or more the frequency "
                         "study and the tracking evaluation run side by side, and so do the detector trainings, two "
                         "at a time")
    ap.add_argument("--train-minutes", type=float, default=None, help="training budget per split (default 60; quick 2)")
    ap.add_argument("--report", default=None, help="report path (default OUT/validation.md; the repository's copy is "
                                                   "refreshed with --report docs/validation.md, as `make paper` does)")
    ap.add_argument("--redo", nargs="*", default=[], choices=STAGES, help="rerun these stages even if done")
    a = ap.parse_args(argv)
    try:
        return _reproduce(a, argv)
    except StageFailed as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


def _reproduce(a, argv) -> int:
    q = a.quick
    if (a.objects is not None and a.objects < 1) or a.workers < 1:
        raise ValueError(f"--objects and --workers must be at least 1, got {a.objects}, {a.workers}")
    if a.train_minutes is not None and not 0 < a.train_minutes < float("inf"):
        raise ValueError(f"--train-minutes must be a positive number of minutes, got {a.train_minutes}")
    out = Path(a.out or ("runs/paper-quick" if q else "runs/paper")).resolve()
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} is a file; give a folder for the run")
    out.mkdir(parents=True, exist_ok=True)
    log = out / "reproduce.log"
    n_obj = a.objects if a.objects is not None else (4 if q else 91)
    minutes = a.train_minutes if a.train_minutes is not None else (2.0 if q else 60.0)
    report = Path(a.report) if a.report else out / "validation.md"
    py = sys.executable
    t0 = time.perf_counter()
    times = {}

    def stage(name, done, cmds, parallel=False):
        """done: the output file (or files) whose existence says the stage is complete."""
        done = [done] if isinstance(done, Path) else list(done)
        if all(d.exists() for d in done) and name not in a.redo:
            print(f"[{name}] done already ({', '.join(map(str, done))})")
            return
        s = time.perf_counter()
        if parallel:
            _run_parallel(cmds, [out / f"reproduce.{name}{i}.log" for i in range(len(cmds))])
        for c in ([] if parallel else cmds):
            _run(c, log)
        times[name] = times.get(name, 0.0) + time.perf_counter() - s
        print(f"[{name}] {times[name]:.0f} s", flush=True)

    side = a.workers >= 2

    def independent(items):
        """Stages (name, done, cmd) that need nothing of each other: side by side with two or more workers."""
        todo = [(n, d, c) for n, d, c in items if not d.exists() or n in a.redo]
        if not side or len(todo) < len(items):  # one after another, or only one left to do
            for n, d, c in items:
                stage(n, d, [c])
            return
        s = time.perf_counter()
        _run_parallel([c for *_, c in todo], [out / f"reproduce.{n}.log" for n, *_ in todo])
        for n, *_ in todo:
            times[n] = time.perf_counter() - s
        print(f"[{' + '.join(n for n, *_ in todo)}] {time.perf_counter() - s:.0f} s, side by side", flush=True)

    data = out / "data"
    gen = [py, "generate.py", "--objects", str(n_obj), "--out", data, "--seed", str(a.seed),
           "--workers", str(a.workers)] + (["--preset", "smoke"] if q else [])
    stage("generate", data / "README.md", [gen])
    freq = [py, "-m", "evgrasp.studies.frequency", "--out", out / "frequency.png", "--json", out / "frequency.json"]
    if q:
        freq += ["--trials", "single_static", "default_moving", "--motion-period-s", "0.5"]
    track = [py, "-m", "evgrasp.tracking.evaluate", data / "episodes", "--out", out / "tracking", "--trials",
             str(min(40, 2 * n_obj)), "--seed", str(a.seed), "--overwrite"] + ([] if q else ["--noise-hz", "0,1,5"])
    independent([("frequency", out / "frequency.json", freq), ("tracking", out / "tracking" / "results.json", track)])
    ds = out / "dataset"
    stage("dataset", ds / "splits.json",
          [[py, "-m", "evgrasp.dataset", "build", data / "episodes", ds, "--seed", str(a.seed), "--workers",
            str(a.workers)] + (["--k-folds", "2"] if q else []),
           [py, "-m", "evgrasp.dataset", "validate", ds, "--json", out / "annotation.json"],
           [py, "-m", "evgrasp.dataset", "figures", ds, "--out", out / "figures"]])
    runs = out / "detect"
    # The paper's two splits and the two that measure generalisation (no near-duplicate frames across the split;
    # whole object families held out).  With two or more workers, two trainings run side by side, one thread each.
    splits = ("image_wise", "image_wise_blocked", "object_wise", "family_wise")
    train = [[py, "-m", "evgrasp.detect.train", ds, "--out", runs / sp, "--split", sp, "--max-minutes",
              str(minutes), "--seed", str(a.seed), "--no-progress"] + (["--threads", "1"] if side else [])
             + (["--overwrite"] if "train" in a.redo else ["--resume"]) for sp in splits]
    for i in range(0, len(splits), 2 if side else 1):
        group = splits[i:i + 2] if side else splits[i:i + 1]
        stage("train", [runs / sp / "finished.json" for sp in group], train[i:i + len(group)], parallel=side)
    # A stage that runs (not done, or --redo) replaces what an interrupted or earlier run of it left: --overwrite.
    stage("evaluate", [out / "detect_eval" / "results.json", out / "detect_eval_tracked" / "results.json"],
          [[py, "-m", "evgrasp.detect.evaluate", runs, ds, "--out", out / "detect_eval", "--source", "gt", "--time",
            "--overwrite"],
           [py, "-m", "evgrasp.detect.evaluate", runs, ds, "--out", out / "detect_eval_tracked", "--source",
            "tracked", "--overwrite"]])
    # the top-1 of every EXECUTE_EVERY-th test frame of each object, picked up in the twin's physics (Section VI's
    # question asked of the gripper), beside the labelled good grasps of the same episodes and the baselines
    stage("execute", out / "detect_execute.json",
          [[py, "-m", "evgrasp.detect.execute", runs, ds, data / "episodes", "--every", str(EXECUTE_EVERY),
            "--workers", str(a.workers), "--seed", str(a.seed), "--json", out / "detect_execute.json", "--overwrite"]])
    write_report(out, report, quick=q, command="python generate.py reproduce " + " ".join(argv or sys.argv[2:]))
    print(f"report: {report} ({time.perf_counter() - t0:.0f} s)")
    return 0


# -- the report -------------------------------------------------------------------------------------------

EXECUTE_EVERY = 20  # the execute stage runs the top-1 of every 20th test frame of each object
PAPER_TRACKING = "SMP: 6 failed of 40, 0 never-tracked; general particle filter: 13 failed of 40, 4 never-tracked"


def _md(path: Path, fallback: str = "(not produced)") -> str:
    """A stage's Markdown, its own title dropped (the report gives each section its heading)."""
    if not path.exists():
        return fallback
    return "\n".join(line for line in path.read_text().strip().splitlines() if not line.startswith("# "))


# Figures of several runs are shown in this order: the split that measures generalisation to unseen objects first.
FIGURE_SPLITS = ("object_wise", "image_wise_blocked", "family_wise", "image_wise")
FIGURE_COLOURS = 256  # palette of the report's PNG copies: 1.9 MB against 4.4 MB for the 0.4.1 report's figures


def _split_rank(p: Path) -> tuple:
    """Sort key: a figure's place in FIGURE_SPLITS (by the longest split name in its path), then its path."""
    text = "/".join(p.parts[-2:])
    hits = [(len(s), i) for i, s in enumerate(FIGURE_SPLITS) if s in text]
    return (max(hits)[1] if hits else len(FIGURE_SPLITS), str(p))


def _copy_png(src: Path, dest: Path) -> None:
    """Copy a PNG figure as a FIGURE_COLOURS-colour palette image (the report's figures live in the repository)."""
    from PIL import Image
    with Image.open(src) as im:
        pal = im.convert("RGB").quantize(FIGURE_COLOURS, method=Image.Quantize.MEDIANCUT)
    buf = io.BytesIO()
    pal.save(buf, format="PNG", optimize=True)
    write_bytes_atomic(dest, buf.getvalue())


def _figs(out: Path, report: Path, pattern: str, limit: int = 4) -> list[str]:
    """Copy figures next to the report (REPORT_DIR/figures/validation/) and return Markdown image links; of
    several runs' figures, the first ``limit`` in FIGURE_SPLITS order."""
    dest = report.parent / "figures" / "validation"
    dest.mkdir(parents=True, exist_ok=True)
    lines = []
    for p in sorted(out.glob(pattern), key=_split_rank)[:limit]:
        name = "_".join(p.relative_to(out).parts)
        if p.suffix == ".png":
            _copy_png(p, dest / name)
        else:
            shutil.copy(p, dest / name)
        lines.append(f"![{p.stem}]({os.path.relpath(dest / name, report.parent)})")
    return lines


def _annotation_table(ann: dict) -> list[str]:
    rows = ["| label (per 1 ms cycle) | labelled cycles | median error px | p95 px | within 2 px |", "|---|---|---|---|---|"]
    for name, r in ann.get("cycles", {}).items():
        if isinstance(r, dict) and "median_px" in r:
            rows.append(f"| {name} | {100 * r.get('available', float('nan')):.0f} % | {r['median_px']:.2f} | "
                        f"{r['p95_px']:.2f} | {100 * r.get('within_2px', float('nan')):.0f} % |")
    return rows if len(rows) > 2 else ["(not produced)"]


def _execute_section(out: Path) -> list[str]:
    """The executed grasps (OUT/detect_execute.json of ``evgrasp.detect.execute``) as a Markdown table."""
    path = out / "detect_execute.json"
    if not path.exists():
        return ["Executed in the twin: (not produced)", ""]
    from evgrasp.detect.execute import detections_markdown
    return [f"Executed in the twin (`python -m evgrasp.detect.execute`, the top-1 of every {EXECUTE_EVERY}th test "
            "frame of each object; % lifted and held [95 % interval]; ratio: the top-1's rate over the labelled good "
            "grasps'; the rectangle column scores the same top-1s against every exact label; docs/execute.md):", "",
            detections_markdown(json.loads(path.read_text())), ""]


def provenance(out: Path) -> str:
    """What made the run: this code's version and git commit, and the versions that recorded its episodes."""
    import evgrasp

    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""
    commit = git("rev-parse", "--short", "HEAD")
    if commit and git("status", "--porcelain", "--untracked-files=no"):
        commit += " with uncommitted changes"
    line = f"Code: evgrasp {evgrasp.__version__}" + (f", commit {commit}" if commit else "")
    manifest = out / "data" / "manifest.json"
    if manifest.exists():
        eps = json.loads(manifest.read_text()).get("episodes", {})
        versions = sorted({str(e.get("evgrasp_version", "unknown")) for e in eps.values()})
        line += f"; its {len(eps)} episodes were recorded by evgrasp {', '.join(versions)}"
    return line + "."


def write_report(out: Path, report: Path, quick: bool, command: str) -> None:
    freq = json.loads((out / "frequency.json").read_text()) if (out / "frequency.json").exists() else {}
    ann = json.loads((out / "annotation.json").read_text()) if (out / "annotation.json").exists() else {}
    L = [
        "# Validation: the paper's results, regenerated from the twin",
        "",
        f"Produced by `{command}` (work folder `{os.path.relpath(out, ROOT)}`)" + (" — quick subset." if quick else "."),
        provenance(out),
        "Every number below comes from simulation and is measured against the twin's exact ground truth.",
        "",
        "## Frequency selection (Section III-A, Figs. 4-5)",
        "",
        "Share of same-type transition intervals at each LED's pixels within ±5% of its period "
        "(`python -m evgrasp.studies.frequency`). Paper: 3000 µs and longer are clean; 1500 and 2000 µs are not "
        "(the LED cannot be followed); moving markers degrade the higher frequencies.",
        "",
        "| trial | " + " | ".join(f"LED {i + 1}" for i in range(4)) + " |",
        "|---|---|---|---|---|",
    ]
    for name, s in freq.items():
        L.append(f"| {name.replace('_', ' ')} | " + " | ".join(
            f"{d['period_us']} µs: {100 * d['within_5pct']:.0f}% (n={d['intervals']})" for d in s["per_led"]) + " |")
    L += [""] + _figs(out, report, "frequency.png", 1) + [
        "",
        "## LED tracking: SMP vs general particle filter (Section III-D)",
        "",
        f"Paper: {PAPER_TRACKING}.",
        "",
        _md(out / "tracking" / "table.md"),
        "",
    ] + _figs(out / "tracking", report, "trails_*.png", 2) + _figs(out / "tracking", report, "overlay_*.png", 2) + [
        "",
        "## Annotation (Section IV-B)",
        "",
        "Error of the tracked single-grasp rectangles and of the homography-propagated multi-grasp rectangles "
        "against ground truth, and the synchronisation error (`python -m evgrasp.dataset validate`).",
        "",
    ] + _annotation_table(ann) + [
        "",
    ] + _figs(out / "figures", report, "annotations_*.png", 2) + _figs(out / "figures", report, "encodings*.png", 1) + [
        "",
        "## Detection (Section VI, Tables I and II)",
        "",
        "Paper (real DAVIS data): image-wise 97.8% (bright) / 96.2% (dark), object-wise 93% / 92.5% at (25%, 30°).",
        "",
        "Against exact ground-truth grasps:",
        "",
        _md(out / "detect_eval" / "tables.md"),
        "",
        "Against the tracked (SMP) annotations:",
        "",
        _md(out / "detect_eval_tracked" / "tables.md"),
        "",
    ] + _execute_section(out) + _figs(out / "detect_eval", report, "fig15*.png", 1) + _figs(
        out / "detect", report, "*/loss.png", 2) + [
        "",
        "## Stage notes",
        "",
        "Every number above comes from the run named at the top, made by the code of this version. Each stage's own "
        "validation (tests, design checks, studies on their own data, each naming the command and version that "
        "made its figures): [tracking](validation_tracking.md), [annotation](validation_annotation.md), "
        "[detection](validation_detection.md), [emulator](emulator.md), [scene](scene.md); where the twin differs "
        "from the paper and why: [validation_notes.md](validation_notes.md).",
        "",
    ]
    report.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(report, "\n".join(L) + "\n")


if __name__ == "__main__":
    from evgrasp.cli import run_cli

    raise SystemExit(run_cli(main))
