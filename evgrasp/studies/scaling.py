"""The scaling curve: detector accuracy against the number of training objects (docs/validation_detection.md).

    python -m evgrasp.studies.scaling --out runs/scaling [--sizes 20,91,300,1000] [--minutes 60] [--workers 2]
        [--test-generated 40] [--families 20] [--seed 0] [--replicates 20:1,91:1] [--set FIELD=VALUE] [--quick]

Training pool: the generated objects gen:0 to gen:(N_max - 1) (sim/envs/procedural.py), recorded with the detector
preset (the object-only steps, labelled from ground truth; ``generate.py --preset detector``).  Size N learns from
the first N of them (``detect.train --split all --max-train-objects N --source gt``), every size for the same
wall-clock budget on one thread, two side by side with two or more workers.  Two test sets the training never drew
from, each scored at the headline label density against exact labels, with the baselines on the same frames
(``detect.evaluate --split all``: train_mean and nearest neighbour from the run's own training frames):

- ``families``: the first object of each library family (sim/envs/objects.py), shapes designed apart from the
  generator: the kinds the training never drew from;
- ``generated``: generated objects of a disjoint seed range (gen:900000 on), unseen draws of the training's own
  generator: the in-distribution, object-wise score.

``--replicates N:K`` trains size N K more times from the training seeds seed + 1 ... seed + K (initial weights,
order and augmentation; the same frames), so that the difference between sizes can be set against the spread
between runs of one size, which the binomial intervals over test frames do not hold.

Each size is also set against the next smaller one, paired by object on the same test frames (``size_steps``, a
size's replicates drawn as its runs): where more objects stop helping.  ``--set FIELD=VALUE`` goes to every
generation (pool and test sets); a finished pool of another seed or other ``--set`` values is an error.

Writes OUT/scaling.json, OUT/scaling.md and OUT/scaling.png.  Every stage is resumable (skipped when its output
exists); the same seed gives the same episodes, datasets and splits whatever the workers.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from evgrasp.cli import run_cli
from evgrasp.io import write_json_atomic, write_text_atomic
from evgrasp.metrics import MISS_MODES, object_intervals, pct_interval
from evgrasp.reproduce import StageFailed, _run, _run_parallel

__all__ = ["TEST_SEED0", "test_sets", "run_name", "parse_replicates", "collect", "size_steps", "write_outputs", "main"]

TEST_SEED0 = 900_000  # the generated test objects' first seed, far from any training pool's
TESTS = ("families", "generated")


def test_sets(n_families: int, n_generated: int) -> dict:
    """{test set: generate.py --objects arguments}: the first object of the first ``n_families`` library families,
    and ``n_generated`` generated objects from :data:`TEST_SEED0` on."""
    from sim.envs.objects import FAMILIES
    fams = list(FAMILIES)[:n_families]
    return {"families": [f"{f}_00" for f in fams],
            "generated": [f"gen:{TEST_SEED0}-{TEST_SEED0 + n_generated - 1}"]}


def _generated(data: Path, objects, sets=(), seed: int = 0) -> bool:
    """Whether DATA's finished generation (README.md written at the end) holds every object of ``objects``: a pool
    grown by a larger ``--sizes`` generates only its new objects (episode seeds depend on the object, not on the
    list), and its dataset is rebuilt.  ValueError if DATA was generated with another seed or other ``--set``
    values than ``sets``."""
    from evgrasp.generation import parse_overrides
    from sim.envs.objects import resolve_objects
    if not (data / "README.md").exists():
        return False
    manifest = json.loads((data / "manifest.json").read_text())
    run = manifest.get("run")
    if run is None:
        raise ValueError(f"{data}/manifest.json does not record its run (rebuilt from the files?), so its seed and "
                         "--set values are unknown; regenerate it or give another --out")
    if run.get("seed") != seed:
        raise ValueError(f"{data} was generated with --seed {run.get('seed')}, not {seed}; give the same --seed or "
                         "another --out")
    had, want = run.get("rig_overrides", []), [list(kv) for kv in parse_overrides(sets)]
    if had != want:
        given = " ".join(f"{k}={json.dumps(v)}" for k, v in had) or "(none)"
        raise ValueError(f"{data} was generated with --set {given}, not {' '.join(sets) or '(none)'}; give the same "
                         "--set or another --out")
    have = {e["object"] for e in manifest["episodes"].values()}
    return set(resolve_objects(list(objects))) <= have


def _built(data: Path, ds: Path) -> bool:
    """Whether DS is a finished build (splits.json written last) of every episode in DATA."""
    if not (ds / "splits.json").exists():
        return False
    from evgrasp.dataset.format import DatasetFile
    with DatasetFile(ds) as f:
        have = set(f.episodes)
    return have == set(json.loads((data / "manifest.json").read_text())["episodes"])


def _headline(res: dict) -> dict:
    """One evaluation's (25 %, 30°) figures against exact labels: detector and baselines with binomial 95 % intervals
    over frames (``*_ci95``), and, where the evaluation has per-object scores, the object-bootstrap intervals of the
    detector and of its margin (``detector_object_ci95``, ``margin_ci95``)."""
    src = res["runs"][0]["by_source"]["gt"]
    row = {"frames": src["detector"]["n_images"], "detector": src["detector"]["accuracy"][0],
           "detector_ci95": src["detector"]["ci95"][0], "best_baseline": src["best_baseline"], "margin": src["margin"]}
    if "per_object" in src:  # evaluations made before evaluate gave object_ci95 have per_object
        oc = src.get("object_ci95") or object_intervals(src["per_object"], margin_over=src["best_baseline"])
        row["detector_object_ci95"], row["margin_ci95"] = oc["detector"], oc["margin"]
    for name, b in src["baselines"].items():
        row[name] = b["accuracy"][0]
        row[f"{name}_ci95"] = b["ci95"][0]
    for key in ("per_object", "miss_modes"):  # evaluations made before evaluate gave them have none
        if key in src:
            row[key] = src[key]
    if "label_blind" in src:  # a reference, not a baseline (evgrasp.metrics.label_blind_hits)
        row["label_blind"] = src["label_blind"]["accuracy"][0]
    return row


def run_name(n: int, replicate: int = 0) -> str:
    """The folder of size n's training run (OUT/runs/NAME) and the stem of its evaluations (OUT/eval/NAME_<test>):
    n<N> for the first, n<N>_s<k> for the replicate trained from seed + k."""
    return f"n{n}" if replicate == 0 else f"n{n}_s{replicate}"


def parse_replicates(text: str, sizes) -> dict:
    """``--replicates`` "N:K,..." -> {N: K extra runs}; every N must be one of ``sizes``."""
    out = {}
    for item in filter(None, (t.strip() for t in str(text or "").split(","))):
        n, sep, k = item.partition(":")
        if not (sep and n.strip().isdigit() and k.strip().isdigit() and int(k) >= 1 and int(n) in sizes):
            raise ValueError(f"--replicates takes SIZE:COUNT pairs over the --sizes ({','.join(map(str, sizes))}), "
                             f"e.g. 20:1; got {item!r}")
        out[int(n)] = int(k)
    return out


def _epochs_seen(run_dir: Path, n_train: int) -> float:
    """Passes over the training frames a run made, the last one partial where the budget ended it
    (history.csv's frames per epoch over the training set's size)."""
    with open(run_dir / "history.csv") as f:
        seen = sum(int(r["frames"]) for r in csv.DictReader(f))
    return round(seen / max(1, n_train), 2)


def collect(out: Path, sizes, replicates=None) -> dict:
    """{"sizes": [...], "families": [row per size], "generated": [...], "steps": {test: size_steps(rows)}} from
    OUT/eval/<run>_<test>/results.json; a size with replicates lists their rows under "replicates" (the first run's
    seed + k, k = 1, 2, ...)."""
    def row(name, n, t):
        res = json.loads((out / "eval" / f"{name}_{t}" / "results.json").read_text())
        fin = json.loads((out / "runs" / name / "finished.json").read_text())
        return {"n_objects": int(n), "epochs": _epochs_seen(out / "runs" / name, fin["n_train"]),
                "minutes": fin.get("minutes"), "n_train_frames": fin.get("n_train"), **_headline(res)}

    rows = {t: [] for t in TESTS}
    for n in sizes:
        for t in TESTS:
            r = row(run_name(n), n, t)
            k = (replicates or {}).get(n, 0)
            if k:
                r["replicates"] = [row(run_name(n, i), n, t) for i in range(1, k + 1)]
            rows[t].append(r)
    return {"sizes": [int(n) for n in sizes], **rows, "steps": {t: size_steps(rows[t]) for t in TESTS}}


def size_steps(rows: list) -> list:
    """Each size against the next smaller one on the same test objects, paired by object (evgrasp.studies.compare:
    the objects resampled, and a size's replicates drawn as its runs): [{"from": N, "to": M, "runs": [k, l],
    "difference": [M − N, lower, upper]}].  Runs without per-object scores (older evaluations) are left out, and
    so is a size with none; a pair evaluated on different test frames (a test set grown in between) gets
    "difference": None and a "note"; fewer than two test objects: no steps."""
    from evgrasp.studies.compare import compare
    sides = [(r["n_objects"], [x["per_object"] for x in [r] + r.get("replicates", []) if "per_object" in x])
             for r in rows]
    sides = [(n, runs) for n, runs in sides if runs]
    out = []
    for (na, a), (nb, b) in zip(sides, sides[1:]):
        if len(a[0]) < 2:
            continue
        step = {"from": na, "to": nb, "runs": [len(a), len(b)]}
        try:
            step["difference"] = list(compare(a, b)["detector"]["b_minus_a"])
        except ValueError as e:  # other objects or frames: not comparable
            step.update(difference=None, note=str(e).split(";")[0])
        out.append(step)
    return out


def _ci(row: dict) -> list:
    """A row's interval of the detector's top-1: by object where the evaluation had per-object scores."""
    ci = row.get("detector_object_ci95")
    return ci if ci is not None and np.isfinite(ci[0]) else row["detector_ci95"]


def _signed(ci) -> str:
    """The interval as ' [+lo, +hi]' in points; '' without one."""
    iv = pct_interval(ci, "+")
    return "" if iv == "-" else " " + iv


def _step(d: dict) -> str:
    if d["difference"] is None:
        return f"{d['to']} − {d['from']} not compared ({d['note']}; delete OUT/eval/n{d['from']}_* to re-evaluate)"
    runs = f" ({d['runs'][0]} / {d['runs'][1]} runs)" if max(d["runs"]) > 1 else ""
    return f"{d['to']} − {d['from']} {100 * d['difference'][0]:+.1f}{_signed(d['difference'][1:])}{runs}"


def write_outputs(out: Path, summary: dict, command: str) -> None:
    """OUT/scaling.json, OUT/scaling.md (a table per test set) and OUT/scaling.png (accuracy against N)."""
    write_json_atomic(out / "scaling.json", summary, indent=1)

    def pct(a, ci=None):
        return "-" if a is None else f"{100 * a:.1f}" + ("" if ci is None else f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]")
    L = [f"Produced by `{command}`. Top-1 at (25 %, 30°) against exact labels at the headline label density, "
         "% [object-bootstrap 95 % interval: the test objects resampled; the binomial one over frames where the "
         "evaluation has no per-object scores]; baselines on the same frames; the margin over the best baseline with "
         "its object-bootstrap interval; the label-blind reference (a top-1 drawn among each frame's every labelled "
         "good grasp, docs/detector.md) beside them, not a baseline.", ""]
    for t in TESTS:
        L += [f"**{t}**", "", "| training objects | training frames | epochs | test frames | detector | mean_centre | "
              "train_mean | nearest_neighbour | margin over the best | label-blind reference |",
              "|---|---|---|---|---|---|---|---|---|---|"]
        for r0 in summary[t]:
            for k, r in enumerate([r0] + r0.get("replicates", [])):
                L.append(f"| {r['n_objects']}{f' (seed +{k})' if k else ''} | {r['n_train_frames']} | "
                         f"{r['epochs']:.2f} | {r['frames']} | {pct(r['detector'], _ci(r))} | "
                         f"{pct(r.get('mean_centre'))} | {pct(r.get('train_mean'))} | "
                         f"{pct(r.get('nearest_neighbour'))} | "
                         f"{100 * r['margin']:+.1f}{_signed(r.get('margin_ci95'))} | {pct(r.get('label_blind'))} |")
        L.append("")
    for t in TESTS:
        steps = summary.get("steps", {}).get(t, [])
        if steps:  # where more objects stop helping: each size against the next smaller, paired by object
            L += [f"{t}, each size against the next smaller, paired by object (runs of a size drawn within it): "
                  + "; ".join(map(_step, steps)) + " points.", ""]
    gap = [f"{100 * (f['detector'] - g['detector']):+.1f}" for f, g in zip(summary["families"], summary["generated"])]
    L += ["Families minus generated (points), per size: " + ", ".join(gap) + ".", ""]
    fam = summary["families"]
    if fam and all("per_object" in r for r in fam):  # which kinds the detector grasps, size by size
        L += ["**families, per object** (detector at each size; mean_centre and train_mean of the largest)", "",
              "| object | " + " | ".join(f"{r['n_objects']}" for r in fam) + " | mean_centre | train_mean |",
              "|---|" + "---|" * (len(fam) + 2)]
        for o, last in fam[-1]["per_object"].items():
            L.append(f"| {o} | " + " | ".join(pct(r["per_object"][o]["detector"]) for r in fam) +
                     f" | {pct(last.get('mean_centre'))} | {pct(last.get('train_mean'))} |")
        L.append("")
    for t in TESTS:
        rows = [r for r in summary[t] if "miss_modes" in r]
        if rows:  # where the misses land, size by size (evgrasp.metrics.miss_modes)
            L += [f"**{t}, where the top-1 lands** (% of the frames)", "",
                  "| training objects | " + " | ".join(MISS_MODES) + " |", "|---" * (1 + len(MISS_MODES)) + "|"]
            L += [f"| {r['n_objects']} | " + " | ".join(pct(r["miss_modes"][m]) for m in MISS_MODES) + " |"
                  for r in rows]
            L.append("")
    for t in TESTS:
        for r in summary[t]:
            if r.get("replicates"):
                acc = [100 * x["detector"] for x in [r] + r["replicates"]]
                L += [f"{t}, {r['n_objects']} objects, one run per training seed: "
                      f"{', '.join(f'{a:.1f}' for a in acc)} % (spread {max(acc) - min(acc):.1f} points).", ""]
    write_text_atomic(out / "scaling.md", "\n".join(L) + "\n")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, t in zip(axes, TESTS):
        rows = summary[t]
        n = [r["n_objects"] for r in rows]
        ax.errorbar(n, [100 * r["detector"] for r in rows], capsize=3, marker="o", label="detector (95 % by object)",
                    yerr=np.abs(np.array([[100 * (r["detector"] - _ci(r)[0]),
                                           100 * (_ci(r)[1] - r["detector"])] for r in rows]).T))
        rep = [(r["n_objects"], 100 * x["detector"]) for r in rows for x in r.get("replicates", [])]
        if rep:
            ax.plot(*zip(*rep), "o", mfc="none", color="C0", label="other training seeds")
        for name, style in (("mean_centre", "--"), ("train_mean", ":"), ("nearest_neighbour", "-.")):
            if all(name in r for r in rows):
                ax.plot(n, [100 * r[name] for r in rows], style, color="grey", label=name)
        ax.set_xscale("log")
        ax.set_xticks(n, [str(v) for v in n])
        ax.minorticks_off()
        ax.set_xlabel("training objects (generated)")
        ax.set_title(f"test: {t}", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("top-1 at (25 %, 30°), %")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evgrasp.studies.scaling", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/scaling")
    ap.add_argument("--sizes", default="20,91,300,1000", help="training pool sizes (generated objects)")
    ap.add_argument("--minutes", type=float, default=60.0, help="training budget per size, wall minutes on one thread")
    ap.add_argument("--test-generated", type=int, default=40, help="generated test objects")
    ap.add_argument("--families", type=int, default=None, help="library families in the families test (default all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--replicates", default="",
                    help="SIZE:COUNT,...: train those sizes COUNT more times from seeds seed + 1 ... (run spread)")
    ap.add_argument("--quick", action="store_true", help="tiny sizes, a short motion period and short trainings (tests)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", dest="overrides",
                    help="generate.py --set for the pool and the test sets, e.g. --set periods_per_step=1")
    a = ap.parse_args(argv)
    parts = [s.strip() for s in str(a.sizes).split(",") if s.strip()]
    if not parts or not all(s.isdigit() and int(s) >= 1 for s in parts):
        raise ValueError(f"--sizes must be positive object counts, e.g. 20,91,300, got {a.sizes!r}")
    sizes = sorted({int(s) for s in parts})
    if a.test_generated < 1 or not 0 < a.minutes < float("inf") or a.workers < 1:
        raise ValueError("--test-generated and --workers must be >= 1 and --minutes a positive number")
    replicates = parse_replicates(a.replicates, sizes)
    runs = [(n, k, run_name(n, k)) for n in sizes for k in range(replicates.get(n, 0) + 1)]
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    log = out / "scaling.log"
    py, s = sys.executable, str(a.seed)
    sets = (["motion_period_s=0.5"] if a.quick else []) + list(a.overrides)
    objects = {"pool": [f"gen:0-{sizes[-1] - 1}"], **test_sets(a.families or 10**6, a.test_generated)}
    try:
        for name, objs in objects.items():  # generation and dataset build, each resumable
            data, ds = out / name, out / f"{name}_ds"
            if not _generated(data, objs, sets, a.seed):
                _run([py, "generate.py", "--preset", "detector", "--objects", *objs, "--out", data, "--seed", s,
                      "--workers", str(a.workers), "--no-previews", *(x for kv in sets for x in ("--set", kv))], log)
            if not _built(data, ds):
                _run([py, "-m", "evgrasp.dataset", "build", data / "episodes", ds, "--seed", s, "--workers",
                      str(a.workers)], log)
        todo = [r for r in runs if not (out / "runs" / r[2] / "finished.json").exists()]
        train = [[py, "-m", "evgrasp.detect.train", out / "pool_ds", "--out", out / "runs" / name, "--split", "all",
                  "--max-train-objects", str(n), "--source", "gt", "--max-minutes", str(a.minutes),
                  "--seed", str(a.seed + k), "--threads", "1", "--no-progress", "--resume"] for n, k, name in todo]
        (out / "runs").mkdir(exist_ok=True)
        (out / "eval").mkdir(exist_ok=True)
        side = 2 if a.workers >= 2 else 1
        for i in range(0, len(train), side):
            _run_parallel(train[i:i + side], [out / "runs" / f"train_{r[2]}.log" for r in todo[i:i + side]])
        evals = [(name, t) for _, _, name in runs for t in TESTS
                 if not (out / "eval" / f"{name}_{t}" / "results.json").exists()]
        for i in range(0, len(evals), side):  # side by side on one thread each, like the trainings
            _run_parallel([[py, "-m", "evgrasp.detect.evaluate", out / "runs" / name, out / f"{t}_ds", "--split",
                            "all", "--source", "gt", "--out", out / "eval" / f"{name}_{t}"]
                           for name, t in evals[i:i + side]],
                          [out / "eval" / f"{name}_{t}.log" for name, t in evals[i:i + side]],
                          extra_env={"OMP_NUM_THREADS": "1"} if side > 1 else None)
    except StageFailed as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    summary = collect(out, sizes, replicates)
    write_outputs(out, summary, "python -m evgrasp.studies.scaling " + " ".join(argv if argv is not None else sys.argv[1:]))
    print((out / "scaling.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
