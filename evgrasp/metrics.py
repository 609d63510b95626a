"""The rectangle metric for grasp detection (Section VI-B, eq. (15)).

A predicted grasp is correct when, for SOME ground-truth grasp of the image,
both hold:

- Jaccard index ``J = |g_p ∩ g_t| / |g_p ∪ g_t|`` (eq. (15)) strictly greater
  than the Jaccard threshold (25% in the paper), and
- angle difference, with 180° wrap-around, at most the angle threshold (30°).

Both conditions are checked against the same ground-truth grasp.  Top-1
accuracy takes the highest-scoring prediction of each image (Section VI-C).

Rectangles are (4, 2) pixel corners in LED order 1-4 (grasping edges (1,2) and
(3,4)); see :mod:`evgrasp.markers`.  Overlaps are exact polygon geometry
(shapely), not rasterisation.
"""
from __future__ import annotations

import statistics
from typing import Sequence

import numpy as np
import shapely

from evgrasp.markers import POLYGON_ORDER, corners_to_grasp

__all__ = [
    "TABLE1_JACCARDS", "TABLE1_ANGLE_DEG", "TABLE2_ANGLES_DEG", "TABLE2_JACCARD",
    "rect_iou", "rect_iou_matrix", "angle_diff", "grasp_angle",
    "is_correct", "top1_correct", "top1_accuracy", "paper_tables", "tables_markdown", "binomial_ci",
    "pct_interval", "pct_mean_interval", "HEADLINE", "STRICT", "THRESHOLDS", "top1_hits", "hits_summary",
    "label_blind_hits", "threshold_summary", "acceptance_summary",
    "MISS_MODES", "miss_modes", "miss_summary", "object_bootstrap", "two_level_bootstrap", "object_intervals",
]

# Table I: Jaccard thresholds at a 30° angle threshold; Table II: angle thresholds at 25% Jaccard.
TABLE1_JACCARDS = (0.25, 0.30, 0.35, 0.40)
TABLE1_ANGLE_DEG = 30.0
TABLE2_ANGLES_DEG = (15.0, 20.0, 25.0, 30.0)
TABLE2_JACCARD = 0.25
# The headline (Jaccard, angle) pair and the stricter ones reported beside it.
HEADLINE = (0.25, 30.0)
STRICT = (0.40, 15.0)
THRESHOLDS = (HEADLINE, (0.40, 30.0), (0.25, 15.0), STRICT)


def _as_rects(corners, name: str) -> np.ndarray:
    """Any (4, 2) or (N, 4, 2) corner array (or list of them) -> (N, 4, 2) float64."""
    c = np.asarray(corners, dtype=np.float64)
    if c.size == 0:
        return np.zeros((0, 4, 2))
    if c.shape[-2:] != (4, 2):
        raise ValueError(f"{name} must be (4, 2) or (N, 4, 2) corner arrays in LED order, got shape {c.shape}")
    return c.reshape(-1, 4, 2)


