"""Evaluation with the rectangle metric (Section VI-B, VI-C): Tables I and II, bright and dark, and Fig. 15.

    python -m evgrasp.detect.evaluate RUN DATASET_DIR [--split image_wise|image_wise_blocked|object_wise|
        family_wise|all] [--fold F] [--source gt|tracked] [--all-frames] [--out DIR] [--time] [--score grasp|class]
        [--good-per-object K] [--overwrite]

RUN: a checkpoint, a run folder (its last.pt), or a folder of run folders (e.g. one image-wise and one
object-wise run): each run is evaluated on the test fold of its own split (or --split) of DATASET_DIR's
splits.json, or on every frame with --split all / --all-frames (a dataset the run never saw, e.g. one built from
``generate.py --mesh-dir`` episodes).  The top-1 prediction (highest score) of each frame is checked against the
frame's good grasps (multi-grasp + single); a frame without labels counts as a miss.  The tables are against
``--source``'s annotations (default: the ground truth where the dataset has it, else the tracked labels, as in a
dataset made from a recording).  The baselines of :mod:`evgrasp.detect.baselines` are scored on the same frames,
and the labelled bad grasps as if they were predictions (how often the metric accepts a bad grasp).  Writes
OUT/results.json, OUT/tables.md and OUT/fig15.png; an earlier evaluation's results in OUT are kept unless
--overwrite.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch

from evgrasp import metrics
from evgrasp.cli import check_not_replacing, run_cli
from evgrasp.io import shown_path, write_json_atomic
from evgrasp.markers import AUX_EDGES, GRASP_EDGES

from evgrasp.dataset.format import DatasetFile

from .baselines import BASELINES, baseline_predictions, nearest_training_frames
from .data import (EVAL_SPLITS, SOURCES, labelled_sources, read_frames, read_info, read_positives, split_indices,
                   training_frames)
from .infer import SCORES, GraspDetector, load_checkpoint, trained_bf16

__all__ = ["find_runs", "predict_frames", "good_per_object", "per_object_top1", "score_source", "evaluate_run",
           "label_blind_per_object", "summary_rows", "evaluate", "plot_detections", "time_inference"]

LIGHT = {1: "Light", 0: "Dark"}  # row labels of the paper's tables
# The headline's label density: each frame is scored against the first HEADLINE_GOOD good multi-grasps of its
# object (best first) and its LED-marked grasp, about as many positives per view as the Cornell grasping
# dataset's 5.8 per image; denser labels make the metric more lenient (docs/validation_detection.md), so the
# tables also give the score against every label.
HEADLINE_GOOD = 6
SPLIT_NAMES = {"image_wise": "image-wise", "image_wise_blocked": "image-wise blocked", "object_wise": "object-wise",
               "family_wise": "family-wise", "all": "all frames"}


def find_runs(path) -> list:
    """Checkpoint files under ``path``: the file itself, RUN/last.pt, or RUN/*/last.pt."""
    p = Path(path)
    if p.is_file():
        return [p]
    if (p / "last.pt").exists():
        return [p / "last.pt"]
    runs = sorted(p.glob("*/last.pt"))
    if not runs:
        raise ValueError(f"no checkpoint at {path}: pass last.pt, a run folder or a folder of run folders")
    return runs


def predict_frames(detector: GraspDetector, frames: np.ndarray, batch: int = 64) -> list:
    """(N, H, W, 3) merged frames -> list of Detections."""
    out = []
    for s in range(0, len(frames), batch):
        out += detector.predict_batch(frames[s:s + batch])
    return out


def good_per_object(gts, objects) -> dict:
    """{object: labelled good grasps per frame}: the most good grasps any of its frames holds (a tracked frame
    holds fewer where the tracker lost an LED)."""
    out = {}
    for g, o in zip(gts, objects):
        out[str(o)] = max(out.get(str(o), 0), len(g))
    return out


