"""Event statistics per recording step: events/s and where the events come from (issue 17, "Show it").

Each event of an episode gets one class from the episode's ground truth, in this order:

- ``led``: within ``led_radius_px`` of a visible LED's image position (``/gt/led_px`` at the nearest
  ground-truth sample) during an LED step.  The default 4 px is the LED's image radius (2.5 mm at
  ~0.32 m: ~1.9 px), plus three sigmas of the realistic lens core (``LedOptics.psf_sigma_px`` = 0.5 px),
  rounded up; the same radius for clean and real episodes, so their shares compare.  The weak halo
  (5 % of the light, sigma 3 px) reaches further; its events count as object or table.
- ``noise``: an event without support, i.e. no event at any of its 8 neighbouring pixels within
  ``support_us`` before or after it: the background-activity criterion of event cameras (Delbruck 2008,
  "Frame-free dynamic digital vision").  Scene edges move across neighbouring pixels and leave support;
  the pixel's leak and shot noise events are isolated.  The nominal rate of the pixel model's noise
  (``(leak_rate_hz + shot_rate_hz) x pixels``) is reported beside it as a check.
- ``object``: inside the object's image mask (the rig's segmentation render) at the nearest mask sample
  (every ``mask_every_ms``).
- ``table``: everything else in view.

    python -m evgrasp.studies.event_stats EPISODES... [--out DIR]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from evgrasp.cli import check_not_replacing, run_cli

__all__ = ["CLASSES", "StatsParams", "supported", "classify_events", "step_stats", "rig_from_config",
           "object_masks", "episode_stats", "markdown_table", "main"]

CLASSES = ("led", "object", "table", "noise")
LED, OBJECT, TABLE, NOISE = range(4)

# The 8 neighbours of a pixel (the background-activity criterion leaves the pixel itself out).
_NEIGHBOURS = tuple((dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dx, dy) != (0, 0))


@dataclasses.dataclass(frozen=True)
class StatsParams:
    led_radius_px: float = 4.0     # LED image radius ~1.9 px + 3 x 0.5 px lens core, rounded up (module docstring)
    support_us: int = 10_000       # a neighbour's event within +-10 ms supports an event (not noise)
    mask_every_ms: float = 20.0    # object masks rendered this often during each step

    def __post_init__(self):
        if not self.led_radius_px > 0:
            raise ValueError(f"led_radius_px must be positive, got {self.led_radius_px}")
        if int(self.support_us) != self.support_us or self.support_us < 1:
            raise ValueError(f"support_us must be a positive integer, got {self.support_us}")
        if not self.mask_every_ms > 0:
            raise ValueError(f"mask_every_ms must be positive, got {self.mask_every_ms}")


def _nearest(sample_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the nearest sample time (sorted sample_t) for each t."""
    i = np.clip(np.searchsorted(sample_t, t), 1, max(1, len(sample_t) - 1))
    if len(sample_t) == 1:
        return np.zeros(len(t), dtype=np.int64)
    return np.where(t - sample_t[i - 1] <= sample_t[i] - t, i - 1, i)


def supported(t_us, x, y, width: int, height: int, support_us: int) -> np.ndarray:
    """(N,) bool: whether each event has an event at one of its 8 neighbouring pixels within +-support_us."""
    t = np.asarray(t_us, dtype=np.int64)
    x, y = np.asarray(x, dtype=np.int64), np.asarray(y, dtype=np.int64)
    out = np.zeros(len(t), dtype=bool)
    if len(t) == 0:
        return out
    span = int(t.max() - t.min()) + 2 * int(support_us) + 2
    tt = t - t.min() + int(support_us) + 1   # in [1, span)
    keys = np.sort((y * width + x) * span + tt)
    for dx, dy in _NEIGHBOURS:
        nx, ny = x + dx, y + dy
        ok = (nx >= 0) & (nx < width) & (ny >= 0) & (ny < height)
        base = (ny * width + nx) * span
        lo = np.searchsorted(keys, base + tt - support_us, side="left")   # first neighbour event >= t - support
        hi = np.searchsorted(keys, base + tt + support_us, side="right")  # past the last <= t + support
        out |= ok & (hi > lo)
    return out


