"""Training of the grasp detector (Section VI-A): SGD on L = (L_c + alpha L_r) / N, eq. (14).

    python -m evgrasp.detect.train DATASET_DIR --out RUN_DIR [--fold 0]
        [--split image_wise|image_wise_blocked|object_wise|family_wise]
        [--config cpu|paper] [--epochs E] [--batch-size B] [--lr LR] [--seed S] [--resume]
        [--source tracked|gt] [--complete-only] [--max-multi K] [--bf16 | --fp32] [--width-mult W] [--backbone NAME]
        [--max-scale S] [--max-minutes M]

RUN_DIR gets last.pt (written every epoch, atomically), history.csv, loss.png, and finished.json when the
run is complete (every epoch, or the --max-minutes limit).  Training frames are the
fold's train set; its test set is only used for a monitoring loss, never for choosing the model.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from evgrasp.cli import run_cli
from evgrasp.io import write_json_atomic

from .box_utils import match
from .data import (EVAL_SPLITS, FRAMES, SOURCES, FileFrames, GraspFrames, collate, complete_mask, read_frames,
                   read_info, split_indices, training_frames)
from .loss import MultiBoxLoss
from .model import BACKBONES, PRESETS, DetectorConfig, build_detector

__all__ = ["TrainConfig", "TRAIN_PRESETS", "train", "match_batch", "cpu_has_bf16"]


def cpu_has_bf16() -> bool:
    """Whether this CPU runs bfloat16 natively (AMX or AVX512-BF16); elsewhere torch emulates it, slower than fp32."""
    caps = torch.cpu.get_capabilities()
    return bool(caps.get("amx_bf16") or caps.get("avx512_bf16"))


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings.  ``paper``: batch 32, SGD lr 0.002, 240 epochs (Section VI-A)."""
    epochs: int = 240
    batch_size: int = 32
    lr: float = 0.002
    momentum: float = 0.9
    weight_decay: float = 5e-4
    warmup_epochs: int = 1  # linear warm-up, then cosine decay to 1% of lr
    augment: bool = True  # flips, rotations, shifts (grasps move with the frame)
    max_rot_deg: float = 180.0
    max_scale: float = 0.0  # zoom in [1 / (1 + s), 1 + s] (0 = off)
    source: str = "tracked"  # annotations to learn from: "tracked" (the pipeline's) or "gt"
    complete_only: bool = False  # learn only from frames whose labels hold all of their object's grasps
    max_multi: int | None = None  # learn from the first K good multi-grasps (best first) and the marked one (None: all)
    match_threshold: float = 0.5  # SSD default-box matching Jaccard
    neg_pos_ratio: float = 3.0
    alpha: float = 1.0
    clip_grad_norm: float = 10.0  # 0 = off; guards the first steps of training from scratch
    max_minutes: float = 0.0  # > 0: stop at the step that passes this wall time; the lr decay follows it
    warmup_budget_fraction: float = 0.05  # with max_minutes: the warm-up also ends at this share of the time
    bf16: bool = False  # bfloat16 autocast of the network (fp32 weights and loss): ~2x faster on AMX/AVX512-BF16 CPUs

    def __post_init__(self):
        for f in ("lr", "momentum", "weight_decay", "max_rot_deg", "max_scale", "neg_pos_ratio", "alpha",
                  "clip_grad_norm", "max_minutes", "warmup_budget_fraction"):
            if not math.isfinite(getattr(self, f)):
                raise ValueError(f"TrainConfig.{f} must be a finite number, got {getattr(self, f)}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs and batch_size must be >= 1, got {self.epochs}, {self.batch_size}")
        if self.lr <= 0 or self.weight_decay < 0 or not 0 <= self.momentum < 1:
            raise ValueError(f"need lr > 0, weight_decay >= 0, 0 <= momentum < 1; got {self.lr}, "
                             f"{self.weight_decay}, {self.momentum}")
        if self.max_scale < 0 or self.max_rot_deg < 0:
            raise ValueError(f"max_scale and max_rot_deg must be >= 0, got {self.max_scale}, {self.max_rot_deg}")
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if not 0 < self.match_threshold < 1:
            raise ValueError(f"match_threshold must be in (0, 1), got {self.match_threshold}")
        if self.max_multi is not None and self.max_multi < 0:
            raise ValueError(f"max_multi must be >= 0 (None: every good grasp), got {self.max_multi}")
        if not 0 < self.warmup_budget_fraction < 1:
            raise ValueError(f"warmup_budget_fraction must be in (0, 1), got {self.warmup_budget_fraction}")


