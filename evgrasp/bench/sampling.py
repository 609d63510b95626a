"""Temporal sampling against a dense reference: how much the events move as the renders get sparser.

    python -m evgrasp.bench.sampling [--object box_00] [--step led_good] [--seconds 1] [--reference-us 250]
                                     [--realism real] [--preset fast] [--msaa 4]

The recorder interpolates each pixel's log intensity linearly between renders (evgrasp.record). This bench
records one span of one scene with several ``SamplingParams`` and compares each recording with a reference
rendered every ``--reference-us`` (no refinement), on what the rest of the pipeline reads:

- events: the total, relative to the reference;
- counts: per-pixel event counts in the dataset's 20 ms windows, L1 distance over the reference's total
  (sum |n - n_ref| / sum n_ref); an event that moves to another window or pixel counts twice;
- span: the same over the whole span (one window): timing within the span does not count, only how many
  events each pixel makes;
- frames: mean absolute difference of the merged frames (Frequency, SAE, LIF; Section IV-A), grey levels.

--msaa N: the reference is rendered with N samples per pixel (MuJoCo's ``offsamples``; the twin renders with none),
and every row is recorded twice, without and with them. The renderer has no anti-aliasing: an edge pixel jumps
when the edge crosses its centre, however densely it is sampled, where a real pixel's light changes as the edge
sweeps its area. The anti-aliased reference measures that departure beside the sampling's. Under multisampling
the rims of the LED discs are blends of an LED's colour code and the scene, which the recorder reads as scene
pixels (steady, not blinking): in the LED steps, both the reference and the rows carry that.

The pixel is the rig's own with its temporal noise off (shot noise and timing jitter): their draws follow the
intervals between samples, so a second realisation would differ from the reference by more than the sampling
does. With it off, two recordings with the same sampling are identical and every difference is the sampling's.
Speed is CPU time of this process per simulated second (the machine may be shared: compare rows of one run).
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from evgrasp.bench.record import step_named
from evgrasp.cli import run_cli
from evgrasp.encode import EncodeParams, encode_range
from evgrasp.events import concat_events
from evgrasp.record import SamplingParams, pixel_for, stream_events

__all__ = ["SETTINGS", "count_maps", "relative_l1", "compare", "render_samples", "main"]

# (label, SamplingParams fields) of the rows after the reference; NO_REFINE turns the adaptive refinement off
NO_REFINE = {"max_log_change": 1e9}
SETTINGS = [
    ("every 0.5 ms", {"max_dt_us": 500, "min_dt_us": 250, **NO_REFINE}),
    ("every 1 ms", {"max_dt_us": 1000, "min_dt_us": 250, **NO_REFINE}),
    ("default (2 ms, refined)", {}),
    ("every 2 ms", {"max_dt_us": 2000, **NO_REFINE}),
    ("4 ms, refined", {"max_dt_us": 4000}),
    ("every 4 ms", {"max_dt_us": 4000, **NO_REFINE}),
    ("every 8 ms", {"max_dt_us": 8000, **NO_REFINE}),
]


def count_maps(events: np.ndarray, t0_us: int, t1_us: int, window_us: int, width: int, height: int) -> np.ndarray:
    """(N, height * width) int64 event counts per pixel in the windows [t0 + k w, t0 + (k + 1) w) inside
    [t0_us, t1_us); polarity ignored, events outside dropped."""
    n = (int(t1_us) - int(t0_us)) // int(window_us)
    if n < 1:
        raise ValueError(f"the span [{t0_us}, {t1_us}) holds no whole window of {window_us} us")
    k = (events["t"].astype(np.int64) - int(t0_us)) // int(window_us)
    ok = (k >= 0) & (k < n)
    pix = events["y"][ok].astype(np.int64) * width + events["x"][ok].astype(np.int64)
    return np.bincount(k[ok] * (width * height) + pix, minlength=n * width * height).reshape(n, width * height)


def relative_l1(a: np.ndarray, ref: np.ndarray) -> float:
    """sum |a - ref| / sum |ref| (0 when both are zero)."""
    a, ref = np.asarray(a, np.float64), np.asarray(ref, np.float64)
    if a.shape != ref.shape:
        raise ValueError(f"shapes differ: {a.shape} vs {ref.shape}")
    den = np.abs(ref).sum()
    num = np.abs(a - ref).sum()
    return 0.0 if den == 0 and num == 0 else float(num / den)


def compare(ev: np.ndarray, ref: np.ndarray, t0_us: int, t1_us: int, width: int, height: int,
            window_us: int = 20_000) -> dict:
    """The bench's measures of ``ev`` against ``ref`` over [t0_us, t1_us) (see the module docstring)."""
    span = (int(t1_us) - int(t0_us)) // window_us * window_us
    t1 = int(t0_us) + span
    params = EncodeParams(window_ms=window_us / 1000, stride_ms=window_us / 1000)
    fr = encode_range(ev, t0_us, t1, width, height, params)[1].astype(np.float64)
    fr_ref = encode_range(ref, t0_us, t1, width, height, params)[1].astype(np.float64)
    return {
        "events": len(ev) / max(len(ref), 1) - 1.0,
        "counts_l1": relative_l1(count_maps(ev, t0_us, t1, window_us, width, height),
                                 count_maps(ref, t0_us, t1, window_us, width, height)),
        "span_l1": relative_l1(count_maps(ev, t0_us, t1, span, width, height),
                               count_maps(ref, t0_us, t1, span, width, height)),
        "frames_mad": np.abs(fr - fr_ref).mean(axis=(0, 1, 2)),  # per channel
    }