def per_object_top1(objects, hits: dict) -> dict:
    """{object: {"frames": n, name: share of its frames hit}}: ``hits`` name -> (N,) bool per frame (one column
    of :func:`evgrasp.metrics.top1_hits`), ``objects`` each frame's object."""
    objects = np.asarray(objects, dtype=object)
    out = {}
    for o in sorted(set(objects.tolist())):
        sel = objects == o
        out[str(o)] = {"frames": int(sel.sum()), **{name: float(h[sel].mean()) for name, h in hits.items()}}
    return out


def score_source(dataset_dir, idx, train_idx, dets, source: str, seed: int = 0, nearest=None,
                 max_multi: int | None = None, train_dir=None) -> dict:
    """The scores of one run's detections ``dets`` on frames ``idx`` against ``source``: Tables I/II by lighting,
    the headline and strict thresholds with 95 % intervals, the baselines on the same frames, the detector's
    margin over the best, the acceptance of labelled bad grasps, and the good grasps per object.
    Frames without labels count as misses (``n_without_gt`` says how many).  nearest: each test frame's nearest
    training frame (:func:`evgrasp.detect.baselines.nearest_training_frames`) when already found.  max_multi:
    the label density, at most that many good multi-grasps per frame besides the marked one (None: all).
    train_dir: the dataset of ``train_idx`` when it is not ``dataset_dir`` (a test set the run never saw)."""
    info = read_info(dataset_dir)
    gts = read_positives(dataset_dir, idx, source, max_multi)
    with DatasetFile(dataset_dir) as f:
        bad = f.grasps(source, "bad")[idx]
    has = np.array([len(g) > 0 for g in gts], bool)
    corners, scores = [d.corners for d in dets], [d.scores for d in dets]
    src = {"n_without_gt": int((~has).sum())}
    for light, label in LIGHT.items():
        sel = np.flatnonzero(info.lighting[idx] == light)
        if len(sel):
            src[label] = metrics.paper_tables([corners[i] for i in sel], [gts[i] for i in sel],
                                              [scores[i] for i in sel])
    src["All"] = metrics.paper_tables(corners, gts, scores)
    preds = baseline_predictions(dataset_dir, train_idx, idx, source, seed, test_gts=gts, nearest=nearest,
                                 max_multi=max_multi, train_dir=train_dir)
    hits = {"detector": metrics.top1_hits(corners, gts, scores),  # (N, T): each frame, each of metrics.THRESHOLDS
            **{name: metrics.top1_hits(p, gts) for name, p in preds.items()}}
    src["detector"] = metrics.hits_summary(hits["detector"])
    src["miss_modes"] = metrics.miss_summary(metrics.miss_modes(corners, gts, scores))  # at (25 %, 30°)
    src["baselines"] = {name: metrics.hits_summary(hits[name]) for name in preds}
    head = {name: b["accuracy"][0] for name, b in src["baselines"].items()}
    best = max(head, key=head.get)
    src["best_baseline"] = best
    src["margin"] = src["detector"]["accuracy"][0] - head[best]
    src["bad_accepted"] = metrics.acceptance_summary(list(bad), gts)
    objects = _object_names(info, idx)
    src["good_per_object"] = good_per_object(gts, objects)
    src["per_object"] = per_object_top1(objects, {name: h[:, 0] for name, h in hits.items()})  # (25 %, 30°)
    # the test objects, not the frames, as the unit: the interval to compare runs and baselines with
    src["object_ci95"] = metrics.object_intervals(src["per_object"], margin_over=best, seed=seed)
    if max_multi is not None:  # scored against a few labels: what a true good grasp, blind to which, scores
        blind = metrics.label_blind_hits(read_positives(dataset_dir, idx, source, None), gts)
        per = per_object_top1(objects, {"detector": hits["detector"][:, 0], "label_blind": blind[:, 0]})
        acc = blind.mean(0) if len(blind) else np.full(len(metrics.THRESHOLDS), np.nan)
        src["label_blind"] = {"accuracy": [float(v) for v in acc], "thresholds": [list(t) for t in metrics.THRESHOLDS],
                              "per_object": {o: v["label_blind"] for o, v in per.items()},
                              "object_ci95": metrics.object_intervals(per, margin_over="label_blind", seed=seed)}
    return src


