"""The dataset's seeded k-fold splits (Section VI-B), and the stricter ones that measure generalisation.

- ``image_wise``: the paper's split, frames shuffled into k folds.  The arm repeats its motion, so a test
  frame's twin one motion period later (same pose, same labels) is in training with probability (k-1)/k:
  it measures recall of seen poses more than generalisation.  Kept so that earlier runs stay reproducible.
- ``image_wise_blocked``: the motion period is cut into k contiguous phase blocks (their start turned by a
  seeded offset); fold i tests the frames whose phase window lies inside block i, in every period of every
  episode, and trains on the frames whose window stays at least ``guard_us`` of phase away from it.  Frames
  in neither (windows near the block's edges) are listed in the fold's ``guard``.
- ``object_wise``: objects dealt into folds, all frames of an object on one side.
- ``family_wise``: object families (:func:`object_family`) dealt into folds.
Fold i is the test set of split i; its training set is the rest (less the fold's ``guard`` where given).
"""
from __future__ import annotations

import re

import numpy as np

from .format import read_splits

__all__ = ["make_splits", "load_splits", "object_family", "phase_us", "STORED_SPLITS", "GUARD_US"]

STORED_SPLITS = ("image_wise", "image_wise_blocked", "object_wise", "family_wise")
GUARD_US = 20_000  # phase gap between any test and training window of image_wise_blocked: one 20 ms frame

# The twin's object families (sim.envs.objects.FAMILIES); their objects are named f"{family}_{i:02d}".
_FAMILY_NAME = re.compile(r"^(?P<family>[a-z][a-z_]*)_\d{2}$")  # glue_gun_03 -> glue_gun


def object_family(name: str, families=None) -> str:
    """The family of an object: ``box_03`` -> ``box``; a name outside the twin's families (a user mesh) is its
    own family.  families: the known family names (default ``sim.envs.objects.FAMILIES``)."""
    if families is None:
        from sim.envs.objects import FAMILIES as families
    m = _FAMILY_NAME.match(str(name))
    return m["family"] if m and m["family"] in families else str(name)


def phase_us(t_us, period_us) -> np.ndarray:
    """Nominal motion phase (µs in [0, period)) of episode times: the first period starts at t = 0
    (sim.envs.motion.period_starts_us); with period jitter the true phase drifts by a few ms at most."""
    return np.mod(np.asarray(t_us, np.int64), np.asarray(period_us, np.int64))


def _deal(labels: np.ndarray, k: int, rng, names=None) -> tuple[list, list]:
    """Unique labels shuffled and dealt into min(k, #labels) folds -> (frame folds, label folds); names: the
    name of each integer label, for the label folds (None: the labels as strings)."""
    uniq = np.unique(labels)
    k_eff = max(1, min(k, len(uniq)))
    perm = rng.permutation(len(uniq))
    groups = np.array_split(uniq[perm], k_eff) if len(uniq) else [np.array([])]
    return ([sorted(int(i) for i in np.flatnonzero(np.isin(labels, g))) for g in groups],
            [sorted(str(o) if names is None else str(names[int(o)]) for o in g) for g in groups])


def _circ_gap(a0, a1, b0, b1, period):
    """Phase gap (µs, >= 0, 0 when they overlap) between circular intervals [a0, a1] and [b0, b1] of ``period``;
    every length below the period."""
    # distance from the end of one to the start of the other, both ways round
    la, lb = np.mod(a1 - a0, period), np.mod(b1 - b0, period)
    d = np.mod(b0 - a0, period)  # start of b seen from the start of a
    overlap = (d <= la) | (d + lb >= period)
    gap = np.minimum(d - la, period - (d + lb))
    return np.where(overlap, 0, gap)


def _blocked(t0_us, t1_us, period_us, k: int, guard_us: int, rng) -> dict:
    """The image_wise_blocked split: see the module docstring."""
    n = len(t0_us)
    offset = float(rng.uniform(0.0, 1.0 / k))  # the block grid's turn, as a fraction of the period
    edges = (offset + np.arange(k + 1) / k)  # block i: [edges[i], edges[i+1]) of the period (mod 1)
    P = np.asarray(period_us, np.int64)
    a0 = phase_us(t0_us, P)
    a1 = a0 + (np.asarray(t1_us, np.int64) - np.asarray(t0_us, np.int64))
    folds, guard = [], []
    for i in range(k):
        b0 = np.mod(np.round(edges[i] * P), P).astype(np.int64)
        b1 = b0 + np.round(P / k).astype(np.int64)
        # inside: the window [a0, a1] within [b0, b1] (mod P)
        inside = (np.mod(a0 - b0, P) + (a1 - a0)) <= (b1 - b0)
        test = np.flatnonzero(inside)
        far = _circ_gap(a0, a1, b0, b1, P) >= guard_us
        folds.append([int(j) for j in test])
        guard.append([int(j) for j in np.flatnonzero(~inside & ~far)])
    return {"k": int(k), "folds": folds, "guard": guard, "guard_us": int(guard_us),
            "block_phase": [[float(np.mod(edges[i], 1.0)), float(np.mod(edges[i + 1], 1.0))] for i in range(k)]} \
        if n else {"k": int(k), "folds": [[] for _ in range(k)], "guard": [[] for _ in range(k)],
                   "guard_us": int(guard_us), "block_phase": []}


def make_splits(objects, k: int = 5, seed: int = 0, *, t0_us=None, t1_us=None, period_us=None, families=None,
                guard_us: int = GUARD_US, object_names=None) -> dict:
    """Seeded k-fold splits (Section VI-B).  objects: (N,) object name (or index) of each frame; object_names:
    with indices, the name of each, which object_wise's "objects" then lists (the folds depend on the indices).

    image_wise: frames shuffled, k folds.  object_wise: objects shuffled and dealt into min(k, #objects) folds,
    so all frames of an object are on one side.  With the frames' windows t0_us, t1_us (N,) and their episode's
    motion period period_us (N,) also image_wise_blocked; with families (N,) (:func:`object_family` of each
    frame's object) also family_wise.  See the module docstring.
    """
    objects = np.asarray(objects)
    n = len(objects)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(n)
    img = [sorted(int(i) for i in f) for f in np.array_split(perm, k)] if n else [[] for _ in range(k)]
    objw, objnames = _deal(objects, k, rng, object_names)
    out = {"seed": int(seed),
           "image_wise": {"k": int(k), "folds": img},
           "object_wise": {"k": len(objw), "folds": objw, "objects": objnames}}
    # drawn after the paper's two splits, which stay as they were
    if t0_us is not None:
        if period_us is None or t1_us is None:
            raise ValueError("image_wise_blocked needs t0_us, t1_us and period_us of every frame")
        P = np.broadcast_to(np.asarray(period_us, np.int64), (n,))
        if n and np.any(P <= 0):
            raise ValueError("every frame needs its episode's motion period (period_us > 0) for image_wise_blocked")
        out["image_wise_blocked"] = _blocked(np.asarray(t0_us), np.asarray(t1_us), P, int(k), int(guard_us), rng)
    if families is not None:
        fams = np.asarray(families).astype(str)
        if len(fams) != n:
            raise ValueError(f"families must name one family per frame, got {len(fams)} for {n} frames")
        famw, famnames = _deal(fams, k, rng)
        out["family_wise"] = {"k": len(famw), "folds": famw, "families": famnames}
    return out


def load_splits(directory) -> dict:
    """``DIR/splits.json`` (:func:`evgrasp.dataset.format.read_splits`)."""
    return read_splits(directory)