def render_samples(rig, n: int):
    """Make the rig's wrist renders take ``n`` samples per pixel (0: none, the twin's setting) from its next
    render on: the renderer is closed and made again with the model's ``vis.quality.offsamples``."""
    rig.close()
    rig.model.vis.quality.offsamples = int(n)
    return rig


def _record(rig, t0, t1, dvs, sampling):
    stats: dict = {}
    c0 = time.process_time()
    ev = concat_events([e for _, e in stream_events(rig, seed=rig.seed, dvs=dvs, sampling=sampling, t0_us=t0,
                                                    t1_us=t1, stats=stats)])
    return ev, stats["renders"], time.process_time() - c0


def main(argv=None) -> int:
    from sim.envs import GraspRig, RigConfig

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="box_00")
    ap.add_argument("--step", default="led_good", help="start 0.1 s into this step")
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated seconds compared")
    ap.add_argument("--reference-us", type=int, default=250, help="the reference's render interval")
    ap.add_argument("--realism", default=RigConfig.realism, choices=("clean", "real"))
    ap.add_argument("--preset", default="paper", choices=("paper", "fast"),
                    help="RigConfig preset: the paper's motion or RigConfig.fast (LED images at up to 1.4-2.8 px/ms)")
    ap.add_argument("--msaa", type=int, default=0, help="render the reference with this many samples per pixel and "
                    "record every row with and without them (0: no multisampling anywhere)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    if not 0.02 <= a.seconds < float("inf") or a.reference_us < 1 or a.msaa < 0:
        raise ValueError("--seconds must be at least 0.02 (one 20 ms window), --reference-us at least 1 and --msaa "
                         "at least 0")
    rig = GraspRig(getattr(RigConfig, a.preset)(object_name=a.object, realism=a.realism), seed=a.seed)
    s = step_named(rig, a.step)
    t0 = s.t_start_us + 100_000
    t1 = min(s.t_end_us, t0 + int(a.seconds * 1e6))
    sim_s = (t1 - t0) / 1e6
    dvs = pixel_for(rig).replace(shot_rate_hz=0.0, jitter_us=0.0)
    ref_sampling = SamplingParams(max_dt_us=a.reference_us, min_dt_us=a.reference_us, **NO_REFINE)
    ref, n_ref, cpu_ref = _record(render_samples(rig, a.msaa), t0, t1, dvs, ref_sampling)
    W, H = rig.camera.width, rig.camera.height
    print(f"scene {a.object} ({a.realism}, {a.preset} motion), {a.step} + 0.1 s, {sim_s:.2f} sim s; pixel without "
          f"shot noise and jitter; reference: a render every {a.reference_us} us"
          f"{f' with {a.msaa} samples per pixel' if a.msaa else ''}, {len(ref):,} events, {n_ref / sim_s:,.0f} "
          f"renders per sim s, {sim_s / cpu_ref:.3f} sim s per CPU s")
    print(f"{'sampling':34s} {'renders/sim s':>13s} {'sim s/CPU s':>11s} {'events':>7s} {'counts L1':>9s} "
          f"{'span L1':>7s}   frames |diff| F / SAE / LIF (grey levels)")
    # with --msaa, the reference's own sampling without multisampling: the renderer's aliasing alone
    alias = [(f"every {a.reference_us} us", dataclasses.asdict(ref_sampling))]
    for msaa in sorted({0, a.msaa}):
        render_samples(rig, msaa)
        for label, fields in (alias if a.msaa and not msaa else []) + SETTINGS:
            ev, n, cpu = _record(rig, t0, t1, dvs, SamplingParams(**fields))
            m = compare(ev, ref, t0, t1, W, H)
            f = m["frames_mad"]
            label = f"{label}{f', msaa {msaa}' if a.msaa else ''}"
            print(f"{label:34s} {n / sim_s:13,.0f} {sim_s / cpu:11.3f} {100 * m['events']:+6.1f}% "
                  f"{100 * m['counts_l1']:8.1f}% {100 * m['span_l1']:6.1f}%   {f[0]:.2f} / {f[1]:.2f} / {f[2]:.2f}",
                  flush=True)
    rig.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