TRAIN_PRESETS = {
    "paper": TrainConfig(),
    # About an hour on the CPU: BatchNorm lets a larger lr than the paper's work from scratch (0.02 diverged
    # after 10 minutes at full rate); rotations up to 30 degrees (with the flips) fit faster than full turns;
    # bfloat16 where the CPU has it natively (2.1x the steps per hour on AMX).
    "cpu": TrainConfig(epochs=30, batch_size=16, lr=0.01, max_rot_deg=30.0, bf16=cpu_has_bf16()),
}


def match_batch(boxes, labels, priors, threshold=0.5, variances=(0.1, 0.2)):
    """Lists of per-image (G_i, 4) / (G_i,) targets -> (loc_t (B, P, 4), conf_t (B, P))."""
    pairs = [match(b, l, priors, threshold, variances) for b, l in zip(boxes, labels)]
    return torch.stack([p[0] for p in pairs]), torch.stack([p[1] for p in pairs])


def _lr_at(step: int, total: int, warmup: int, lr: float, time_fraction: float = 0.0,
           warmup_time_fraction: float = 0.05) -> float:
    """Linear warm-up, then cosine decay to 1 % of ``lr``.  Both phases follow whichever is further along, the
    steps or the wall time (``time_fraction`` of --max-minutes): the warm-up ends after ``warmup`` steps or at
    ``warmup_time_fraction`` of the budget, so a time-limited run over a large pool still warms up and anneals."""
    tw = warmup_time_fraction  # in (0, 1), TrainConfig checks
    w = max((step + 1) / max(1, warmup), time_fraction / tw)
    if w < 1.0:
        return lr * w
    f = max((step - warmup) / max(1, total - warmup), (time_fraction - tw) / (1.0 - tw), 0.0)
    return lr * (0.01 + 0.99 * 0.5 * (1 + np.cos(np.pi * min(1.0, f))))


def _save_atomic(obj, path: Path):
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _write_curves(history: list, run_dir: Path, png: bool = True):
    if not history:
        return
    keys = list(dict.fromkeys(k for row in history for k in row))  # rows of an older run may lack a column
    with open(run_dir / "history.csv.tmp", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, restval="")
        w.writeheader()
        w.writerows(history)
    os.replace(run_dir / "history.csv.tmp", run_dir / "history.csv")
    if not png:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k, style in (("loss", "-"), ("loss_c", "--"), ("loss_r", ":"), ("test_loss", "-")):
        if k in keys:
            ax.plot(ep, [h[k] for h in history], style, label=k)
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (eq. 14)")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(run_dir / "loss.png", dpi=100)
    plt.close(fig)


@torch.no_grad()
def _eval_loss(net, loader, criterion, tc, priors, device) -> float:
    net.eval()
    tot, n = 0.0, 0
    for x, boxes, labels in loader:
        loc_t, conf_t = match_batch(boxes, labels, priors, tc.match_threshold, net.config.variances)
        loss, _, _ = criterion(*net(x.to(device)), loc_t.to(device), conf_t.to(device))
        tot += float(loss) * len(x)
        n += len(x)
    net.train()
    return tot / max(n, 1)


