"""Baselines scored on the same frames as the detector, with the same rectangle metric (evgrasp.metrics).

A detector's accuracy means little without what trivial predictors reach on the same frames:

- ``mean_centre``: a rectangle at the mean centre (and mean size) of the frame's own good grasps, at a random
  angle (seeded).  It knows where the object is; what it lacks is the angle.
- ``train_mean``: the training set's mean good grasp (centre, size; angle by the circular mean of 2θ), the same
  rectangle for every frame.
- ``nearest_neighbour``: the training frame closest to the test frame in raw pixels (merged frames downsampled by
  block means, L2), whose top label (its LED-marked good grasp, else its first good grasp) is copied.
"""
from __future__ import annotations

import numpy as np

from evgrasp.dataset.format import DatasetFile
from evgrasp.markers import corners_to_grasp, grasp_to_corners

__all__ = ["BASELINES", "mean_centre_random_angle", "mean_grasp", "downsample", "nearest_indices", "top_label",
           "nearest_training_frames", "baseline_predictions"]

BASELINES = ("mean_centre", "train_mean", "nearest_neighbour")
_NONE = np.zeros((0, 4, 2))  # no prediction: a miss


def mean_centre_random_angle(gts_per_image, rng: np.random.Generator) -> list:
    """Per image: (1, 4, 2) rectangle at the mean centre and mean (w, h) of its good grasps, angle uniform in
    [0°, 180°) from ``rng`` (one draw per image, in order); (0, 4, 2) for an image without good grasps."""
    out = []
    for g in gts_per_image:
        theta = rng.uniform(0.0, 180.0)
        if len(g) == 0:
            out.append(_NONE)
            continue
        cx, cy, w, h = corners_to_grasp(np.asarray(g, np.float64))[:, :4].mean(axis=0)
        out.append(grasp_to_corners(np.array([cx, cy, w, h, theta]))[None])
    return out


def mean_grasp(labels) -> np.ndarray:
    """(4, 2) mean of grasps (G, 4, 2): mean centre and size, angle the circular mean of 2θ halved (grasp angles
    wrap at 180°).  Raises ValueError for no grasps."""
    g = corners_to_grasp(np.asarray(labels, np.float64).reshape(-1, 4, 2))
    if len(g) == 0:
        raise ValueError("no training grasps to average: the training set has no labelled good grasp")
    two = np.radians(2.0 * g[:, 4])
    theta = np.degrees(np.arctan2(np.sin(two).mean(), np.cos(two).mean())) / 2.0 % 180.0
    return grasp_to_corners(np.r_[g[:, :4].mean(axis=0), theta])


def downsample(frames, factor: int = 8) -> np.ndarray:
    """(N, H, W, C) uint8 -> (N, (H//f)·(W//f)·C) float32 block means (raw pixels, f = ``factor``)."""
    f = np.asarray(frames)
    if f.ndim != 4 or factor < 1:
        raise ValueError(f"need (N, H, W, C) frames and factor >= 1, got shape {f.shape} and factor {factor}")
    h, w = f.shape[1] // factor, f.shape[2] // factor
    crop = f[:, :h * factor, :w * factor].astype(np.float32)
    return crop.reshape(len(f), h, factor, w, factor, -1).mean(axis=(2, 4)).reshape(len(f), -1)


def nearest_indices(train_feats: np.ndarray, test_feats: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """(M,) index of each test row's nearest training row (squared L2; ties: the lowest index)."""
    if len(train_feats) == 0:
        raise ValueError("nearest-neighbour lookup needs training frames")
    tr = np.asarray(train_feats, np.float32)  # float32: a 100k-frame training set stays under 1 GB
    sq = (tr.astype(np.float64) ** 2).sum(axis=1)
    out = np.empty(len(test_feats), np.int64)
    for s in range(0, len(test_feats), chunk):
        q = np.asarray(test_feats[s:s + chunk], np.float32)
        d = sq[None, :] - 2.0 * q @ tr.T  # + |q|² is the same for every training row
        out[s:s + chunk] = np.argmin(d, axis=1)
    return out


def top_label(good, positives) -> np.ndarray:
    """(1, 4, 2) a frame's top label: its LED-marked good grasp when finite, else its first good grasp;
    (0, 4, 2) when it has none."""
    g = np.asarray(good, np.float64).reshape(4, 2)
    if np.all(np.isfinite(g)):
        return g[None]
    return np.asarray(positives, np.float64)[:1].reshape(-1, 4, 2)


def nearest_training_frames(dataset_dir, train_idx, test_idx, factor: int = 8, test_frames=None, train_dir=None,
                            block: int = 1024) -> np.ndarray:
    """(M,) index of each test frame's nearest training frame in raw pixels (:func:`downsample`, L2), an index of
    ``train_dir`` (None: ``dataset_dir``, which holds the test frames).  test_frames: the (M, H, W, C) test frames
    when already read.  Training frames are read in blocks."""
    tr = np.asarray(train_idx, np.int64)
    with DatasetFile(dataset_dir if train_dir is None else train_dir) as f:
        feats = np.concatenate([downsample(f.frames(tr[s:s + block]), factor) for s in range(0, len(tr), block)])
    if test_frames is None:
        with DatasetFile(dataset_dir) as f:
            test_frames = f.frames(test_idx)
    q = downsample(test_frames, factor)
    if q.shape[1] != feats.shape[1]:
        raise ValueError(f"the training frames ({train_dir}) and the test frames ({dataset_dir}) differ in size or "
                         "channels; build both datasets with the same --channels and camera")
    return tr[nearest_indices(feats, q)]


def baseline_predictions(dataset_dir, train_idx, test_idx, source: str, seed: int = 0, factor: int = 8,
                         test_gts=None, nearest=None, max_multi: int | None = None, train_dir=None) -> dict:
    """{baseline name: [(P_i, 4, 2) prediction of each test frame]}: the baselines of :data:`BASELINES` for the
    frames ``test_idx``, labels from ``source``.  Without training frames only ``mean_centre`` is made.
    test_gts: the test frames' good grasps when already read; nearest: :func:`nearest_training_frames` when
    already found (it does not depend on the source); max_multi: the label density
    (:func:`evgrasp.dataset.format.positive_corners`); train_dir: the dataset of the training frames ``train_idx``
    (None: ``dataset_dir``), for a test set the run never saw."""
    if nearest is None and len(train_idx):
        nearest = nearest_training_frames(dataset_dir, train_idx, test_idx, factor, train_dir=train_dir)
    with DatasetFile(dataset_dir) as f:
        gts = f.positives(source, test_idx, max_multi) if test_gts is None else test_gts
    out = {"mean_centre": mean_centre_random_angle(gts, np.random.default_rng(seed))}
    train_idx = np.asarray(train_idx, np.int64)
    if len(train_idx) == 0:
        return out
    with DatasetFile(dataset_dir if train_dir is None else train_dir) as f:
        labels = [p for p in f.positives(source, train_idx, max_multi) if len(p)]
        if labels:
            out["train_mean"] = [mean_grasp(np.concatenate(labels))[None]] * len(gts)
        good = f.grasps(source, "good")
        out["nearest_neighbour"] = [top_label(good[j], p)
                                    for j, p in zip(nearest, f.positives(source, nearest, max_multi))]
    return out
