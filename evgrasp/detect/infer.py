"""Inference: checkpoint -> GraspDetector.predict(frame) -> grasps sorted by score (Section V-A, V-C).

A detection is a default box decoded to (cx, cy, w, h) and rotated by its angle class's bin-centre
angle: the grasp (cx, cy, w, h, theta) and its corners in LED order (evgrasp.markers).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from evgrasp.markers import grasp_to_corners

from .box_utils import decode, label_to_angle, nms, point_form
from .data import frame_to_tensor
from .model import DetectorConfig, GraspSSD, build_detector, load_torch_file

__all__ = ["SCORES", "Detections", "GraspDetector", "load_checkpoint", "trained_bf16", "postprocess",
           "fuse_batchnorm"]


@dataclass(frozen=True)
class Detections:
    """Grasps of one frame, best first. grasps (K, 5) [cx, cy, w, h, theta_deg] pixels; corners (K, 4, 2);
    scores (K,) confidence (see ``postprocess``); labels (K,) angle class 1..C."""
    grasps: np.ndarray
    corners: np.ndarray
    scores: np.ndarray
    labels: np.ndarray

    def __len__(self):
        return len(self.scores)

    def top(self, k: int = 1) -> "Detections":
        return Detections(self.grasps[:k], self.corners[:k], self.scores[:k], self.labels[:k])


SCORES = ("grasp", "class")


def postprocess(loc: torch.Tensor, conf: torch.Tensor, priors: torch.Tensor, config: DetectorConfig,
                width_px: int, height_px: int, score_threshold: float = 0.05, nms_iou: float = 0.45,
                max_detections: int = 50, top_k: int = 200, score: str = "grasp") -> Detections:
    """One image's head outputs loc (P, 4), conf (P, C+1) logits -> Detections in pixels of a
    width_px x height_px frame.  Per-class NMS on the axis-aligned boxes (SSD), then sorted by score.

    Each default box gives one grasp: its box, and the angle of its most probable class (Section V-C).
    score "grasp": 1 - p(no grasp), the probability that the box holds a grasp at any angle; "class":
    the probability of that one angle class (plain SSD).  The angle classes of one grasp are not rival
    objects: a round object's box spreads its probability over many angles and loses to a confident
    box elsewhere under "class" ranking, so top-1 is ranked by "grasp" unless asked otherwise.
    """
    if score not in SCORES:
        raise ValueError(f"score must be one of {SCORES}, got {score!r}")
    boxes = decode(loc, priors, config.variances)  # (P, 4) normalised center form
    p = torch.softmax(conf, dim=-1)
    cls_p, cls = p[:, 1:].max(dim=1)
    scores = 1.0 - p[:, 0] if score == "grasp" else cls_p
    keep = scores > score_threshold
    if keep.sum() == 0:  # always return at least the best default box
        keep = scores == scores.max()
    boxes, scores, cls = boxes[keep], scores[keep], cls[keep] + 1
    order = scores.argsort(descending=True)[:top_k]
    boxes, scores, cls = boxes[order], scores[order], cls[order]
    pf = point_form(boxes)
    # Offset each class far apart so one NMS call works per class.
    kept = nms(pf + cls[:, None].to(pf.dtype) * 4.0, scores, nms_iou, top_k)[:max_detections]
    b = boxes[kept].double().numpy() * np.array([width_px, height_px, width_px, height_px])
    lab = cls[kept].numpy()
    theta = label_to_angle(lab, config.num_angle_bins)
    grasps = np.concatenate([b, theta[:, None]], axis=1).reshape(-1, 5)
    return Detections(grasps, grasp_to_corners(grasps).reshape(-1, 4, 2), scores[kept].double().numpy(), lab)


def fuse_batchnorm(net: GraspSSD) -> GraspSSD:
    """A copy of ``net`` (eval mode) with each BatchNorm folded into the convolution before it in the same
    Sequential or ModuleList, whatever the backbone (same outputs)."""
    import copy

    net = copy.deepcopy(net).eval()

    def fold(seq):
        for i in range(1, len(seq)):
            conv, bn = seq[i - 1], seq[i]
            if isinstance(bn, torch.nn.BatchNorm2d) and isinstance(conv, torch.nn.Conv2d):
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                with torch.no_grad():
                    conv.weight.mul_(scale[:, None, None, None])
                    conv.bias.copy_((conv.bias - bn.running_mean) * scale + bn.bias)
                seq[i] = torch.nn.Identity()

    for seq in [m for m in net.modules() if isinstance(m, (torch.nn.Sequential, torch.nn.ModuleList))]:
        fold(seq)
    return net


def load_checkpoint(path, map_location="cpu"):
    """(network in eval mode, checkpoint dict). ``path``: a checkpoint file or a run folder (its last.pt)."""
    p = Path(path)
    if p.is_dir():
        for name in ("last.pt",):
            if (p / name).exists():
                p = p / name
                break
        else:
            raise ValueError(f"no last.pt in {path}; pass a run folder written by evgrasp.detect.train")
    ckpt = load_torch_file(p, "a detector checkpoint written by evgrasp.detect.train", weights_only=False,
                           map_location=map_location)
    if not isinstance(ckpt, dict) or "model" not in ckpt or "config" not in ckpt:
        raise ValueError(f"{p} is not a detector checkpoint (needs 'model' and 'config')")
    net = build_detector(DetectorConfig.from_dict(ckpt["config"]))
    net.load_state_dict(ckpt["model"])
    return net.eval(), ckpt


def trained_bf16(ckpt: dict) -> bool:
    """Whether the checkpoint's network was trained under bfloat16 autocast (then it runs that way too)."""
    return bool(ckpt.get("train", {}).get("bf16", False))