def label_blind_per_object(dataset_dir, split: str, fold: int, source: str = "gt",
                           good_per_object: int = HEADLINE_GOOD) -> dict:
    """{object: {"frames": n, "label_blind": share}}: the label-blind reference (metrics.label_blind_hits, at
    (25 %, 30°)) on the test frames of fold ``fold`` of ``split`` ("all": every frame), scored at the density
    ``good_per_object``: what :func:`score_source` records, from the labels alone (no checkpoint)."""
    idx = split_indices(dataset_dir, split, fold)[1]
    info = read_info(dataset_dir)
    blind = metrics.label_blind_hits(read_positives(dataset_dir, idx, source, None),
                                     read_positives(dataset_dir, idx, source, good_per_object))
    return per_object_top1(_object_names(info, idx), {"label_blind": blind[:, 0]})


def _object_names(info, idx) -> list:
    """The object name of each frame ``idx`` (its id as text in a dataset without names)."""
    names = info.objects or tuple(str(i) for i in range(int(info.object_id.max()) + 1 if len(info.object_id) else 0))
    return [names[o] for o in info.object_id[idx]]


def evaluate_run(ckpt_path, dataset_dir, split=None, fold=None, all_frames=False, score="grasp", seed=0,
                 good_per_object: int | None = HEADLINE_GOOD) -> dict:
    """Per-lighting Table I/II accuracies, baselines and bad-grasp acceptance against both annotation sources
    (:func:`score_source`), for one run.  score: how detections are ranked (``evgrasp.detect.infer.postprocess``).
    good_per_object: the label density of ``by_source`` (at most that many good multi-grasps per frame besides
    the marked one); ``by_source_all_labels`` then scores the same detections against every label.  None or 0:
    every label in ``by_source``.  With split "all" (a dataset the run never saw) the baselines that need
    training frames take the run's own (its checkpoint's dataset, split and objects) when that dataset is here."""
    net, ck = load_checkpoint(ckpt_path)
    det = GraspDetector(net, score=score, bf16=trained_bf16(ck))
    split = "all" if all_frames else split or ck.get("split", "image_wise")
    fold = ck.get("fold", 0) if fold is None else fold
    fold = 0 if split == "all" else fold
    sources = labelled_sources(dataset_dir)
    train_idx, idx, train_dir = test_and_training_frames(ck, dataset_dir, split, fold)
    frames = read_frames(dataset_dir, idx)
    dets = predict_frames(det, frames)
    nearest = nearest_training_frames(dataset_dir, train_idx, idx, test_frames=frames, train_dir=train_dir) \
        if len(train_idx) else None
    res = {"checkpoint": str(ckpt_path), "dataset": str(Path(dataset_dir).resolve()), "split": split, "fold": fold,
           "frames": "all" if split == "all" else "test fold", "n_frames": int(len(idx)), "score": score,
           "bf16": det.bf16, "good_per_object": good_per_object or None,
           "baselines_trained_on": str(train_dir or dataset_dir) if len(train_idx) else None,
           "by_source": {s: score_source(dataset_dir, idx, train_idx, dets, s, seed, nearest, good_per_object or None,
                                         train_dir) for s in sources}}
    if good_per_object:
        res["by_source_all_labels"] = {s: score_source(dataset_dir, idx, train_idx, dets, s, seed, nearest,
                                                       train_dir=train_dir) for s in sources}
    res["_cache"] = (idx, frames, dets)
    return res


def _own_training_set(ck: dict, dataset_dir):
    """The dataset a checkpoint learnt from, when it is here and is not ``dataset_dir`` (else None)."""
    own = ck.get("dataset")
    if not own or not (Path(own) / "splits.json").exists():
        return None
    return None if Path(own).resolve() == Path(dataset_dir).resolve() else Path(own)