def classify_events(t_us, x, y, *, width: int, height: int, gt_t_us, led_px, led_visible, mask_t_us,
                    object_mask, params: StatsParams = StatsParams()) -> np.ndarray:
    """(N,) int8 class index into CLASSES for each event (see the module docstring).

    gt_t_us (T,) ground-truth times; led_px (T, 4, 2) pixels, NaN outside LED steps; led_visible (T, 4);
    mask_t_us (M,) and object_mask (M, H, W) bool the object's image mask at those times."""
    t = np.asarray(t_us, dtype=np.int64)
    xi, yi = np.asarray(x, dtype=np.int64), np.asarray(y, dtype=np.int64)
    cls = np.full(len(t), TABLE, dtype=np.int8)
    if len(t) == 0:
        return cls
    mask = np.asarray(object_mask, dtype=bool)
    if mask.shape[1:] != (height, width) or len(mask) != len(mask_t_us) or len(mask) == 0:
        raise ValueError(f"object_mask must be (M, {height}, {width}) with one mask per mask_t_us, got "
                         f"{mask.shape} for {len(mask_t_us)} times")
    on_object = mask[_nearest(np.asarray(mask_t_us, dtype=np.int64), t), yi, xi]
    cls[on_object] = OBJECT
    cls[~supported(t, xi, yi, width, height, params.support_us)] = NOISE
    g = _nearest(np.asarray(gt_t_us, dtype=np.int64), t)
    uv, vis = np.asarray(led_px, dtype=np.float64)[g], np.asarray(led_visible, dtype=bool)[g]  # (N, 4, 2), (N, 4)
    with np.errstate(invalid="ignore"):
        d2 = (uv[..., 0] - xi[:, None]) ** 2 + (uv[..., 1] - yi[:, None]) ** 2
        near = np.any(vis & (d2 <= params.led_radius_px ** 2), axis=1)
    cls[near] = LED
    return cls


def step_stats(t_us, classes, steps) -> dict:
    """{step name: {"events", "duration_s", "events_per_s", "share": {class: share}}} over steps
    (objects with name, t_start_us, t_end_us); events outside every step are not counted."""
    t = np.asarray(t_us, dtype=np.int64)
    out = {}
    for s in steps:
        sel = (t >= s.t_start_us) & (t < s.t_end_us)
        n = int(sel.sum())
        counts = np.bincount(np.asarray(classes)[sel], minlength=len(CLASSES))
        dur = (s.t_end_us - s.t_start_us) * 1e-6
        out[s.name] = {"events": n, "duration_s": dur, "events_per_s": n / dur,
                       "share": {c: (float(counts[k]) / n if n else 0.0) for k, c in enumerate(CLASSES)}}
    return out


def _rebuild(default, value):
    """A value of the config JSON turned back into the type of the RigConfig field's default."""
    if dataclasses.is_dataclass(default) and isinstance(value, dict):
        kw = {f.name: _rebuild(getattr(default, f.name), value[f.name])
              for f in dataclasses.fields(default) if f.init and f.name in value}
        return dataclasses.replace(default, **kw)
    if isinstance(default, tuple) and isinstance(value, list):
        return tuple(_rebuild(default[0] if default else None, v) for v in value)
    return value


def rig_from_config(rig_cfg: dict):
    """The episode's rig (sim.envs.GraspRig) rebuilt from its config JSON's ``rig`` part; its LED phases
    must match the recorded ones, or a ValueError says the episode was made by another version."""
    from sim.envs import GraspRig, RigConfig

    base = RigConfig()
    kw = {f.name: _rebuild(getattr(base, f.name), rig_cfg[f.name]) for f in dataclasses.fields(RigConfig)
          if f.init and f.name in rig_cfg}
    rig = GraspRig(RigConfig(**kw), seed=int(rig_cfg["seed"]))
    if "led_phase_us" in rig_cfg and rig.led_phase_us.tolist() != list(rig_cfg["led_phase_us"]):
        raise ValueError("the rig rebuilt from the episode's config differs from the recorded one (LED phases); "
                         "run this with the evgrasp version that made the episode")
    return rig