class GraspDetector:
    """Thin wrapper: a trained GraspSSD + post-processing.

    GraspDetector.from_checkpoint(path).predict(merged (H, W, 3) uint8) -> Detections, best first;
    predict(events, t0_us=..., t1_us=...) encodes the window with evgrasp.encode.merged first.
    bf16: run the network under bfloat16 autocast (about 2x faster on CPUs with AMX or AVX512-BF16);
    from_checkpoint takes the precision the network was trained with.
    """

    def __init__(self, net: GraspSSD, score_threshold: float = 0.05, nms_iou: float = 0.45,
                 max_detections: int = 50, score: str = "grasp", bf16: bool = False):
        if score not in SCORES:
            raise ValueError(f"score must be one of {SCORES}, got {score!r}")
        # channels_last: oneDNN's fast convolution layout on the CPU (network alone: 14.8 -> 10.2 ms, fp32, 1 thread)
        net = fuse_batchnorm(net) if net.config.batch_norm else net.eval()
        self.net = net.to(memory_format=torch.channels_last)
        self.config = net.config
        self.score_threshold, self.nms_iou, self.max_detections = score_threshold, nms_iou, max_detections
        self.score, self.bf16 = score, bool(bf16)

    @classmethod
    def from_checkpoint(cls, path, **kw) -> "GraspDetector":
        net, ckpt = load_checkpoint(path)
        kw.setdefault("bf16", trained_bf16(ckpt))
        return cls(net, **kw)

    def _as_frame(self, frame, t0_us, t1_us, width, height) -> np.ndarray:
        a = np.asarray(frame)
        if a.dtype.names is not None:  # an event array
            if t0_us is None or t1_us is None:
                raise ValueError("predict(events, ...) needs the window t0_us and t1_us in microseconds")
            from evgrasp import encode  # the encoding stage; imported only when events are given
            if self.config.in_channels != len(encode.MERGED):
                raise ValueError(f"this network reads {self.config.in_channels}-channel frames, not the "
                                 f"{len(encode.MERGED)} of encode.merged's default; encode the frame with "
                                 "encode.merged(..., channels=...) and pass it")
            return encode.merged(a, t0_us, t1_us, width, height)
        c = self.config.in_channels
        if a.ndim != 3 or a.shape[2] != c:
            raise ValueError(f"a merged frame must be (H, W, {c}) uint8 (the network's in_channels), got shape {a.shape}")
        return a

    @torch.inference_mode()
    def predict_batch(self, frames: np.ndarray) -> list:
        """(B, H, W, in_channels) uint8 merged frames -> list of Detections."""
        frames = np.asarray(frames)
        h, w = frames.shape[1:3]
        x = frame_to_tensor(frames, self.config.input_hw).contiguous(memory_format=torch.channels_last)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            loc, conf = self.net(x)
        loc, conf = loc.float(), conf.float()
        return [postprocess(loc[i], conf[i], self.net.priors, self.config, w, h, self.score_threshold,
                            self.nms_iou, self.max_detections, score=self.score) for i in range(len(frames))]

    def predict(self, frame, t0_us: int | None = None, t1_us: int | None = None, width: int = 240,
                height: int = 180) -> Detections:
        """One merged frame (H, W, in_channels) uint8, or an event array with its window -> Detections, best first."""
        return self.predict_batch(self._as_frame(frame, t0_us, t1_us, width, height)[None])[0]


def main(argv=None):
    """python -m evgrasp.detect.infer CHECKPOINT [--dataset DIR] [--threads 1] [-n 200]: time predict()."""
    import argparse
    import time

    ap = argparse.ArgumentParser(description="Time GraspDetector.predict per frame (network + decoding + NMS).")
    ap.add_argument("checkpoint", help="checkpoint or run folder")
    ap.add_argument("--dataset", help="dataset folder to take frames from (default: random sparse frames)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("-n", type=int, default=200)
    a = ap.parse_args(argv)
    if a.threads < 1 or a.n < 1:
        raise ValueError(f"--threads and -n must be at least 1, got {a.threads}, {a.n}")
    if not Path(a.checkpoint).exists():
        raise FileNotFoundError(f"no checkpoint or run folder at {a.checkpoint}")
    torch.set_num_threads(a.threads)
    det = GraspDetector.from_checkpoint(a.checkpoint)
    if a.dataset:
        from .data import read_frames, read_info
        n = read_info(a.dataset).n_frames
        frames = read_frames(a.dataset, np.arange(min(n, 64)))
    else:
        rng = np.random.default_rng(0)
        frames = (rng.random((16, 180, 240, 3)) < 0.05).astype(np.uint8) * 200
    for f in frames[:5]:
        det.predict(f)
    ts, cs = [], []
    for i in range(a.n):
        t, c = time.perf_counter(), time.process_time()
        det.predict(frames[i % len(frames)])
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    ts, cs = np.array(ts) * 1e3, np.array(cs) * 1e3
    import os
    print(f"{Path(a.checkpoint)}: input {det.config.input_hw}, width x{det.config.width_mult}, "
          f"{'bf16' if det.bf16 else 'fp32'}, {a.threads} thread(s): "
          f"wall mean {ts.mean():.1f} ms, median {np.median(ts):.1f} ms, p90 {np.percentile(ts, 90):.1f} ms; "
          f"CPU time mean {cs.mean():.1f} ms, median {np.median(cs):.1f} ms per frame "
          f"(load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    from evgrasp.cli import run_cli

    raise SystemExit(run_cli(main))