def _polygons(rects: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4, 2) LED-order corners -> shapely polygons (N,) and a validity mask (N,).

    Invalid: any non-finite coordinate, zero area, or a self-intersecting outline
    (corners not in LED order); those rectangles overlap nothing.
    """
    n = rects.shape[0]
    ok = np.all(np.isfinite(rects), axis=(1, 2))
    ring = rects[:, list(POLYGON_ORDER), :]
    ring = np.where(ok[:, None, None], ring, 0.0)
    polys = shapely.polygons(np.concatenate([ring, ring[:, :1]], axis=1)) if n else np.zeros(0, dtype=object)
    ok &= shapely.is_valid(polys) & (shapely.area(polys) > 0.0)
    return polys, ok


def rect_iou_matrix(a, b) -> np.ndarray:
    """Jaccard index (eq. (15)) of every pair: a (N, 4, 2), b (M, 4, 2) pixels -> (N, M) float64 in [0, 1].

    A degenerate rectangle (NaN/inf corner, zero area, self-intersecting outline)
    has IoU 0.0 with everything, itself included.
    """
    ra, rb = _as_rects(a, "a"), _as_rects(b, "b")
    out = np.zeros((ra.shape[0], rb.shape[0]))
    if out.size == 0:
        return out
    pa, oka = _polygons(ra)
    pb, okb = _polygons(rb)
    ia, ib = np.nonzero(oka[:, None] & okb[None, :])
    if ia.size:
        inter = shapely.area(shapely.intersection(pa[ia], pb[ib]))
        union = shapely.area(pa[ia]) + shapely.area(pb[ib]) - inter
        out[ia, ib] = np.clip(inter / union, 0.0, 1.0)
    return out


def rect_iou(a, b) -> float:
    """Jaccard index (eq. (15)) of two (4, 2) LED-order rectangles; 0.0 if either is degenerate."""
    ra, rb = _as_rects(a, "a"), _as_rects(b, "b")
    if ra.shape[0] != 1 or rb.shape[0] != 1:
        raise ValueError(f"rect_iou takes two (4, 2) rectangles; use rect_iou_matrix for batches, "
                         f"got {np.shape(a)} and {np.shape(b)}")
    return float(rect_iou_matrix(ra, rb)[0, 0])


def angle_diff(a_deg, b_deg):
    """Undirected angle difference in degrees, in [0, 90]: grasp angles wrap at 180° (0° and 179° are 1° apart).

    Broadcasts like numpy; NaN in gives NaN out.
    """
    d = np.mod(np.asarray(a_deg, dtype=np.float64) - np.asarray(b_deg, dtype=np.float64), 180.0)
    return np.minimum(d, 180.0 - d)


def grasp_angle(corners) -> np.ndarray:
    """(..., 4, 2) LED-order corners -> (...) θ in [0°, 180°), the direction of the auxiliary edge 1->3."""
    return corners_to_grasp(corners)[..., 4]


def _match(pred: np.ndarray, gts: np.ndarray):
    """IoU (P, G) and angle difference (P, G) of predictions against ground truths."""
    iou = rect_iou_matrix(pred, gts)
    dang = angle_diff(grasp_angle(pred)[:, None], grasp_angle(gts)[None, :])
    return iou, dang


def is_correct(pred_corners, gt_corners_list, jaccard: float = 0.25, angle_deg: float = 30.0) -> bool:
    """Rectangle metric (Section VI-B) for one (4, 2) prediction against (G, 4, 2) ground truths.

    True when some ground-truth grasp has IoU > ``jaccard`` and angle difference
    <= ``angle_deg`` with the prediction.  No ground truth -> False.
    """
    pred = _as_rects(pred_corners, "pred_corners")
    if pred.shape[0] != 1:
        raise ValueError(f"is_correct takes one (4, 2) prediction, got shape {np.shape(pred_corners)}")
    gts = _as_rects(gt_corners_list, "gt_corners_list")
    if gts.shape[0] == 0:
        return False
    iou, dang = _match(pred, gts)
    return bool(np.any((iou > jaccard) & (dang <= angle_deg)))


def _top1(preds, scores) -> np.ndarray | None:
    """The highest-scoring (4, 2) prediction of one image, or None if it has none."""
    p = _as_rects(preds, "preds")
    if p.shape[0] == 0:
        return None
    if scores is None:
        return p[:1]
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if s.shape[0] != p.shape[0]:
        raise ValueError(f"scores must give one score per prediction, got {s.shape[0]} scores for {p.shape[0]}")
    return p[int(np.argmax(s))][None]


def _top1_tables(preds_per_image, gts_per_image, scores_per_image):
    """Per image: IoU (G,) and angle difference (G,) of its top-1 prediction against each ground truth."""
    if len(preds_per_image) != len(gts_per_image):
        raise ValueError(f"got predictions for {len(preds_per_image)} images and ground truth "
                         f"for {len(gts_per_image)}; pass one entry per image in both")
    if scores_per_image is not None and len(scores_per_image) != len(preds_per_image):
        raise ValueError("scores_per_image must have one entry per image (or be None: predictions sorted by score)")
    out = []
    for i, (preds, gts) in enumerate(zip(preds_per_image, gts_per_image)):
        top = _top1(preds, None if scores_per_image is None else scores_per_image[i])
        g = _as_rects(gts, "gts")
        if top is None or g.shape[0] == 0:
            out.append((np.zeros(0), np.zeros(0)))
        else:
            iou, dang = _match(top, g)
            out.append((iou[0], dang[0]))
    return out


def _accuracy(tables, jaccard: float, angle_deg: float) -> float:
    if not tables:
        return float("nan")
    return float(np.mean([bool(np.any((iou > jaccard) & (d <= angle_deg))) for iou, d in tables]))


def top1_correct(preds_per_image: Sequence, gts_per_image: Sequence, scores_per_image: Sequence | None = None,
                 jaccard: float = 0.25, angle_deg: float = 30.0) -> np.ndarray:
    """(N,) bool: is each image's top-1 prediction correct (rectangle metric)?

    preds_per_image: N entries of (P_i, 4, 2) corners; gts_per_image: N entries of
    (G_i, 4, 2).  scores_per_image: N entries of (P_i,) scores, or None when the
    predictions are already sorted by decreasing score.  An image with no
    prediction (or no ground truth) counts as incorrect.
    """
    tables = _top1_tables(preds_per_image, gts_per_image, scores_per_image)
    return np.array([bool(np.any((iou > jaccard) & (d <= angle_deg))) for iou, d in tables], dtype=bool)


def top1_accuracy(preds_per_image: Sequence, gts_per_image: Sequence, scores_per_image: Sequence | None = None,
                  jaccard: float = 0.25, angle_deg: float = 30.0) -> float:
    """Fraction of images whose top-1 prediction is correct (see :func:`top1_correct`); NaN for no images."""
    ok = top1_correct(preds_per_image, gts_per_image, scores_per_image, jaccard, angle_deg)
    return float(ok.mean()) if ok.size else float("nan")


def paper_tables(preds_per_image: Sequence, gts_per_image: Sequence,
                 scores_per_image: Sequence | None = None) -> dict:
    """Top-1 accuracies on the grids of the paper's Table I and Table II (fractions in [0, 1]).

    Returns a JSON-able dict::

        {"n_images": N,
         "table1": {"angle_deg": 30.0, "jaccard": [0.25, 0.30, 0.35, 0.40], "accuracy": [...]},
         "table2": {"jaccard": 0.25, "angle_deg": [15.0, 20.0, 25.0, 30.0], "accuracy": [...]}}
    """
    tables = _top1_tables(preds_per_image, gts_per_image, scores_per_image)
    return {
        "n_images": len(tables),
        "table1": {"angle_deg": TABLE1_ANGLE_DEG, "jaccard": list(TABLE1_JACCARDS),
                   "accuracy": [_accuracy(tables, j, TABLE1_ANGLE_DEG) for j in TABLE1_JACCARDS]},
        "table2": {"jaccard": TABLE2_JACCARD, "angle_deg": list(TABLE2_ANGLES_DEG),
                   "accuracy": [_accuracy(tables, TABLE2_JACCARD, a) for a in TABLE2_ANGLES_DEG]},
    }


def hits_summary(ok: np.ndarray, thresholds=THRESHOLDS) -> dict:
    """(N, T) bool hits at each threshold pair -> counts, accuracies and Wilson 95 % intervals."""
    n = int(ok.shape[0])
    k = [int(v) for v in ok.sum(axis=0)] if n else [0] * len(thresholds)
    return {"n_images": n, "thresholds": [list(p) for p in thresholds], "n_correct": k,
            "accuracy": [c / n if n else float("nan") for c in k],
            "ci95": [list(binomial_ci(c, n)) if n else [float("nan")] * 2 for c in k]}


def top1_hits(preds_per_image: Sequence, gts_per_image: Sequence, scores_per_image: Sequence | None = None,
              thresholds=THRESHOLDS) -> np.ndarray:
    """(N, T) bool: whether each image's top-1 prediction matches one of its ground truths at each (Jaccard, angle)
    pair of ``thresholds``; images without a prediction or without ground truth are misses."""
    tables = _top1_tables(preds_per_image, gts_per_image, scores_per_image)
    ok = np.array([[bool(np.any((iou > j) & (d <= a))) for j, a in thresholds] for iou, d in tables], bool)
    return ok.reshape(len(tables), len(thresholds))


def label_blind_hits(candidates_per_image: Sequence, gts_per_image: Sequence, thresholds=THRESHOLDS) -> np.ndarray:
    """(N, T) float: per image, the share of its candidate rectangles (C_i, 4, 2) that match one of its ground
    truths at each (Jaccard, angle) pair: the expected :func:`top1_hits` of a predictor whose top-1 is one
    candidate drawn uniformly.  With an image's every exact good grasp as the candidates and the few scored labels
    as the ground truths, it is what a detector that finds true good grasps, blind to which ones were labelled,
    scores.  Images without a candidate or without ground truth score 0 (misses)."""
    if len(candidates_per_image) != len(gts_per_image):
        raise ValueError(f"got candidates for {len(candidates_per_image)} images and ground truth for "
                         f"{len(gts_per_image)}; pass one entry per image in both")
    out = np.zeros((len(gts_per_image), len(thresholds)))
    for i, (cand, gts) in enumerate(zip(candidates_per_image, gts_per_image)):
        c, g = _as_rects(cand, "candidates"), _as_rects(gts, "gts")
        if c.shape[0] and g.shape[0]:
            iou, dang = _match(c, g)
            out[i] = [np.any((iou > j) & (dang <= a), axis=1).mean() for j, a in thresholds]
    return out


# Why a top-1 prediction misses (:func:`miss_modes`), in order of precedence.
MISS_MODES = ("hit", "wrong angle", "shifted", "shifted, wrong angle", "elsewhere", "no prediction", "unlabelled")


def miss_modes(preds_per_image: Sequence, gts_per_image: Sequence, scores_per_image: Sequence | None = None,
               jaccard: float = HEADLINE[0], angle_deg: float = HEADLINE[1]) -> np.ndarray:
    """(N,) index into :data:`MISS_MODES` of each image's top-1 outcome at (``jaccard``, ``angle_deg``):

    - ``hit``: the rectangle metric accepts it (some ground truth passes both tests);
    - ``wrong angle``: some ground truth overlaps it by more than ``jaccard``, but none of those within the angle;
    - ``shifted``: some ground truth within the angle overlaps it, by ``jaccard`` or less (a position or size
      error: the right grasp direction, not on a labelled grasp);
    - ``shifted, wrong angle``: it overlaps ground truths only by ``jaccard`` or less and off the angle;
    - ``elsewhere``: it overlaps no ground truth at all (another part of the object, or off it);
    - ``no prediction``; ``unlabelled``: the image has no ground truth (a miss whatever is predicted).
    """
    tables = _top1_tables(preds_per_image, gts_per_image, scores_per_image)
    out = np.empty(len(tables), np.int64)
    for i, (iou, d) in enumerate(tables):
        if len(_as_rects(gts_per_image[i], "gts")) == 0:
            out[i] = 6
        elif len(iou) == 0:
            out[i] = 5
        else:
            near, aligned = iou > jaccard, d <= angle_deg
            out[i] = (0 if np.any(near & aligned) else 1 if np.any(near) else 2 if np.any(aligned & (iou > 0))
                      else 3 if np.any(iou > 0) else 4)
    return out


def miss_summary(modes: np.ndarray) -> dict:
    """{mode: share of the images} over :data:`MISS_MODES` for the (N,) indices of :func:`miss_modes`, with
    ``n_images``."""
    modes = np.asarray(modes, np.int64)
    n = len(modes)
    return {"n_images": n, **{m: float(np.mean(modes == k)) if n else float("nan") for k, m in enumerate(MISS_MODES)}}


def threshold_summary(preds_per_image: Sequence, gts_per_image: Sequence, scores_per_image: Sequence | None = None,
                      thresholds=THRESHOLDS) -> dict:
    """Top-1 accuracy at each (Jaccard, angle) pair of ``thresholds`` with its binomial 95 % interval.

    Images without a prediction or without ground truth count as misses.  Returns {"n_images", "thresholds",
    "n_correct", "accuracy", "ci95"} (fractions in [0, 1]); :func:`hits_summary` of :func:`top1_hits`.
    """
    return hits_summary(top1_hits(preds_per_image, gts_per_image, scores_per_image, thresholds), thresholds)


def acceptance_summary(bad_per_image: Sequence, gts_per_image: Sequence, thresholds=THRESHOLDS) -> dict:
    """How often the metric accepts a labelled bad grasp: each image's (4, 2) bad grasp scored as if it were the
    top-1 prediction against the image's good grasps, at each threshold pair (:func:`threshold_summary`).
    Images whose bad grasp has a non-finite corner, or that have no good grasp, are left out."""
    keep = [i for i, (b, g) in enumerate(zip(bad_per_image, gts_per_image))
            if np.all(np.isfinite(np.asarray(b, np.float64))) and len(g)]
    return threshold_summary([np.asarray(bad_per_image[i], np.float64).reshape(1, 4, 2) for i in keep],
                             [gts_per_image[i] for i in keep], None, thresholds)


def tables_markdown(results: dict, splits: Sequence[str] = ("image-wise", "object-wise")) -> str:
    """Markdown for Tables I and II in the paper's layout (accuracies in %).

    results: {row label (e.g. "Light", "Dark"): {split name: paper_tables(...)}};
    a missing split prints as "-".
    """
    def block(key: str, title: str, thr_key: str, fmt) -> list[str]:
        any_t = next((t for row in results.values() for t in row.values()), None)
        thr = any_t[key][thr_key] if any_t else (TABLE1_JACCARDS if key == "table1" else TABLE2_ANGLES_DEG)
        head = "| Light condition | " + " | ".join(f"{s} {fmt(v)}" for s in splits for v in thr) + " |"
        lines = [title, "", head, "|---" * (1 + len(splits) * len(thr)) + "|"]
        for label, row in results.items():
            cells = []
            for s in splits:
                t = row.get(s)
                acc = t[key]["accuracy"] if t else [float("nan")] * len(thr)
                cells += ["-" if not np.isfinite(a) else f"{100 * a:.1f}" for a in acc]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        return lines

    t1 = block("table1", f"Table I: accuracy (%) at Jaccard thresholds (angle threshold {TABLE1_ANGLE_DEG:g}°)",
               "jaccard", lambda v: f"{100 * v:g}%")
    t2 = block("table2", f"Table II: accuracy (%) at angle thresholds (Jaccard threshold {100 * TABLE2_JACCARD:g}%)",
               "angle_deg", lambda v: f"{v:g}°")
    return "\n".join(t1 + [""] + t2) + "\n"


def binomial_ci(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n (e.g. failed trials of n), as fractions in [0, 1]."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    z = statistics.NormalDist().inv_cdf(0.5 + level / 2)
    centre = (k + z * z / 2) / (n + z * z)
    half = z / (n + z * z) * np.sqrt(k * (n - k) / n + z * z / 4)
    return max(0.0, float(centre - half)), min(1.0, float(centre + half))


def pct_interval(ci, sign: str = "") -> str:
    """An interval of fractions as "[lo, hi]" in % to one decimal ("-" for None or NaN bounds); ``sign="+"`` writes
    the signs of a difference."""
    lo, hi = ci if ci is not None else (float("nan"),) * 2
    return "-" if not np.isfinite(lo) else f"[{100 * lo:{sign}.1f}, {100 * hi:{sign}.1f}]"


def pct_mean_interval(interval, sign: str = "") -> str:
    """(mean, lo, hi) of fractions -> "mean [lo, hi]" in % to one decimal (:func:`pct_interval`)."""
    return f"{100 * interval[0]:{sign}.1f} {pct_interval(interval[1:], sign)}"


def object_bootstrap(scores, weights, n_boot: int = 10_000, seed: int = 0,
                     level: float = 0.95) -> tuple[float, float, float]:
    """(weighted mean, lower, upper): the percentile interval of the frame-weighted mean of per-object ``scores``
    over ``n_boot`` resamples of the objects with replacement (a cluster bootstrap: frames of one object are
    near-duplicates, so :func:`binomial_ci` over frames is too narrow for what another set of objects would give).
    One run of :func:`two_level_bootstrap`."""
    s, w = np.asarray(scores, float), np.asarray(weights, float)
    if s.ndim != 1 or s.shape != w.shape or len(s) < 2 or (w <= 0).any():
        raise ValueError(f"need one score and one positive weight per object, at least two objects; got "
                         f"{s.shape} scores and {w.shape} weights")
    return two_level_bootstrap(s, None, w, n_boot, seed, level)["a"]


def two_level_bootstrap(a, b, weights, n_boot: int = 10_000, seed: int = 0, level: float = 0.95) -> dict:
    """Intervals of side A's and side B's mean score and of B − A, for per-run, per-object scores ``a`` (m, K) and
    ``b`` (n, K) on the same K objects: each resample draws the objects with replacement (the same draw for every
    run, frame-weighted by ``weights``) and then each side's runs with replacement.  {"a", "b", "b_minus_a"}: (mean,
    lower, upper); ``b`` None: {"a"} alone, with the same draws.  With one run per side, "b_minus_a" is
    :func:`object_bootstrap` of the paired difference, draw for draw."""
    sides = {"a": np.atleast_2d(np.asarray(a, float))}
    if b is not None:
        sides["b"] = np.atleast_2d(np.asarray(b, float))
    w = np.asarray(weights, float)
    k = w.shape[0]
    if any(x.shape[1] != k for x in sides.values()) or (w <= 0).any():
        raise ValueError(f"need a score per run and object and a positive weight per object; got "
                         f"{[x.shape for x in sides.values()]} scores and {w.shape} weights")
    if k < 2:
        raise ValueError("an object bootstrap needs at least two test objects; compare evaluations of a split "
                         "that tests two or more")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, k, (n_boot, k))
    runs = {s: rng.integers(0, len(x), (n_boot, len(x))) for s, x in sides.items()}
    wp = w[pick]
    boot, point = {}, {}
    for s, x in sides.items():
        per_run = np.einsum("rbk,bk->br", x[:, pick], wp) / wp.sum(1, keepdims=True)  # (n_boot, runs)
        boot[s] = np.take_along_axis(per_run, runs[s], 1).mean(1)
        point[s] = float((x @ w).mean() / w.sum())
    if b is not None:
        boot["b_minus_a"], point["b_minus_a"] = boot["b"] - boot["a"], point["b"] - point["a"]
    q = [(1 - level) / 2, (1 + level) / 2]
    return {s: (point[s], *(float(v) for v in np.quantile(boot[s], q))) for s in boot}


def object_intervals(per_object: dict, margin_over: str | None = None, n_boot: int = 10_000,
                     seed: int = 0) -> dict:
    """Object-bootstrap 95 % intervals of an evaluation's per-object top-1 (``{object: {"frames": n, scorer:
    share hit}}``): ``{"n_objects": K, scorer: [lo, hi], ..., "margin": [lo, hi]}``, the margin being the
    detector's top-1 minus ``margin_over``'s, object by object.  Every scorer is resampled with the same draws.
    Fewer than two objects: NaN intervals."""
    objs = sorted(per_object)
    scorers = [k for k in (per_object[objs[0]] if objs else {}) if k != "frames"]
    if margin_over is not None and margin_over not in scorers:
        raise ValueError(f"no per-object scores of {margin_over!r}; choose one of {scorers}")
    w = np.array([per_object[o]["frames"] for o in objs], float)
    col = {k: np.array([per_object[o][k] for o in objs], float) for k in scorers}
    if margin_over is not None and "detector" in col:
        col["margin"] = col["detector"] - col[margin_over]
    if len(objs) < 2:
        return {"n_objects": len(objs), **{k: [float("nan")] * 2 for k in col}}
    return {"n_objects": len(objs), **{k: list(object_bootstrap(v, w, n_boot, seed)[1:]) for k, v in col.items()}}
