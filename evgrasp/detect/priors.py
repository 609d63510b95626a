"""Default boxes tiled over the six feature maps (Section V-B, after SSD).

Normalised image coordinates: x / width and y / height of the network input, so the same default
boxes serve any input size with the same feature-map grid.
"""
from __future__ import annotations

import itertools
import math

import torch

__all__ = ["default_boxes", "boxes_per_cell"]


def boxes_per_cell(aspect_ratios) -> tuple:
    """Number of default boxes per cell for each map: 2 squares + 2 per extra aspect ratio."""
    return tuple(2 + 2 * len(ars) for ars in aspect_ratios)


def default_boxes(feature_hw, scales, aspect_ratios, clip: bool = True) -> torch.Tensor:
    """(P, 4) default boxes [cx, cy, w, h], normalised.

    feature_hw: ((h_k, w_k), ...) per map; scales: len(maps) + 1 increasing values s_1..s_{m+1};
    aspect_ratios: per map, the ratios a > 1 (each also used as 1/a).  Per cell, in the order the
    heads emit them: square s_k, square sqrt(s_k s_{k+1}), then (s_k sqrt(a), s_k / sqrt(a)) and its
    transpose for each a.  Cells are visited row by row.
    """
    if len(scales) != len(feature_hw) + 1 or len(aspect_ratios) != len(feature_hw):
        raise ValueError("need one aspect-ratio list per feature map and len(maps) + 1 scales")
    out = []
    for k, (fh, fw) in enumerate(feature_hw):
        s, s_next = scales[k], math.sqrt(scales[k] * scales[k + 1])
        shapes = [(s, s), (s_next, s_next)]
        for a in aspect_ratios[k]:
            r = math.sqrt(a)
            shapes += [(s * r, s / r), (s / r, s * r)]
        for i, j in itertools.product(range(fh), range(fw)):
            cx, cy = (j + 0.5) / fw, (i + 0.5) / fh
            out += [(cx, cy, w, h) for w, h in shapes]
    boxes = torch.tensor(out, dtype=torch.float32)
    if clip:
        boxes.clamp_(max=1.0, min=0.0)
    return boxes