def test_and_training_frames(ck: dict, dataset_dir, split: str, fold: int) -> tuple:
    """(training frames, test frames, the training frames' dataset or None: ``dataset_dir``) of a checkpoint
    ``ck`` scored on fold ``fold`` of ``split``.  With split "all" (a dataset the run never saw) the training
    frames, for the baselines that need them, are the run's own: its checkpoint's dataset, split, fold and
    ``max_train_objects``, when that dataset is here (else none)."""
    train_idx, idx = split_indices(dataset_dir, split, fold)
    train_dir = _own_training_set(ck, dataset_dir) if split == "all" else None
    if train_dir is not None:
        train_idx = training_frames(train_dir, ck.get("split", "image_wise"), ck.get("fold", 0),
                                    ck.get("max_train_objects", 0))
    return train_idx, idx, train_dir


def _pct_ci(summary: dict, i: int = 0) -> str:
    a, (lo, hi) = summary["accuracy"][i], summary["ci95"][i]
    return "-" if not np.isfinite(a) else f"{100 * a:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _per_object(counts: dict) -> str:
    v = sorted(counts.values())
    return "-" if not v else str(v[0]) if v[0] == v[-1] else f"{v[0]}-{v[-1]} (median {v[len(v) // 2]})"


def summary_rows(name: str, run: str, source: str, v: dict) -> tuple[list, list, list, list]:
    """Markdown rows of one run and source: the headline table's row, the baselines table's rows, the
    miss-mode table's row and the label-blind reference's row (none when scored against every label)."""
    d, b, oc = v["detector"], v["baselines"], v.get("object_ci95", {})
    head = (f"| {name} | {run} | {source} | {d['n_images']} | {v['n_without_gt']} | "
            f"{_per_object(v['good_per_object'])} | " + " | ".join(_pct_ci(d, i) for i in range(len(d["accuracy"])))
            + f" | {metrics.pct_interval(oc.get('detector'))} | {v['best_baseline']} "
            f"{100 * b[v['best_baseline']]['accuracy'][0]:.1f} | {100 * v['margin']:+.1f} "
            f"{metrics.pct_interval(oc.get('margin'), '+')} | {_pct_ci(v['bad_accepted'], 0)} | "
            f"{_pct_ci(v['bad_accepted'], 3)} |")
    base = [f"| {name} | {run} | {source} | {n} | " + " | ".join(_pct_ci(b[n], i) for i in (0, 3)) + " |"
            for n in BASELINES if n in b]
    modes = v.get("miss_modes")
    miss = [f"| {name} | {run} | {source} | " + " | ".join(f"{100 * modes[m]:.1f}" for m in metrics.MISS_MODES)
            + " |"] if modes else []
    lb = v.get("label_blind")
    blind = [] if not lb else [
        f"| {name} | {run} | {source} | {100 * lb['accuracy'][0]:.1f} "
        f"{metrics.pct_interval(lb['object_ci95'].get('label_blind'))} | {100 * lb['accuracy'][3]:.1f} | "
        f"{100 * (d['accuracy'][0] - lb['accuracy'][0]):+.1f} "
        f"{metrics.pct_interval(lb['object_ci95'].get('margin'), '+')} |"]
    return [head], base, miss, blind


def time_inference(detector: GraspDetector, frames: np.ndarray, n: int = 100, threads: int = 1) -> dict:
    """Mean / median ms per frame of GraspDetector.predict (network + decoding + NMS) on ``threads`` cores."""
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for f in frames[:5]:
            detector.predict(f)
        ts, cs = [], []
        for i in range(n):
            t, c = time.perf_counter(), time.process_time()
            detector.predict(frames[i % len(frames)])
            ts.append(time.perf_counter() - t)
            cs.append(time.process_time() - c)
    finally:
        torch.set_num_threads(old)
    ts, cs = np.array(ts) * 1e3, np.array(cs) * 1e3
    # CPU time of this process: on one thread it is the compute time even when other jobs share the cores.
    return {"threads": threads, "n": n, "mean_ms": float(ts.mean()), "median_ms": float(np.median(ts)),
            "p90_ms": float(np.percentile(ts, 90)), "cpu_mean_ms": float(cs.mean()),
            "cpu_median_ms": float(np.median(cs)), "load_avg_1min": float(os.getloadavg()[0])}


