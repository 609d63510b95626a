"""Pure tensor functions on boxes, default boxes and grasp angles (Section V-A, V-C).

Box forms: *center* (..., 4) [cx, cy, w, h]; *point* (..., 4) [xmin, ymin, xmax, ymax].
Default boxes and targets are in normalised image coordinates (x / width, y / height).
Angle labels follow Section V-C: label 0 = "no grasp", labels 1..C the C equal bins of [0, 180) degrees.
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = [
    "point_form", "center_form", "intersect", "jaccard", "encode", "decode", "match",
    "angle_to_label", "label_to_angle", "grasps_to_targets", "nms",
]


def point_form(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) center form -> (..., 4) point form."""
    return torch.cat([boxes[..., :2] - boxes[..., 2:] / 2, boxes[..., :2] + boxes[..., 2:] / 2], dim=-1)


def center_form(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) point form -> (..., 4) center form."""
    return torch.cat([(boxes[..., :2] + boxes[..., 2:]) / 2, boxes[..., 2:] - boxes[..., :2]], dim=-1)


def intersect(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(A, 4), (B, 4) point form -> (A, B) intersection areas."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = (rb - lt).clamp(min=0)
    return wh[..., 0] * wh[..., 1]


def jaccard(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(A, 4), (B, 4) point form -> (A, B) intersection over union of axis-aligned boxes."""
    inter = intersect(a, b)
    area_a = ((a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]))[:, None]
    area_b = ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]))[None, :]
    return inter / (area_a + area_b - inter).clamp(min=1e-12)


def encode(matched: torch.Tensor, priors: torch.Tensor, variances=(0.1, 0.2)) -> torch.Tensor:
    """SSD offsets g^m of eq. (12): (P, 4) matched boxes (center form), (P, 4) priors (center form) -> (P, 4).

    g^cx = (cx - d^cx) / (v0 d^w), g^w = log(w / d^w) / v1 (and likewise for y, h).
    """
    g_c = (matched[..., :2] - priors[..., :2]) / (variances[0] * priors[..., 2:])
    g_wh = torch.log(matched[..., 2:].clamp(min=1e-12) / priors[..., 2:]) / variances[1]
    return torch.cat([g_c, g_wh], dim=-1)


def decode(loc: torch.Tensor, priors: torch.Tensor, variances=(0.1, 0.2)) -> torch.Tensor:
    """Inverse of :func:`encode`: (..., P, 4) offsets, (P, 4) priors -> (..., P, 4) boxes in center form."""
    c = priors[..., :2] + loc[..., :2] * variances[0] * priors[..., 2:]
    wh = priors[..., 2:] * torch.exp(loc[..., 2:] * variances[1])
    return torch.cat([c, wh], dim=-1)


def match(truths: torch.Tensor, labels: torch.Tensor, priors: torch.Tensor, threshold: float = 0.5,
          variances=(0.1, 0.2)):
    """Assign ground truth to default boxes (SSD matching).

    truths: (G, 4) point form; labels: (G,) int64 in 1..C; priors: (P, 4) center form.
    Each default box takes the ground truth it overlaps most if that Jaccard >= threshold, and every
    ground truth keeps its best default box.  Returns (loc_t (P, 4) encoded offsets, conf_t (P,) int64,
    0 = "no grasp").
    """
    P = priors.shape[0]
    if truths.shape[0] == 0:
        return torch.zeros(P, 4, dtype=priors.dtype), torch.zeros(P, dtype=torch.int64)
    overlaps = jaccard(truths, point_form(priors))  # (G, P)
    best_prior = overlaps.argmax(dim=1)  # (G,)
    best_truth_overlap, best_truth = overlaps.max(dim=0)  # (P,)
    best_truth_overlap = best_truth_overlap.clone()
    best_truth = best_truth.clone()
    # Later ground truths win ties on a shared best prior, as in SSD.
    for g in range(truths.shape[0]):
        best_truth[best_prior[g]] = g
    best_truth_overlap[best_prior] = 2.0
    conf = labels[best_truth].clone()
    conf[best_truth_overlap < threshold] = 0
    loc = encode(center_form(truths[best_truth]), priors, variances)
    return loc, conf


def angle_to_label(theta_deg, num_bins: int = 19):
    """Angle in degrees (any value, taken mod 180) -> class label in 1..C (Section V-C).

    Bin l covers [(l-1) 180/C, l 180/C).  Works on numpy arrays and torch tensors.
    """
    width = 180.0 / num_bins
    if isinstance(theta_deg, torch.Tensor):
        t = torch.remainder(theta_deg.double(), 180.0)
        return (torch.floor(t / width).long().clamp(0, num_bins - 1) + 1)
    t = np.mod(np.asarray(theta_deg, dtype=np.float64), 180.0)
    return np.clip(np.floor(t / width).astype(np.int64), 0, num_bins - 1) + 1


def label_to_angle(label, num_bins: int = 19):
    """Class label 1..C -> the bin-centre angle in degrees, (l - 0.5) 180/C."""
    width = 180.0 / num_bins
    if isinstance(label, torch.Tensor):
        return (label.double() - 0.5) * width
    return (np.asarray(label, dtype=np.float64) - 0.5) * width


def grasps_to_targets(grasps: np.ndarray, width_px: int, height_px: int, num_bins: int = 19):
    """Ground-truth preprocessing of Section V-A.

    grasps: (G, 5) [cx, cy, w, h, theta_deg] in pixels -> (boxes (G, 4) float32 point form, normalised,
    labels (G,) int64): the rotated rectangle reset to an axis-aligned box of the same w (horizontal) and
    h (vertical) at the same centre, and its angle class.  Rows with NaN are dropped.
    """
    g = np.asarray(grasps, dtype=np.float64).reshape(-1, 5)
    g = g[np.all(np.isfinite(g), axis=1)]
    scale = np.array([width_px, height_px, width_px, height_px], dtype=np.float64)
    c = g[:, :4] / scale
    boxes = np.concatenate([c[:, :2] - c[:, 2:] / 2, c[:, :2] + c[:, 2:] / 2], axis=1)
    return boxes.astype(np.float32), angle_to_label(g[:, 4], num_bins).astype(np.int64)


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float = 0.45, top_k: int = 200) -> torch.Tensor:
    """Greedy non-maximum suppression. boxes (K, 4) point form, scores (K,) -> kept indices, best first.
    One (K, K) overlap matrix, then the greedy pass over its rows (no tensor op per kept box)."""
    order = scores.argsort(descending=True)[:top_k]
    over = (jaccard(boxes[order], boxes[order]) > iou_threshold).numpy()
    gone = np.zeros(len(order), dtype=bool)
    keep = []
    for i in range(len(order)):
        if not gone[i]:
            keep.append(i)
            gone |= over[i]
    return order[torch.as_tensor(keep, dtype=torch.int64)]
