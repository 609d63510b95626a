"""Folds of one split pooled: the cross-validated score over every test object the folds hold out.

Each fold's evaluation (evaluate's results.json of one run) scores the detector and the baselines on that fold's
test objects. The folds of a split hold out disjoint objects (splits.json), so their per-object scores pool into
one test set: every scorer's frame-weighted mean over all the pooled objects, with the object-bootstrap interval
(``evgrasp.metrics.object_bootstrap``, objects resampled with replacement), and the detector's margin over the
best pooled baseline, paired by object. Each fold's own score is printed beside it. A family-wise fold holds out
a few kinds, and which kinds decides much of its score; the pool over folds is what "unseen kinds" means.

    python -m evgrasp.studies.folds F0/results.json F1/results.json [...] [--all-labels | --label-blind]
        [--source gt] [--json F]
    python -m evgrasp.studies.folds --executed E0.json E1.json [...] [--json F] [--figure F.png]

``--executed`` pools the folds' executed grasps instead (``evgrasp.detect.execute --json``, one run each): every
scorer's top-1 lifted over all the pooled frames, the labelled good grasps' rate, and the ratio of the two (the
detector's over the labels'), each with its object-bootstrap interval.

``--label-blind`` adds the label-blind reference (``evgrasp.metrics.label_blind_hits``): a top-1 drawn among each
frame's every labelled good grasp, scored at the evaluation's density. It is what finding true good grasps scores
without knowing which of them are labelled; it is printed beside the detector, paired by object, and is not a
baseline of the margin.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from evgrasp.cli import check_output_file, run_cli
from evgrasp.io import write_json_atomic
from evgrasp.metrics import object_bootstrap, pct_mean_interval

# Scorers that are references, not baselines: they use the exact labels beyond the scored ones (the label-blind
# draw among every good grasp, evgrasp.metrics.label_blind_hits), so the margin is not taken over them.
REFERENCES = ("label_blind",)

__all__ = ["REFERENCES", "single_run", "check_per_object", "read_json", "fold_scores", "check_folds", "pool", "table",
           "pool_executed", "executed_table", "executed_figure", "main"]


def single_run(results, what: str = "evaluation", needs=("by_source",)) -> dict:
    """The one run of an evaluation's results.json (``what``: "execution" for detect.execute's JSON), checked to
    hold the keys ``needs``; ValueError saying what is wrong otherwise."""
    runs = results.get("runs") if isinstance(results, dict) else None
    if not isinstance(runs, list) or not all(isinstance(r, dict) for r in runs):
        writer = "evgrasp.detect.execute --json" if what == "execution" else "evgrasp.detect.evaluate"
        raise ValueError(f"not an {what}'s JSON (no list of runs); pass the file {writer} writes")
    if len(runs) != 1:
        raise ValueError(f"the file holds {len(runs)} runs; pass {what}s of one run each (RUN/last.pt)")
    missing = [k for k in needs if k not in runs[0]]
    if missing:
        raise ValueError(f"its run has no {', '.join(missing)}: not an {what} of this version; make it again")
    return runs[0]


def check_per_object(per) -> dict:
    """Per-object scores {object: {"frames": n >= 1, scorer: number}} as evaluate writes them, or ValueError."""
    if not isinstance(per, dict) or not per:
        raise ValueError("the per-object scores are empty or not a mapping of objects")
    for o, v in per.items():
        ok = isinstance(v, dict) and isinstance(v.get("frames"), int) and v["frames"] >= 1 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for k, x in v.items() if k != "frames")
        if not ok:
            raise ValueError(f"the scores of object {o!r} are not {{'frames': n >= 1, scorer: number, ...}}: {v!r}")
    return per


def fold_scores(results: dict, source: str = "gt", all_labels: bool = False, label_blind: bool = False) -> dict:
    """{"dataset", "split", "fold", "per_object": {object: {"frames": n, scorer: top-1 at (25 %, 30°)}}} of one
    evaluation (evaluate's results.json, one run); ``all_labels``: the scores against every labelled grasp;
    ``label_blind``: with the label-blind reference as the scorer "label_blind" (the one the evaluation recorded,
    else computed from its dataset's labels, ``evgrasp.detect.evaluate.label_blind_per_object``)."""
    key = "by_source_all_labels" if all_labels else "by_source"
    r = single_run(results, needs=("dataset", "split", "fold", "by_source"))
    if source not in r.get(key, {}):
        raise ValueError(f"the results have no per-object scores against '{source}'"
                         f"{' (all labels)' if all_labels else ''}; choose --source from {sorted(r['by_source'])}")
    per = check_per_object(r[key][source].get("per_object"))
    if label_blind:
        if all_labels or not r.get("good_per_object"):
            raise ValueError("the label-blind reference needs scores at a label density (evaluate's default "
                             "--good-per-object 6), not against every label; drop --all-labels or --label-blind")
        stored = r[key][source].get("label_blind", {}).get("per_object")
        if stored is None:
            from evgrasp.detect.evaluate import label_blind_per_object  # torch: only when asked for
            stored = {o: v["label_blind"] for o, v in label_blind_per_object(
                r["dataset"], r["split"], r["fold"], source, r["good_per_object"]).items()}
        if set(stored) != set(per):
            raise ValueError(f"the label-blind reference covers other objects than the evaluation of fold {r['fold']} "
                             f"({sorted(set(stored) ^ set(per))[:3]}...); was the dataset rebuilt since?")
        per = {o: {**v, "label_blind": float(stored[o])} for o, v in per.items()}
    return {"dataset": r["dataset"], "split": r["split"], "fold": r["fold"], "per_object": per}


def read_json(path) -> object:
    """A JSON file; one that is not JSON is a ValueError naming it."""
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not JSON ({e}); pass the file evgrasp.detect.evaluate or execute wrote") from None


def pool(folds: list, n_boot: int = 10_000, seed: int = 0) -> dict:
    """The folds' per-object scores (:func:`fold_scores`) pooled: per scorer the interval over all objects and each
    fold's mean; the detector's margin over the best pooled baseline.  The folds must be distinct folds of one split
    of one dataset, with disjoint test objects; one evaluation alone gives its own scores with their intervals."""
    if len(folds) > 1:
        check_folds(folds, [f["per_object"] for f in folds])
    elif not folds:
        raise ValueError("pool needs at least one evaluation")
    first = folds[0]
    numbers = [f["fold"] for f in folds]
    have = [set(s) for f in folds for s in f["per_object"].values()]
    scorers = [k for k in next(iter(first["per_object"].values())) if k != "frames" and all(k in h for h in have)]
    objs = [(f, o) for f in folds for o in sorted(f["per_object"])]
    w = np.array([f["per_object"][o]["frames"] for f, o in objs], float)
    col = {k: np.array([f["per_object"][o][k] for f, o in objs], float) for k in scorers}
    out = {"dataset": first["dataset"], "split": first["split"], "folds": numbers, "n_objects": len(objs),
           "n_frames": int(w.sum()), "scorers": {}}
    fold_rows = [np.array([g is f for g, _ in objs]) for f in folds]  # each fold's objects among the pooled ones
    for k in scorers:
        per_fold = [float(col[k][r] @ w[r] / w[r].sum()) for r in fold_rows]
        out["scorers"][k] = {"pooled": object_bootstrap(col[k], w, n_boot, seed), "folds": per_fold}
    baselines = [k for k in scorers if k != "detector" and k not in REFERENCES]
    if "detector" in scorers and baselines:
        best = max(baselines, key=lambda k: out["scorers"][k]["pooled"][0])
        out["margin"] = {"over": best, "interval": object_bootstrap(col["detector"] - col[best], w, n_boot, seed)}
    for k in REFERENCES:
        if "detector" in scorers and k in scorers:
            out.setdefault("vs_reference", {})[k] = object_bootstrap(col["detector"] - col[k], w, n_boot, seed)
    return out


def table(p: dict) -> str:
    """Markdown: a row per scorer, the pooled top-1 (%) [95 % interval by object] and each fold's; the margin."""
    folds = p["folds"]
    rows = [f"{p['split']} folds {', '.join(map(str, folds))} pooled: {p['n_objects']} test objects, "
            f"{p['n_frames']:,} frames, top-1 at (25 %, 30°), % [object-bootstrap 95 %]", "",
            "| scorer | pooled | " + " | ".join(f"fold {f}" for f in folds) + " |",
            "|---|---|" + "---|" * len(folds)]
    rows += [f"| {k}{' (reference)' if k in REFERENCES else ''} | {pct_mean_interval(v['pooled'])} | "
             + " | ".join(f"{100 * x:.1f}" for x in v["folds"]) + " |" for k, v in p["scorers"].items()]
    if "margin" in p:
        rows += ["", f"The detector's margin over the best pooled baseline ({p['margin']['over']}), paired by object: "
                     f"{pct_mean_interval(p['margin']['interval'], '+')} points"]
    for k, v in p.get("vs_reference", {}).items():
        rows += ["", f"The detector minus the {k} reference (not a baseline: it knows every exact good grasp), "
                     f"paired by object: {pct_mean_interval(v, '+')} points"]
    return "\n".join(rows)


def check_folds(folds: list, objects: list) -> None:
    """Distinct folds of one split of one dataset (dicts with "dataset", "split", "fold") whose test objects
    (``objects``: one collection of names per fold) are disjoint."""
    if len(folds) < 2:
        raise ValueError("pool needs the evaluations of at least two folds")
    first = folds[0]
    for f in folds[1:]:
        if (f["dataset"], f["split"]) != (first["dataset"], first["split"]):
            raise ValueError(f"fold {f['fold']} is of {f['split']} on {f['dataset']}, fold {first['fold']} of "
                             f"{first['split']} on {first['dataset']}; pool folds of one split of one dataset")
    numbers = [f["fold"] for f in folds]
    if len(set(numbers)) != len(numbers):
        raise ValueError(f"a fold is given twice ({numbers}); give each fold's evaluation once")
    seen: dict = {}
    for f, names in zip(folds, objects):
        for o in names:
            if o in seen:
                raise ValueError(f"{o} is a test object of folds {seen[o]} and {f['fold']}; the folds of a split "
                                 "hold out disjoint objects")
            seen[o] = f["fold"]


def pool_executed(runs: list, n_boot: int = 10_000, seed: int = 0) -> dict:
    """The executed grasps of several folds (each a run of ``evgrasp.detect.execute``'s JSON, with its per-object
    outcomes) pooled: per scorer and for the labelled good grasps, (rate, lower, upper) over every pooled grasp with
    the objects resampled; the ratio detector / labelled the same way (both counted on the same resampled objects)."""
    for r in runs:
        if not all(isinstance(r.get(k), dict) for k in ("executed", "labelled_good")) \
                or "detector" not in r["executed"]:
            raise ValueError(f"the execution of {r.get('checkpoint')} has no executed grasps of the detector or no "
                             "labelled good grasps; pass detect.execute RUN DATASET EPISODES --json files")
        if "by_object" not in r["labelled_good"]:
            raise ValueError(f"the execution of {r['checkpoint']} has no per-object outcomes; run "
                             "evgrasp.detect.execute again")
    folds = [{"dataset": r.get("dataset") or r.get("baselines_trained_on"), "split": r["split"], "fold": r["fold"]}
             for r in runs]
    check_folds(folds, [r["executed"]["detector"]["by_object"] for r in runs])
    scorers = [k for k in runs[0]["executed"] if all(k in r["executed"] for r in runs)]
    objects = [(i, o) for i, r in enumerate(runs) for o in sorted(r["executed"]["detector"]["by_object"])]

    def block(r, k):  # a scorer's outcomes in one run, or the labelled good grasps' ("labelled_good")
        return r["labelled_good"] if k == "labelled_good" else r["executed"][k]

    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(objects), (n_boot, len(objects)))
    q = [0.025, 0.975]
    out = {"split": folds[0]["split"], "folds": [f["fold"] for f in folds], "n_objects": len(objects), "scorers": {}}
    boot = {}
    for k in scorers + ["labelled_good"]:
        c = np.array([[block(runs[i], k)["by_object"].get(o, {"success": 0, "n": 0})[x] for x in ("success", "n")]
                      for i, o in objects], float)  # (objects, 2): each object's successes and grasps
        b = c[draws].sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            boot[k] = b[:, 0] / b[:, 1]
        out["scorers"][k] = {"rate": [float(c[:, 0].sum() / c[:, 1].sum()), *np.nanquantile(boot[k], q).tolist()],
                             "n": int(c[:, 1].sum()), "success": int(c[:, 0].sum()),
                             "folds": [float(block(r, k)["rate"]) for r in runs]}
    ratio = boot["detector"] / boot["labelled_good"]  # the same draws on both sides
    point = out["scorers"]["detector"]["rate"][0] / out["scorers"]["labelled_good"]["rate"][0]
    out["ratio"] = [float(point), *np.nanquantile(ratio, q).tolist()]
    out["ratio_folds"] = [float(r["ratio_to_labelled"]) for r in runs]
    # each object's detector top-1: lifted, and accepted by the rectangle metric (25 %, 30 deg), on the same frames
    out["per_object"] = {o: {"fold": folds[i]["fold"], "frames": block(runs[i], "detector")["by_object"][o]["n"],
                             "executed": block(runs[i], "detector")["by_object"][o]["rate"],
                             "rectangle": runs[i].get("rectangle", {}).get("by_object", {}).get(o, {}).get("rate"),
                             "labelled_good": block(runs[i], "labelled_good")["by_object"].get(o, {}).get("rate")}
                         for i, o in objects}
    return out


def executed_table(p: dict) -> str:
    """Markdown of :func:`pool_executed`: a row per scorer (% lifted, pooled [by object] and per fold), the ratio."""
    folds = p["folds"]
    rows = [f"{p['split']} folds {', '.join(map(str, folds))} pooled: {p['n_objects']} test objects, grasps executed "
            "in the twin, % lifted [object-bootstrap 95 %]", "",
            "| scorer | grasps | pooled | " + " | ".join(f"fold {f}" for f in folds) + " |",
            "|---|---|---|" + "---|" * len(folds)]
    rows += [f"| {k} | {v['n']} | {pct_mean_interval(v['rate'])} | " + " | ".join(f"{100 * x:.1f}" for x in v["folds"])
             + " |" for k, v in p["scorers"].items()]
    r = p["ratio"]
    rows += ["", f"Ratio of the detector's top-1 to the labelled good grasps: {r[0]:.3f} [{r[1]:.3f}, {r[2]:.3f}] "
                 "(per fold " + ", ".join(f"{x:.2f}" for x in p["ratio_folds"]) + ")"]
    return "\n".join(rows)


def executed_figure(p: dict, path, n_names: int = 6) -> None:
    """PNG: each pooled object's detector top-1, lifted (y) against accepted by the rectangle metric (x), one
    colour per fold; the ``n_names`` objects lifted least often are numbered and named beside the plot."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    per = {o: v for o, v in p["per_object"].items() if v["rectangle"] is not None}
    if not per:
        raise ValueError("the executions hold no per-object rectangle scores; run evgrasp.detect.execute again")
    fig, ax = plt.subplots(figsize=(6.6, 4.6))
    for f in p["folds"]:
        pts = np.array([(100 * v["rectangle"], 100 * v["executed"]) for v in per.values() if v["fold"] == f])
        if len(pts):
            ax.scatter(pts[:, 0], pts[:, 1], s=18, alpha=0.75, label=f"fold {f}")
    ax.plot([0, 100], [0, 100], color="0.6", lw=0.8, zorder=0)
    names = []
    for k, (o, v) in enumerate(sorted(per.items(), key=lambda kv: (kv[1]["executed"], kv[0]))[:n_names], 1):
        ax.annotate(str(k), (100 * v["rectangle"], 100 * v["executed"]), fontsize=7, xytext=(4, -3),
                    textcoords="offset points")
        names.append(f"{k} {o} (fold {v['fold']})")
    if names:
        ax.text(1.03, 0.02, "lifted least:\n" + "\n".join(names), transform=ax.transAxes, fontsize=7, va="bottom")
    ax.set_xlabel("top-1 accepted by the rectangle metric (every label), %")
    ax.set_ylabel("top-1 lifted in the twin, %")
    ax.set_xlim(-3, 103)
    ax.set_ylim(-3, 103)
    ax.set_title(f"{p['split']}: {p['n_objects']} test objects, ratio to the labels {p['ratio'][0]:.2f}", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    tmp = Path(str(path) + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", help="each fold's results.json of evaluate (one run each); with "
                    "--executed, each fold's JSON of evgrasp.detect.execute")
    ap.add_argument("--executed", action="store_true", help="pool executed grasps (detect.execute --json files)")
    ap.add_argument("--source", default="gt", help="annotation source scored against (gt or tracked)")
    ap.add_argument("--all-labels", action="store_true", help="the scores against every labelled grasp")
    ap.add_argument("--label-blind", action="store_true",
                    help="add the label-blind reference: a draw among each frame's every labelled good grasp, "
                         "scored at the evaluation's density (computed from the dataset when not recorded)")
    ap.add_argument("--boot", type=int, default=10_000, help="bootstrap resamples")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="also write the pooled scores here")
    ap.add_argument("--figure", help="--executed: write each object's lifted against rectangle-metric rate here (PNG)")
    a = ap.parse_args(argv)
    if a.boot < 100:
        raise ValueError(f"--boot must be at least 100 resamples, got {a.boot}")
    check_output_file(a.json, "--json")
    check_output_file(a.figure, "--figure")
    if a.executed:
        runs = []
        for path in a.results:
            try:
                runs.append(single_run(read_json(path), "execution", needs=("executed", "labelled_good", "split",
                                                                              "fold")))
            except ValueError as e:
                raise ValueError(f"{path}: {e}") from None
        p = pool_executed(runs, a.boot, a.seed)
        print(executed_table(p))
        if a.figure:
            executed_figure(p, a.figure)
        if a.json:
            write_json_atomic(a.json, p)
        return 0
    folds = []
    for path in a.results:
        try:
            folds.append(fold_scores(read_json(path), a.source, a.all_labels, a.label_blind))
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
    p = pool(folds, a.boot, a.seed)
    print(table(p))
    if a.json:
        write_json_atomic(a.json, p)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