def _draw_grasp(ax, corners, lw=1.2, alpha=1.0):
    c = np.asarray(corners)
    for (i, j), col in [(e, "red") for e in GRASP_EDGES] + [(e, "lime") for e in AUX_EDGES]:
        ax.plot(c[[i, j], 0], c[[i, j], 1], color=col, lw=lw, alpha=alpha)


def plot_detections(frames, gts, dets, titles, path, multi_threshold=0.3, max_multi=5):
    """Fig. 15 layout: per row one frame; columns merged frame, ground truth, top-1, multi-grasp."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = len(frames)
    fig, axes = plt.subplots(n, 4, figsize=(10, 2.0 * n + 0.4), squeeze=False)
    for r in range(n):
        for c, name in enumerate(("event frame", "ground truth", "top-1", "multi-grasp")):
            ax = axes[r, c]
            ax.imshow(frames[r])
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(name, fontsize=9)
            if c == 0:
                ax.set_ylabel(titles[r], fontsize=7)
            if c == 1:
                for g in gts[r]:
                    _draw_grasp(ax, g)
            if c == 2 and len(dets[r]):
                _draw_grasp(ax, dets[r].corners[0])
            if c == 3:
                d = dets[r]
                keep = [i for i in range(len(d)) if d.scores[i] >= multi_threshold][:max_multi] or [0]
                for i in keep:
                    if len(d):
                        _draw_grasp(ax, d.corners[i], lw=1.0, alpha=0.9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def default_out(run) -> Path:
    """evaluate's output folder when none is given: RUN/eval (beside the checkpoint when RUN is one)."""
    return (Path(run) if Path(run).is_dir() else Path(run).parent) / "eval"


