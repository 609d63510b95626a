"""An assembled dataset folder for the detector: what it reads through :mod:`evgrasp.dataset.format` (the files'
owner, layout in docs/format.md), augmentation and the torch ``Dataset``.

DIR/dataset.h5: merged frames of C encoding channels (``DatasetInfo.channels``; by default the paper's [Frequency,
SAE, LIF]) and the grasp labels of each frame; DIR/splits.json: fold i of
a split = its test frames.  The positives of a frame are :func:`evgrasp.dataset.format.positive_corners`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from evgrasp.dataset.format import SOURCES, DatasetFile, positive_corners, read_splits
from evgrasp.dataset.splits import STORED_SPLITS
from evgrasp.markers import corners_to_grasp

from .box_utils import grasps_to_targets

__all__ = ["SPLITS", "EVAL_SPLITS", "SOURCES", "DatasetInfo", "read_info", "split_indices", "training_frames",
           "positive_corners", "read_positives", "labelled_sources", "complete_mask", "read_frames", "FileFrames",
           "FRAMES", "augment", "frame_to_tensor", "GraspFrames", "collate"]

SPLITS = STORED_SPLITS  # the folds of splits.json (evgrasp.dataset.splits)
EVAL_SPLITS = SPLITS + ("all",)  # "all": every frame is a test frame (a dataset the run never saw)


@dataclass(frozen=True)
class DatasetInfo:
    """Per-frame metadata of a dataset folder; arrays (N,)."""
    path: Path
    n_frames: int
    height: int
    width: int
    lighting: np.ndarray  # uint8, 1 bright, 0 dark
    object_id: np.ndarray  # int32 index into objects
    episode_id: np.ndarray
    objects: tuple
    sources: tuple
    channels: tuple  # the merged frame's encodings, in order (evgrasp.encode.ENCODINGS names)


def read_info(dataset_dir) -> DatasetInfo:
    """Metadata of DIR/dataset.h5; raises ValueError when the folder is not an assembled dataset."""
    with DatasetFile(dataset_dir) as f:
        return DatasetInfo(f.path.parent, f.n_frames, f.height, f.width, f.frame_field("lighting").astype(np.uint8),
                           f.frame_field("object").astype(np.int32), f.frame_field("episode").astype(np.int32),
                           f.objects, f.sources, f.channels)


def split_indices(dataset_dir, split: str = "image_wise", fold: int = 0):
    """(train, test) sorted frame indices of fold ``fold`` of ``split`` from DIR/splits.json.

    Training is every frame outside the test fold and outside the fold's ``guard`` (image_wise_blocked).
    split "all": no training frames, every frame a test frame (fold 0 only).
    """
    if split not in EVAL_SPLITS:
        raise ValueError(f"split must be one of {EVAL_SPLITS}, got {split!r}")
    n = read_info(dataset_dir).n_frames
    if split == "all":
        if fold != 0:
            raise ValueError(f"split 'all' has one fold (0), got fold {fold}")
        return np.zeros(0, np.int64), np.arange(n, dtype=np.int64)
    stored = read_splits(dataset_dir)
    if split not in stored:
        raise ValueError(f"{dataset_dir}/splits.json has no {split} split (it was built before that split "
                         "existed); rebuild the dataset with `python -m evgrasp.dataset build`")
    folds = stored[split]["folds"]
    if not 0 <= fold < len(folds):
        raise ValueError(f"fold {fold} out of range: {split} has {len(folds)} folds")
    test = np.unique(np.asarray(folds[fold], dtype=np.int64))
    mask = np.ones(n, bool)
    mask[test] = False
    mask[np.asarray(stored[split].get("guard", [[]] * len(folds))[fold], dtype=np.int64)] = False
    return np.flatnonzero(mask), test


def training_frames(dataset_dir, split: str = "image_wise", fold: int = 0, max_objects: int = 0) -> np.ndarray:
    """The frames a run learns from: the training frames of ``split``'s fold (``split_indices``; "all": every
    frame), of the dataset's first ``max_objects`` objects only (its object order, e.g. gen_000000, gen_000001, ...
    for generated objects; 0: every object).  Sorted."""
    train, test = split_indices(dataset_dir, split, fold)
    idx = test if split == "all" else train
    if max_objects < 0:
        raise ValueError(f"max_objects must be >= 0 (0: every object), got {max_objects}")
    if max_objects:
        idx = idx[read_info(dataset_dir).object_id[idx] < max_objects]
    return idx


def read_positives(dataset_dir, indices, source: str = "tracked", max_multi: int | None = None) -> list:
    """List of (G_i, 4, 2) float64 good-grasp corners (pixels) for the frames ``indices``; max_multi: at most
    that many good multi-grasps per frame (``evgrasp.dataset.format.positive_corners``; None: all)."""
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    with DatasetFile(dataset_dir) as f:
        return f.positives(source, indices, max_multi)


def labelled_sources(dataset_dir) -> tuple:
    """The annotation sources of a dataset with at least one labelled good grasp (a dataset of object-only
    episodes, the detector preset's, has tracked arrays without a label in them)."""
    def labelled(f, s):  # a finite good grasp, or a good multi-grasp with finite corners (positive_corners)
        return bool(np.isfinite(f.grasps(s, "good")).all(axis=(1, 2)).any()
                    or (f.grasps(s, "multi_good") & np.isfinite(f.grasps(s, "multi")).all(axis=(2, 3))).any())

    with DatasetFile(dataset_dir) as f:
        return tuple(s for s in f.sources if labelled(f, s))


def complete_mask(dataset_dir, indices, source: str = "tracked") -> np.ndarray:
    """(K,) bool: frames ``indices`` whose ``source`` labels hold all of their object's good grasps.

    An object's grasp count is the most good grasps any of its frames holds; a tracked frame holds fewer
    where the tracker lost an LED, and training on it would teach that the missing grasps are "no grasp".
    """
    info = read_info(dataset_dir)
    n = np.array([len(c) for c in read_positives(dataset_dir, np.arange(info.n_frames), source)])
    full = np.zeros(int(info.object_id.max()) + 1 if info.n_frames else 0, np.int64)
    np.maximum.at(full, info.object_id, n)
    idx = np.asarray(indices, dtype=np.int64)
    return (n[idx] == full[info.object_id[idx]]) & (n[idx] > 0)


def read_frames(dataset_dir, indices) -> np.ndarray:
    """(K, H, W, C) uint8 merged frames for ``indices`` (any order)."""
    with DatasetFile(dataset_dir) as f:
        return f.frames(indices)


def memory_available_bytes() -> int:
    """The memory the system can give without swapping (/proc/meminfo's MemAvailable; free pages elsewhere)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


class FileFrames:
    """The frames ``indices`` of a dataset, read from its file one at a time when indexed (one compressed chunk
    each, about 1 ms): a training set larger than memory.  Indexes like the (K, H, W, C) array of
    :func:`read_frames`, with the same values."""

    def __init__(self, dataset_dir, indices):
        self._file = DatasetFile(dataset_dir)
        self.indices = np.asarray(indices, dtype=np.int64)
        self.shape = (len(self.indices),) + self._file.frame_shape

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, i) -> np.ndarray:
        return self._file.frame(int(self.indices[i]))


FRAMES = ("auto", "memory", "file")  # where GraspFrames keeps its frames


def augment(frame: np.ndarray, corners: np.ndarray, rng: np.random.Generator, max_rot_deg: float = 180.0,
            max_shift: float = 0.1, flip: bool = True, max_scale: float = 0.0):
    """Random flips, rotation about the centre, zoom and shift; the grasps move with the image.

    max_scale: zoom by a factor drawn log-uniformly in [1 / (1 + max_scale), 1 + max_scale] (0 = off: objects
    and grasps keep their pixel size, and the random stream is the same as without it).

    frame (H, W, C) uint8, corners (G, 4, 2) pixels -> (frame', corners') with grasps whose centre left
    the image dropped.  Pure: inputs are not modified.
    """
    h, w = frame.shape[:2]
    a = np.eye(3)
    if flip and rng.random() < 0.5:
        a = np.array([[-1, 0, w - 1], [0, 1, 0], [0, 0, 1.0]]) @ a
    if flip and rng.random() < 0.5:
        a = np.array([[1, 0, 0], [0, -1, h - 1], [0, 0, 1.0]]) @ a
    ang = rng.uniform(-max_rot_deg, max_rot_deg)
    zoom = float(np.exp(rng.uniform(-1, 1) * np.log1p(max_scale))) if max_scale > 0 else 1.0
    r = np.vstack([cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), ang, zoom), [0, 0, 1]])
    t = np.array([[1, 0, rng.uniform(-max_shift, max_shift) * w], [0, 1, rng.uniform(-max_shift, max_shift) * h],
                  [0, 0, 1.0]])
    a = t @ r @ a
    out = cv2.warpAffine(frame, a[:2], (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
    c = np.asarray(corners, np.float64).reshape(-1, 4, 2)
    c2 = c @ a[:2, :2].T + a[:2, 2]
    ctr = c2.mean(axis=1)
    keep = (ctr[:, 0] >= 0) & (ctr[:, 0] <= w - 1) & (ctr[:, 1] >= 0) & (ctr[:, 1] <= h - 1)
    return out, c2[keep]


def frame_to_tensor(frames: np.ndarray, input_hw) -> torch.Tensor:
    """(H, W, C) or (B, H, W, C) uint8 -> (B, C, h, w) float32 in about [-2, 2] at the network input size."""
    x = np.asarray(frames)
    if x.ndim == 3:
        x = x[None]
    t = torch.from_numpy(np.ascontiguousarray(x)).permute(0, 3, 1, 2).float().div_(255.0)
    if tuple(t.shape[-2:]) != tuple(input_hw):
        t = torch.nn.functional.interpolate(t, size=tuple(input_hw), mode="bilinear", align_corners=False)
    return t.sub_(0.5).div_(0.25)


class GraspFrames(torch.utils.data.Dataset):
    """Frames + good grasps of a dataset folder.

    item -> (image (C, h, w) float32, boxes (G, 4) float32 normalised point form, labels (G,) int64),
    after the ground-truth preprocessing of Section V-A.  ``rng``: a numpy Generator turns augmentation on.
    frames: "memory" reads every frame at once (:func:`read_frames`), "file" reads each when asked
    (:class:`FileFrames`), "auto" holds them in memory when they take at most half the available memory.  The
    items are the same either way.  max_multi: the positives are each frame's first that many good multi-grasps
    and its marked grasp (:func:`read_positives`; None: every good grasp).
    """

    def __init__(self, dataset_dir, indices, input_hw, num_bins: int = 19, source: str = "tracked",
                 rng: np.random.Generator | None = None, max_rot_deg: float = 180.0, max_scale: float = 0.0,
                 frames: str = "auto", max_multi: int | None = None):
        if frames not in FRAMES:
            raise ValueError(f"frames must be one of {FRAMES}, got {frames!r}")
        self.indices = np.asarray(indices, dtype=np.int64)
        if frames == "auto":
            with DatasetFile(dataset_dir) as f:
                nbytes = len(self.indices) * int(np.prod(f.frame_shape))
            frames = "memory" if nbytes <= memory_available_bytes() // 2 else "file"
        self.frames = read_frames(dataset_dir, self.indices) if frames == "memory" else \
            FileFrames(dataset_dir, self.indices)
        self.corners = read_positives(dataset_dir, self.indices, source, max_multi)
        self.input_hw, self.num_bins, self.rng = tuple(input_hw), num_bins, rng
        self.max_rot_deg, self.max_scale = max_rot_deg, max_scale

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, i):
        frame, corners = self.frames[i], self.corners[i]
        if self.rng is not None:
            frame, corners = augment(frame, corners, self.rng, self.max_rot_deg, max_scale=self.max_scale)
        h, w = frame.shape[:2]
        boxes, labels = grasps_to_targets(corners_to_grasp(corners).reshape(-1, 5), w, h, self.num_bins)
        return frame_to_tensor(frame, self.input_hw)[0], torch.from_numpy(boxes), torch.from_numpy(labels)


def collate(batch):
    """-> (images (B, C, h, w), [boxes_i], [labels_i])."""
    return torch.stack([b[0] for b in batch]), [b[1] for b in batch], [b[2] for b in batch]