def train(dataset_dir, run_dir, detector: DetectorConfig, tc: TrainConfig, split: str = "image_wise",
          fold: int = 0, seed: int = 0, resume: bool = False, vgg_weights=None, max_train_frames: int = 0,
          progress: bool = True, log=print, plot_every: int = 1, device: str = "cpu", max_train_objects: int = 0,
          frames: str = "auto", overwrite: bool = False) -> list:
    """Train and return the history (list of per-epoch dicts).  See the module docstring.  split "all": learn from
    every frame (no test fold); max_train_objects: only from the dataset's first that many objects (0: all);
    frames: where the training frames are kept (``GraspFrames``; the weights are the same either way).
    A run folder that holds a run already (last.pt or finished.json) is continued with ``resume``, started afresh
    with ``overwrite``, and otherwise refused: a training's checkpoint is never replaced unasked."""
    from tqdm import tqdm

    run_dir = Path(run_dir)
    if max_train_frames < 0 or max_train_objects < 0:
        raise ValueError(f"max_train_frames and max_train_objects must be >= 0 (0: all), got {max_train_frames}, "
                         f"{max_train_objects}")
    if vgg_weights is not None and not Path(vgg_weights).is_file():
        raise FileNotFoundError(f"no VGG16 weights file at {vgg_weights}; pass a torchvision or ssd.pytorch state dict")
    held = [n for n in ("last.pt", "finished.json") if (run_dir / n).exists()]
    if held and not (resume or overwrite):
        raise FileExistsError(f"{run_dir} holds a run already ({', '.join(held)}); pass --resume to continue it, "
                              "--overwrite to start it afresh, or choose another --out")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    train_idx = training_frames(dataset_dir, split, fold, max_train_objects)
    test_idx = np.zeros(0, np.int64) if split == "all" else split_indices(dataset_dir, split, fold)[1]
    if len(train_idx) == 0:
        raise ValueError(f"{dataset_dir}: no training frames in {split} fold {fold}"
                         + (f" among its first {max_train_objects} objects" if max_train_objects else ""))
    if tc.complete_only:
        train_idx = train_idx[complete_mask(dataset_dir, train_idx, tc.source)]
        if len(train_idx) == 0:
            raise ValueError(f"no training frame of {dataset_dir} holds all of its object's {tc.source} grasps; "
                             "drop --complete-only")
    if max_train_frames:
        train_idx = np.sort(rng.choice(train_idx, min(max_train_frames, len(train_idx)), replace=False))
    run_dir.mkdir(parents=True, exist_ok=True)
    if overwrite and not resume:
        for n in held:  # a stale finished.json would mark the new run done before it is
            (run_dir / n).unlink()
    # channels_last: about 20 % faster convolutions on the CPU (oneDNN), same numbers.
    net = build_detector(detector, vgg_weights=vgg_weights).to(device, memory_format=torch.channels_last)
    priors = net.priors.cpu()
    criterion = MultiBoxLoss(detector.num_classes, tc.neg_pos_ratio, tc.alpha)
    opt = torch.optim.SGD(net.parameters(), lr=tc.lr, momentum=tc.momentum, weight_decay=tc.weight_decay)
    aug_rng = np.random.default_rng(rng.integers(2**63)) if tc.augment else None
    ds = GraspFrames(dataset_dir, train_idx, detector.input_hw, detector.num_angle_bins, tc.source, aug_rng,
                     tc.max_rot_deg, tc.max_scale, frames=frames, max_multi=tc.max_multi)
    if isinstance(ds.frames, FileFrames):
        log(f"{len(ds)} training frames ({np.prod(ds.frames.shape) / 2**30:.1f} GiB) read from the file as needed")
    if ds.frames.shape[-1] != detector.in_channels:
        raise ValueError(f"{dataset_dir} holds {ds.frames.shape[-1]}-channel frames, the detector reads "
                         f"{detector.in_channels}; set DetectorConfig.in_channels to the dataset's")
    mon_idx = test_idx if len(test_idx) <= 256 else np.sort(rng.choice(test_idx, 256, replace=False))
    mon = GraspFrames(dataset_dir, mon_idx, detector.input_hw, detector.num_angle_bins, tc.source,
                      max_multi=tc.max_multi) \
        if len(mon_idx) else None
    gen = torch.Generator().manual_seed(seed)
    loader = torch.utils.data.DataLoader(ds, batch_size=tc.batch_size, shuffle=True, collate_fn=collate,
                                         generator=gen, drop_last=len(ds) > tc.batch_size)
    mon_loader = torch.utils.data.DataLoader(mon, batch_size=64, collate_fn=collate) if mon else None
    steps_per_epoch = len(loader)
    total = steps_per_epoch * tc.epochs
    history, start_epoch, elapsed_s = [], 0, 0.0
    ckpt_path = run_dir / "last.pt"
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        if DetectorConfig.from_dict(ck["config"]) != detector:
            raise ValueError(f"{ckpt_path} was trained with another detector config; use a new --out or drop --resume")
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        gen.set_state(ck["torch_generator"])
        if aug_rng is not None and ck.get("aug_rng") is not None:
            aug_rng.bit_generator.state = ck["aug_rng"]
        torch.set_rng_state(ck["torch_rng"])
        history, start_epoch, elapsed_s = ck["history"], ck["epoch"], ck.get("elapsed_s", 0.0)
        log(f"resumed from {ckpt_path} at epoch {start_epoch}")
    meta = {"dataset": str(Path(dataset_dir).resolve()), "split": split, "fold": fold, "seed": seed,
            "max_train_objects": int(max_train_objects),
            "train": dataclasses.asdict(tc), "n_train": int(len(train_idx)), "n_test": int(len(test_idx))}
    write_json_atomic(run_dir / "run.json", {**meta, "detector": detector.to_dict()}, indent=1)
    t_start = time.time() - elapsed_s  # the time budget spans resumed runs
    if tc.max_minutes > 0 and elapsed_s / 60 > tc.max_minutes and history:
        log(f"{ckpt_path}: the {tc.max_minutes} min budget was spent already; nothing to resume")
        start_epoch = tc.epochs
    net.train()
    for epoch in range(start_epoch, tc.epochs):
        sums, n_img, skipped, t0 = np.zeros(3), 0, 0, time.time()
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{tc.epochs}", disable=not progress, leave=False)
        out_of_time = False
        for it, (x, boxes, labels) in enumerate(bar):
            step = epoch * steps_per_epoch + it
            tf = (time.time() - t_start) / (60 * tc.max_minutes) if tc.max_minutes > 0 else 0.0
            if tf > 1.0 and n_img:  # the budget is spent: end here, mid-epoch (the lr has decayed already)
                out_of_time = True
                break
            for g in opt.param_groups:
                g["lr"] = _lr_at(step, total, tc.warmup_epochs * steps_per_epoch, tc.lr, tf,
                                     tc.warmup_budget_fraction)
            loc_t, conf_t = match_batch(boxes, labels, priors, tc.match_threshold, detector.variances)
            x = x.to(device, memory_format=torch.channels_last)
            with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=tc.bf16):
                loc_p, conf_p = net(x)
            loss, lc, lr_ = criterion(loc_p.float(), conf_p.float(), loc_t.to(device), conf_t.to(device))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(net.parameters(),
                                                       tc.clip_grad_norm if tc.clip_grad_norm > 0 else float("inf"))
            if not torch.isfinite(grad_norm):  # a non-finite gradient (seen now and then in bf16 kernels): skip the step
                skipped += 1
                continue
            opt.step()
            sums += np.array([loss.item(), lc.item(), lr_.item()]) * len(x)
            n_img += len(x)
            bar.set_postfix(loss=f"{loss.item():.3f}")
        mean = sums / n_img if n_img else np.full(3, np.nan)
        row = {"epoch": epoch + 1, "loss": mean[0], "loss_c": mean[1], "loss_r": mean[2],
               "lr": opt.param_groups[0]["lr"], "seconds": time.time() - t0, "frames": n_img,
               "skipped_steps": skipped}
        if mon_loader is not None:
            row["test_loss"] = _eval_loss(net, mon_loader, criterion, tc, priors, device)
        history.append(row)
        _save_atomic({"model": {k: v.cpu() for k, v in net.state_dict().items()}, "optimizer": opt.state_dict(),
                      "config": detector.to_dict(),
                      "epoch": epoch + 1, "history": history, "torch_generator": gen.get_state(),
                      "torch_rng": torch.get_rng_state(), "elapsed_s": time.time() - t_start,
                      "aug_rng": aug_rng.bit_generator.state if aug_rng is not None else None, **meta}, ckpt_path)
        out_of_time = out_of_time or (tc.max_minutes > 0 and (time.time() - t_start) / 60 > tc.max_minutes)
        _write_curves(history, run_dir, png=out_of_time or epoch + 1 == tc.epochs or (epoch + 1) % plot_every == 0)
        log(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
        if out_of_time:
            log(f"stopping in epoch {epoch + 1} after {n_img} of its {len(ds)} frames: time limit {tc.max_minutes} min")
            break
    # the run is complete (all epochs, or the time limit): what a pipeline waits for
    done = {**meta, "epochs_done": len(history), "minutes": (time.time() - t_start) / 60,
            "last": history[-1] if history else None}
    write_json_atomic(run_dir / "finished.json", done, indent=1)
    return history


def _log(msg: str):
    print(msg, flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description="Train the grasp detector (Sections V-VI).")
    ap.add_argument("dataset", help="assembled dataset folder (dataset.h5 + splits.json)")
    ap.add_argument("--out", required=True, help="run folder")
    ap.add_argument("--split", default="image_wise", choices=EVAL_SPLITS,
                    help="the split whose training frames to learn from (all: every frame, no test fold)")
    ap.add_argument("--fold", type=int, default=0)
    ap.add_argument("--config", default="cpu", choices=sorted(PRESETS))
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--source", choices=SOURCES)
    ap.add_argument("--complete-only", action="store_true",
                    help="learn only from frames whose labels hold all of their object's grasps")
    ap.add_argument("--max-multi", type=int, help="learn from each frame's first K good multi-grasps (its object's "
                    "best first) and its marked grasp only (default: every good grasp); evaluate's headline density "
                    "is 6")
    prec = ap.add_mutually_exclusive_group()
    prec.add_argument("--bf16", action="store_true", help="bfloat16 autocast (fast on CPUs with AMX or AVX512-BF16; "
                      "the cpu preset's default where the CPU has it)")
    prec.add_argument("--fp32", action="store_true", help="no bfloat16 autocast")
    ap.add_argument("--no-augment", action="store_true")
    ap.add_argument("--max-rot-deg", type=float, help="augmentation: largest rotation, degrees")
    ap.add_argument("--max-scale", type=float, help="augmentation: zoom in [1 / (1 + S), 1 + S] (0 = off)")
    ap.add_argument("--max-minutes", type=float,
                    help="wall-time budget: stop at the step that passes it (the lr decay follows it)")
    ap.add_argument("--width-mult", type=float, help="network width multiplier (cpu 0.25, paper 1.0)")
    ap.add_argument("--backbone", choices=sorted(BACKBONES), help="network backbone (default: the preset's, vgg16)")
    ap.add_argument("--max-train-frames", type=int, default=0, help="subsample the training set (0 = all)")
    ap.add_argument("--max-train-objects", type=int, default=0,
                    help="learn only from the frames of the dataset's first N objects (0 = all)")
    ap.add_argument("--vgg-weights", help="ImageNet VGG16 state dict (torchvision or ssd.pytorch layout)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch default)")
    ap.add_argument("--device", default="cpu", help="torch device, e.g. cuda for the paper config")
    ap.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    ap.add_argument("--overwrite", action="store_true", help="start afresh in an --out that holds a run")
    ap.add_argument("--frames", default="auto", choices=FRAMES,
                    help="keep the training frames in memory, or read each from the file when needed (a training "
                         "set larger than memory); auto: in memory when they take at most half the available memory")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.threads < 0:
        raise ValueError(f"--threads must be >= 0 (0: torch's default), got {a.threads}")
    if a.resume and a.overwrite:
        raise ValueError("--resume continues a run and --overwrite starts it afresh; pass one of them")
    try:
        dev = torch.device(a.device)
    except RuntimeError:
        raise ValueError(f"--device {a.device!r} is not a torch device; use cpu, or cuda where there is one") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {a.device}: this machine has no CUDA device; use --device cpu")
    if a.threads:
        torch.set_num_threads(a.threads)
    tc = TRAIN_PRESETS[a.config]
    over = {k: v for k, v in dict(epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, source=a.source,
                                  max_minutes=a.max_minutes, max_rot_deg=a.max_rot_deg,
                                  max_scale=a.max_scale, max_multi=a.max_multi).items() if v is not None}
    if a.no_augment:
        over["augment"] = False
    if a.complete_only:
        over["complete_only"] = True
    if a.bf16 or a.fp32:
        over["bf16"] = a.bf16
    tc = dataclasses.replace(tc, **over)
    # the input channels are the dataset's (its merged frames' channels)
    n_frames = read_info(a.dataset).n_frames
    det_over = {"in_channels": int(read_frames(a.dataset, np.arange(min(1, n_frames))).shape[-1])}
    det_over.update({k: v for k, v in dict(width_mult=a.width_mult, backbone=a.backbone).items() if v is not None})
    det = dataclasses.replace(PRESETS[a.config], **det_over)
    train(a.dataset, a.out, det, tc, a.split, a.fold, a.seed, a.resume, a.vgg_weights,
          a.max_train_frames, progress=not a.no_progress, log=_log, device=a.device,
          max_train_objects=a.max_train_objects, frames=a.frames, overwrite=a.overwrite)


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