def evaluate(run, dataset_dir, out=None, split=None, fold=None, source=None, all_frames=False,
             n_figure=5, timing=False, seed=0, score="grasp", good_per_object: int | None = HEADLINE_GOOD,
             overwrite: bool = False) -> dict:
    """Evaluate every run under ``run``; write results.json, tables.md, fig15.png to ``out``.
    source: the tables' annotations, one the dataset has (None: "gt" where it has exact labels, else "tracked").
    good_per_object: the headline's label density (:func:`evaluate_run`); the tables give every label beside it.
    overwrite: replace the results of an earlier evaluation in ``out`` (else a FileExistsError, before the work)."""
    if source is not None and source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    if split is not None and split not in EVAL_SPLITS:
        raise ValueError(f"split must be one of {EVAL_SPLITS}, got {split!r}")
    runs = find_runs(run)
    info = read_info(dataset_dir)
    labelled = labelled_sources(dataset_dir)
    if source is None and labelled:  # exact labels where the dataset has them, else its tracked ones
        source = "gt" if "gt" in labelled else labelled[0]
    if source in info.sources and source not in labelled:
        raise ValueError(f"{dataset_dir} has '{source}' annotations without a single label (episodes without LED "
                         f"steps); choose --source from {labelled}")
    if source not in info.sources:
        raise ValueError(f"{dataset_dir} has no '{source}' annotations; choose --source from {labelled}")
    out = Path(out) if out else default_out(run)
    check_not_replacing(out / "results.json", overwrite)
    out.mkdir(parents=True, exist_ok=True)
    results, table_rows, lines, base_lines, miss_lines, blind_lines = {"runs": []}, {}, [], [], [], []
    for ck in runs:
        r = evaluate_run(ck, dataset_dir, split, fold, all_frames, score, seed, good_per_object)
        idx, frames, dets = r.pop("_cache")
        name = SPLIT_NAMES[r["split"]]
        for label in ("Light", "Dark"):
            if label in r["by_source"][source]:
                table_rows.setdefault(label, {})[name] = r["by_source"][source][label]
        for key, tag in (("by_source", ""), ("by_source_all_labels", ", all labels")):
            for s, v in r.get(key, {}).items():
                head, base, miss, blind = summary_rows(name, Path(ck).parent.name, s + tag, v)
                lines += head
                base_lines += base
                miss_lines += miss
                blind_lines += blind
        if timing:
            r["inference"] = time_inference(GraspDetector.from_checkpoint(ck), frames)
        results["runs"].append(r)
        # Fig. 15: one frame per test object, several objects.
        gts = read_positives(dataset_dir, idx, source, good_per_object or None)
        rng = np.random.default_rng(seed)
        objs = np.unique(info.object_id[idx])
        pick = []
        has_gt = np.array([len(g) > 0 for g in gts], bool)
        for r_i, o in enumerate(rng.permutation(objs)[:n_figure]):
            cand = np.flatnonzero((info.object_id[idx] == o) & has_gt)
            lit = cand[info.lighting[idx[cand]] == (1 - r_i % 2)]  # alternate bright and dark rows
            cand = lit if len(lit) else cand
            if len(cand):
                pick.append(int(cand[len(cand) // 2]))
        if pick:
            titles = [f"{info.objects[info.object_id[idx[i]]] if info.objects else info.object_id[idx[i]]}\n"
                      f"{LIGHT[int(info.lighting[idx[i]])].lower()}" for i in pick]
            plot_detections(frames[pick], [gts[i] for i in pick], [dets[i] for i in pick], titles,
                            out / f"fig15_{r['split']}.png")
    thr = ", ".join(f"({100 * j:g}%, {a:g}°)" for j, a in metrics.THRESHOLDS)
    all_splits = "all frames" if all_frames or split == "all" else "test folds"
    density = (f"the first {good_per_object} good multi-grasps of each object and its marked grasp"
               if good_per_object else "every labelled good grasp")
    md = [f"Top-1 accuracy on `{shown_path(dataset_dir)}` against the `{source}` annotations, {density} "
          f"({all_splits}; detections ranked by the {score} score; frames without labels count as misses)."
          + "".join(f" The `{s}` annotations hold no label (episodes without LED steps) and are not scored."
                    for s in info.sources if s not in labelled), "",
          metrics.tables_markdown(table_rows, [n for n in SPLIT_NAMES.values()
                                               if any(n in row for row in table_rows.values())]), "",
          f"Accuracy (%) [binomial 95 % interval over frames] at (Jaccard, angle) = {thr}, against each annotation "
          "source; by object: the object-bootstrap 95 % interval of the (25%, 30°) accuracy (the test objects "
          "resampled; a frame's neighbours are near-duplicates, so the binomial interval is far narrower than what "
          "other objects would give: compare runs and baselines with this one, evgrasp.studies.compare); "
          f"rows without a note score against {density}, rows marked \"all labels\" against every labelled good "
          "grasp; unlabelled: test frames without a good grasp (counted as misses); good grasps/object: labelled good "
          "grasps per frame of each test object; margin: the detector's (25%, 30°) accuracy minus the best "
          "baseline's on the same frames [object-bootstrap 95 % interval of the per-object difference]; bad accepted: "
          "labelled bad grasps the metric accepts when scored as predictions.", "",
          "| split | run | annotations | frames | unlabelled | good grasps/object | "
          + " | ".join(f"({100 * j:g}%, {a:g}°)" for j, a in metrics.THRESHOLDS)
          + " | (25%, 30°) by object | best baseline | margin | bad accepted (25%, 30°) | bad accepted (40%, 15°) |",
          "|---" * (11 + len(metrics.THRESHOLDS)) + "|", *lines, "",
          "Baselines on the same frames (evgrasp.detect.baselines), accuracy (%) [95 % interval]:", "",
          "| split | run | annotations | baseline | (25%, 30°) | (40%, 15°) |", "|---|---|---|---|---|---|",
          *base_lines, "",
          "Where the detector's top-1 lands at (25%, 30°), % of the frames (evgrasp.metrics.miss_modes): a hit; "
          "on a label but off its angle; within the angle of a label it overlaps by 25 % or less (shifted); "
          "overlapping labels only off the angle and by 25 % or less; overlapping no label (elsewhere); no "
          "prediction; a frame without a label:", "",
          "| split | run | annotations | " + " | ".join(metrics.MISS_MODES) + " |",
          "|---" * (3 + len(metrics.MISS_MODES)) + "|", *miss_lines]
    if blind_lines:
        md += ["", "Label-blind reference on the same frames (evgrasp.metrics.label_blind_hits): the expected score of "
               "a top-1 drawn uniformly from the frame's every labelled good grasp, scored as the detector is. It is "
               "what finding true good grasps scores without knowing which of them are labelled; it uses the exact "
               "labels, so it is a reference, not a baseline, and it is not in the margin. Accuracy (%) [by object]:",
               "", "| split | run | annotations | reference (25%, 30°) | reference (40%, 15°) | "
               "detector − reference |",
               "|---|---|---|---|---|---|", *blind_lines]
    for r in results["runs"]:
        if "inference" in r:
            t = r["inference"]
            md += ["", f"Inference ({Path(r['checkpoint']).parent.name}, {t['threads']} thread(s)): wall "
                   f"{t['mean_ms']:.1f} ms mean / {t['median_ms']:.1f} ms median, CPU time {t['cpu_mean_ms']:.1f} ms "
                   f"mean / {t['cpu_median_ms']:.1f} ms median per frame (load average {t['load_avg_1min']:.1f})."]
    results["tables"] = table_rows
    write_json_atomic(out / "results.json", results, indent=1)
    (out / "tables.md").write_text("\n".join(md) + "\n")
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description="Evaluate grasp detectors with the rectangle metric (Tables I, II).")
    ap.add_argument("run", help="checkpoint, run folder, or folder of run folders")
    ap.add_argument("dataset", help="assembled dataset folder")
    ap.add_argument("--split", choices=EVAL_SPLITS, help="default: each run's own split; all: every frame")
    ap.add_argument("--fold", type=int)
    ap.add_argument("--source", default=None, choices=SOURCES,
                    help="annotations for the tables (default gt, or tracked in a dataset without ground truth)")
    ap.add_argument("--all-frames", action="store_true", help="evaluate every frame, not a test fold")
    ap.add_argument("--out", help="output folder (default RUN/eval)")
    ap.add_argument("--overwrite", action="store_true", help="replace the results of an earlier evaluation in --out")
    ap.add_argument("--time", action="store_true", help="also time single-core inference")
    ap.add_argument("--score", default="grasp", choices=SCORES,
                    help="rank detections by 1 - p(no grasp) ('grasp') or by the angle class's probability ('class')")
    ap.add_argument("--good-per-object", type=int, default=HEADLINE_GOOD,
                    help=f"the headline's label density: score against the first K good multi-grasps of each object "
                         f"and its marked grasp, and against every label beside it (default {HEADLINE_GOOD}; 0: "
                         "every label only)")
    a = ap.parse_args(argv)
    if a.fold is not None and (a.all_frames or a.split == "all"):
        raise ValueError("--fold picks a test fold, and --split all / --all-frames score every frame; drop one")
    if a.all_frames and a.split not in (None, "all"):
        raise ValueError(f"--all-frames scores every frame, --split {a.split} a test fold of it; drop one")
    if a.good_per_object < 0:
        raise ValueError(f"--good-per-object must be >= 0 (0: every label), got {a.good_per_object}")
    evaluate(a.run, a.dataset, a.out, a.split, a.fold, a.source, a.all_frames, timing=a.time, score=a.score,
             good_per_object=a.good_per_object, overwrite=a.overwrite)
    print(((Path(a.out) if a.out else default_out(a.run)) / "tables.md").read_text())


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