def object_masks(rig, t_us) -> np.ndarray:
    """(M, H, W) bool: the object's pixels in the rig's segmentation render at each time."""
    geoms = np.flatnonzero(rig.model.geom_bodyid == rig.obj.body)
    return np.stack([np.isin(rig.render_segmentation(int(t)), geoms) for t in t_us])


def episode_stats(path, params: StatsParams = StatsParams()) -> dict:
    """Statistics of one episode file: per step events/s and class shares, plus the pixel model's noise rate."""
    from evgrasp.io import EpisodeFile

    with EpisodeFile(path) as ep:
        cfg = ep.config
        if "rig" not in cfg:
            raise ValueError(f"{path} has no rig configuration; it is not an episode made by generate.py")
        W, H = ep.width, ep.height
        steps = ep.steps
        ev = ep.events()
        gt = {k: ep.gt(k) for k in ("t_us", "led_px", "led_visible")}
    rig = rig_from_config(cfg["rig"])
    every_us = int(round(params.mask_every_ms * 1000))
    mask_t = np.concatenate([np.arange(s.t_start_us, s.t_end_us, every_us) for s in steps])
    try:
        masks = object_masks(rig, mask_t)
    finally:
        rig.close()
    cls = classify_events(ev["t"], ev["x"], ev["y"], width=W, height=H, gt_t_us=gt["t_us"], led_px=gt["led_px"],
                          led_visible=gt["led_visible"], mask_t_us=mask_t, object_mask=masks, params=params)
    dvs = cfg.get("dvs", {})
    nominal = (dvs.get("leak_rate_hz", 0.0) + dvs.get("shot_rate_hz", 0.0)) * W * H
    return {"episode": str(path), "realism": cfg["rig"].get("realism", "clean"), "params": dataclasses.asdict(params),
            "model_noise_events_per_s": nominal, "steps": step_stats(ev["t"], cls, steps)}


def markdown_table(results: list) -> str:
    """One row per step and episode, the episodes of a step side by side (adjacent rows)."""
    lines = ["| step | episode | events/s | LEDs | object | table | noise |", "|---|---|---:|---:|---:|---:|---:|"]
    names = list(dict.fromkeys(n for r in results for n in r["steps"]))
    for name in names:
        for r in results:
            s = r["steps"].get(name)
            if s is None:
                continue
            label = f"{r['realism']} ({Path(r['episode']).stem})"
            shares = " | ".join(f"{100 * s['share'][c]:.1f} %" for c in CLASSES)
            lines.append(f"| {name} | {label} | {s['events_per_s']:,.0f} | {shares} |")
    lines.append("")
    for r in results:
        lines.append(f"- {r['realism']} ({Path(r['episode']).stem}): the pixel model's nominal noise "
                     f"{r['model_noise_events_per_s']:,.0f} events/s")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("episodes", nargs="+", help="episode files (.h5) made by generate.py")
    ap.add_argument("--out", help="folder for event_stats.json and event_stats.md (default: print the table only)")
    ap.add_argument("--led-radius-px", type=float, default=StatsParams.led_radius_px)
    ap.add_argument("--support-us", type=int, default=StatsParams.support_us)
    ap.add_argument("--mask-every-ms", type=float, default=StatsParams.mask_every_ms)
    ap.add_argument("--overwrite", action="store_true", help="replace an earlier run's tables in --out")
    a = ap.parse_args(argv)
    params = StatsParams(a.led_radius_px, a.support_us, a.mask_every_ms)
    for p in a.episodes:
        if not Path(p).is_file():
            raise FileNotFoundError(f"no episode file {p}; give .h5 files made by generate.py")
    if a.out:
        if Path(a.out).exists() and not Path(a.out).is_dir():
            raise NotADirectoryError(f"--out {a.out} is a file; name a folder for event_stats.json and event_stats.md")
        check_not_replacing(Path(a.out) / "event_stats.json", a.overwrite)
    results = [episode_stats(p, params) for p in a.episodes]
    table = markdown_table(results)
    print(table, end="")
    if a.out:
        from evgrasp.io import write_json_atomic, write_text_atomic

        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out / "event_stats.json", results, indent=1)
        write_text_atomic(out / "event_stats.md", table)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
