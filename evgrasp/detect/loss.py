"""MultiBox loss of Section V-D: L = (L_c + alpha L_r) / N, eq. (14)."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["MultiBoxLoss"]


class MultiBoxLoss(nn.Module):
    """Softmax angle-class loss over positives and hard negatives (eq. 13) + Smooth-L1 offsets (eq. 12).

    neg_pos_ratio: hard-mined negatives per positive, per image (SSD: 3).
    alpha: weight of the regression term in eq. (14).
    Images without positives contribute no negatives (as in SSD); N = total positives, at least 1.
    """

    def __init__(self, num_classes: int = 20, neg_pos_ratio: float = 3.0, alpha: float = 1.0):
        super().__init__()
        if num_classes < 2:
            raise ValueError(f"num_classes must be >= 2 (C angle bins + 'no grasp'), got {num_classes}")
        if neg_pos_ratio < 0 or alpha < 0:
            raise ValueError(f"neg_pos_ratio and alpha must be >= 0, got {neg_pos_ratio}, {alpha}")
        self.num_classes = int(num_classes)
        self.neg_pos_ratio = float(neg_pos_ratio)
        self.alpha = float(alpha)

    def forward(self, loc_p: torch.Tensor, conf_p: torch.Tensor, loc_t: torch.Tensor, conf_t: torch.Tensor):
        """loc_p (B, P, 4), conf_p (B, P, C+1) logits, loc_t (B, P, 4) encoded targets, conf_t (B, P) int64.

        Returns (loss, L_c / N, L_r / N) as scalar tensors.
        """
        if conf_p.shape[-1] != self.num_classes:
            raise ValueError(f"conf has {conf_p.shape[-1]} classes, the loss was built for {self.num_classes}")
        pos = conf_t > 0  # (B, P)
        n_pos = pos.sum(dim=1, keepdim=True)  # (B, 1)
        n = n_pos.sum().clamp(min=1).to(loc_p.dtype)

        l_r = F.smooth_l1_loss(loc_p[pos], loc_t[pos], reduction="sum")  # eq. (12)

        ce = F.cross_entropy(conf_p.reshape(-1, self.num_classes), conf_t.reshape(-1),
                             reduction="none").reshape(conf_t.shape)  # -log c_hat of the true label
        with torch.no_grad():
            # Hard negative mining: rank negatives by their "no grasp" loss -log c_hat^0.
            mine = ce.clone()
            mine[pos] = -1.0
            rank = mine.argsort(dim=1, descending=True).argsort(dim=1)
            n_neg = torch.clamp((self.neg_pos_ratio * n_pos).long(), max=pos.shape[1] - 1)
            n_neg = torch.minimum(n_neg, (~pos).sum(dim=1, keepdim=True))
            neg = (rank < n_neg) & ~pos
        l_c = ce[pos | neg].sum()  # eq. (13)
        return (l_c + self.alpha * l_r) / n, l_c / n, l_r / n
