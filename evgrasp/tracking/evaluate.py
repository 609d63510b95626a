"""Quantitative comparison of the SMP filter, the general particle filter, a bootstrap filter and SMP's
ablations (filters.METHODS) against the twin's ground truth.

    python -m evgrasp.tracking.evaluate EPISODES_DIR [--out DIR] [--trials 40] [--noise-hz 0,20,100]
    python -m evgrasp.tracking.evaluate --synthetic 40 [--out DIR]     # rendering-free trials (synth.py)
    ... [--methods smp,pf,sir] [--lost-cycles K]

A trial is one LED step (``led_good`` / ``led_bad``) of one episode: 20 objects x 2 layouts = 40 by
default, as in Section III-D.  Every filter runs on the same events with the same seed.
The paper's criteria (Section III-D):
  failed trial: two markers tracked together (estimates within ``together_px`` while their true
    positions are apart, or one is hidden) for more than 100 cycles, counted over the trial (also
    reported counting only cycles with both markers in view);
  never tracked: a marker that is never within ``correct_px`` of its true position.
Every failure count comes with its 95 % Wilson interval.
What only the twin measures: per-cycle error against /gt/led_px (RMSE, median, p95, share within 2 px),
the estimate's lag, time to first lock and to re-lock after each occlusion, how often a filter reports
a marker as lost (NaN; ``--lost-cycles``) in view and while hidden, per lighting and per added-noise
level; the synchronisation's misalignment (eq. 1) with by-eye step boundaries.
Outputs in --out: results.json (every figure), table.md, trails_*.png (Fig. 12), overlay_*.png (Fig. 11).
:func:`evaluate_trial` takes any event array, so a sensor-noise sweep with re-emulated events reuses it.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from evgrasp.cli import check_not_replacing, run_cli
from evgrasp.events import make_events
from evgrasp.io import write_json_atomic, write_text_atomic
from evgrasp.metrics import binomial_ci
from evgrasp.timebase import interp_index
from evgrasp.tracking.filters import METHODS as FILTER_METHODS
from evgrasp.tracking.filters import TrackerParams, run_tracker
from evgrasp.tracking.intervals import transition_intervals

__all__ = ["EvalParams", "gt_at", "binomial_ci", "trial_metrics", "evaluate_trial", "add_background_noise",
           "summarise", "markdown_table", "main"]

METHODS = tuple(FILTER_METHODS)
PAPER = {"smp": {"failed": 6, "never": 0}, "pf": {"failed": 13, "never": 4}}  # Section III-D, of 40 trials
NAMES = {"smp": "SMP filter", "pf": "general particle filter", "sir": "bootstrap filter (SIR)",
         "smp-noresel": "SMP without reselection", "pf-noresel": "general PF without reselection",
         "smp-map": "SMP, ES from the ET map"}


@dataclasses.dataclass(frozen=True)
class EvalParams:
    """together_px: two estimates closer than this are "tracked together" (an LED covers a few pixels;
    the four corners of a grasp are tens of pixels apart).  together_cycles: the paper's 100 cycles.
    correct_px: "tracked at its true position".  within_px: the share-of-cycles threshold.
    lock_px / lock_cycles: first lock = first run of lock_cycles cycles within lock_px; the same after an
    occlusion is the re-lock.  occlusion_cycles: a marker out of view for at least this many cycles (not at
    the trial's start or end) is an occlusion.  max_lag_ms: the estimate's lag is searched in 0..max_lag_ms
    (1 ms steps)."""

    together_px: float = 3.0
    together_cycles: int = 100
    correct_px: float = 3.0
    within_px: float = 2.0
    lock_px: float = 2.0
    lock_cycles: int = 10
    occlusion_cycles: int = 10
    max_lag_ms: int = 10

    def __post_init__(self):
        if min(self.together_px, self.correct_px, self.within_px, self.lock_px) <= 0:
            raise ValueError("EvalParams distances must be positive (pixels)")
        if self.together_cycles < 1 or self.lock_cycles < 1 or self.occlusion_cycles < 1 or self.max_lag_ms < 0:
            raise ValueError("together_cycles, lock_cycles and occlusion_cycles must be >= 1 and max_lag_ms >= 0")


def gt_at(t_us, gt_t_us, gt_px, gt_visible):
    """Ground-truth LED pixels at cycle times: linear interpolation, NaN where not visible or out of range.

    gt_t_us (T,), gt_px (T, L, 2), gt_visible (T, L) -> (C, L, 2)."""
    px = np.asarray(gt_px, dtype=np.float64).copy()
    px[~np.asarray(gt_visible, bool)] = np.nan
    i0, i1, w, ok = interp_index(gt_t_us, np.atleast_1d(t_us))
    a = w[:, None, None]
    blend = np.where(a == 0.0, px[i0], (1 - a) * px[i0] + a * px[i1])  # NaN if a used neighbour is invisible
    out = np.full((len(w),) + px.shape[1:], np.nan)
    out[ok] = blend[ok]
    return out


def _runs(mask):
    """Length of the longest run of True in a 1-D bool array."""
    if not mask.any():
        return 0
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return int((np.nonzero(d == -1)[0] - np.nonzero(d == 1)[0]).max())


def _run_bounds(mask):
    """(start, end) index pairs of the runs of True in a 1-D bool array, end exclusive."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist()))


def _first_lock(ok, lock_cycles):
    """Index of the first run of lock_cycles True in ok (1-D bool), or None."""
    c = np.convolve(ok.astype(np.int32), np.ones(lock_cycles, np.int32), "valid")
    idx = np.nonzero(c == lock_cycles)[0]
    return int(idx[0]) if len(idx) else None


def _stats(err, within_px):
    """err (N,) with inf for cycles without an estimate."""
    if err.size == 0:
        return {"n": 0, "rmse_px": np.nan, "median_px": np.nan, "p95_px": np.nan, "within_share": np.nan,
                "missing_share": np.nan}
    fin = np.isfinite(err)
    return {"n": int(err.size), "rmse_px": float(np.sqrt(np.mean(err[fin] ** 2))) if fin.any() else np.nan,
            # 'nearest' never interpolates between inf (no estimate) and a finite error
            "median_px": float(np.percentile(err, 50, method="nearest")),
            "p95_px": float(np.percentile(err, 95, method="nearest")),
            "within_share": float(np.mean(err <= within_px)), "missing_share": float(1 - fin.mean())}


def trial_metrics(t_us, xy, gt_t_us, gt_px, gt_visible, params: EvalParams | None = None, t_start_us=None) -> dict:
    """Every figure of one filter run against the ground truth (see module docstring).

    t_us (C,), xy (C, L, 2) NaN where no estimate; gt_* as :func:`gt_at`.  Returns a JSON-able dict.
    """
    p = params or EvalParams()
    t = np.asarray(t_us, dtype=np.int64)
    xy = np.asarray(xy, dtype=np.float64)
    n_led = xy.shape[1]
    t_start = int(t[0]) if t_start_us is None and len(t) else int(t_start_us or 0)

    def errors(lag_ms):
        g = gt_at(t - 1000 * lag_ms, gt_t_us, gt_px, gt_visible)
        valid = np.all(np.isfinite(g), axis=2)
        e = np.linalg.norm(xy - g, axis=2)
        e[valid & ~np.isfinite(e)] = np.inf
        return e, valid

    lags = {}
    for lag in range(0, p.max_lag_ms + 1):
        e, v = errors(lag)
        lags[lag] = float(np.median(e[v])) if v.any() else np.inf
    best_lag = min(lags, key=lambda k: lags[k])
    e0, v0 = errors(0)
    eb, vb = errors(best_lag)
    gt0 = gt_at(t, gt_t_us, gt_px, gt_visible)
    # --- the paper's criteria
    together_total = together_run = together_vis = 0
    pairs = {}
    for a in range(n_led):
        for b in range(a + 1, n_led):
            d = np.linalg.norm(xy[:, a] - xy[:, b], axis=1)
            dg = np.linalg.norm(gt0[:, a] - gt0[:, b], axis=1)
            m = (d < p.together_px) & ~(dg < 2 * p.together_px)  # NaN true distance (a marker hidden) counts
            pairs[f"{a}-{b}"] = int(m.sum())
            together_total = max(together_total, int(m.sum()))
            together_vis = max(together_vis, int((m & (dg >= 2 * p.together_px)).sum()))  # both markers in view
            together_run = max(together_run, _runs(m))
    never = [l for l in range(n_led) if vb[:, l].any() and not np.any(eb[vb[:, l], l] < p.correct_px)]
    lock_ms, relock_ms, nan_in_view, nan_hidden, nan_after_lock = [], [], 0, 0, 0
    has = np.all(np.isfinite(xy), axis=2)  # (C, L) the filter gave an estimate
    for l in range(n_led):
        ok = vb[:, l] & (eb[:, l] < p.lock_px)
        i = _first_lock(ok, p.lock_cycles)
        lock_ms.append(float((t[i] - t_start) / 1000.0) if i is not None else np.nan)
        # occlusions: runs out of view of >= occlusion_cycles, inside the trial; re-lock counted from the return
        for a, b in _run_bounds(~vb[:, l]):
            if a > 0 and b < len(t) and b - a >= p.occlusion_cycles:
                j = _first_lock(ok[b:], p.lock_cycles)
                relock_ms.append(float((t[b + j] - t[b]) / 1000.0) if j is not None else np.nan)
        nan_in_view += int(np.sum(v0[:, l] & ~has[:, l]))
        nan_hidden += int(np.sum(~v0[:, l] & ~has[:, l]))
        if i is not None:
            nan_after_lock += int(np.sum(~has[i:, l]))
    n_relock = np.isfinite(relock_ms).sum() if relock_ms else 0
    return {
        "cycles": int(len(t)),
        "together_cycles_max_pair": together_total, "together_longest_run": together_run, "together_pairs": pairs,
        "failed": bool(together_total > p.together_cycles),
        "together_cycles_both_visible": together_vis, "failed_both_visible": bool(together_vis > p.together_cycles),
        "never_tracked_markers": never, "never_tracked": bool(never),
        "lag_ms": int(best_lag),
        "error": _stats(e0[v0], p.within_px),
        "error_at_lag": _stats(eb[vb], p.within_px),
        "error_per_marker": [_stats(e0[v0[:, l], l], p.within_px) for l in range(n_led)],
        "lock_ms_per_marker": lock_ms,
        "lock_ms": float(np.max(lock_ms)) if np.all(np.isfinite(lock_ms)) else np.nan,
        "relock_ms": relock_ms, "occlusions": len(relock_ms), "relock_never": int(len(relock_ms) - n_relock),
        # no estimate (NaN, e.g. reported lost): marker-cycles in view, hidden, and after the marker's first lock
        "no_estimate_in_view": nan_in_view, "no_estimate_hidden": nan_hidden, "no_estimate_after_lock": nan_after_lock,
        "in_view_cycles": int(v0.sum()), "hidden_cycles": int((~v0).sum()),
        "visible_share": float(v0.mean()) if v0.size else np.nan,
        "_err0": e0[v0], "_errb": eb[vb],
    }


def add_background_noise(events, rate_hz: float, t0_us: int, t1_us: int, width: int, height: int, rng):
    """events plus uniform background events at ``rate_hz`` per pixel over [t0_us, t1_us), random polarity.

    A cheap stand-in for re-emulating with a noisier sensor (for the real sweep, pass re-emulated
    events to :func:`evaluate_trial`)."""
    rng = np.random.default_rng(rng)
    n = rng.poisson(rate_hz * width * height * (t1_us - t0_us) * 1e-6)
    if n == 0:
        return events
    noise = make_events(rng.integers(t0_us, t1_us, n), rng.integers(0, width, n), rng.integers(0, height, n),
                        rng.integers(0, 2, n))
    allev = np.concatenate([events, noise])
    return allev[np.argsort(allev["t"], kind="stable")]


def evaluate_trial(events, periods_us, t0_us, t1_us, gt_t_us, gt_px, gt_visible, width=240, height=180,
                   methods=METHODS, seed=0, params: TrackerParams | None = None,
                   eval_params: EvalParams | None = None):
    """Run each filter on ``events`` over [t0_us, t1_us) and measure it.  Returns ({method: metrics},
    {method: TrackResult}).  Any event array works (a re-emulated noisier stream for a noise sweep)."""
    iv = transition_intervals(events, width, height)
    metrics, results = {}, {}
    for m in methods:
        tic = time.perf_counter()
        r = run_tracker(events, periods_us, m, params, seed, width, height, t0_us, t1_us, intervals=iv)
        dt = time.perf_counter() - tic
        mm = trial_metrics(r.t_us, r.xy, gt_t_us, gt_px, gt_visible, eval_params, t_start_us=t0_us)
        mm["cycles_per_s"] = len(r.t_us) / dt if dt > 0 else np.nan
        mm["reselections"] = int(r.reselected.sum())
        mm["reported_lost"] = int(r.lost.sum())  # marker-cycles reported lost (TrackerParams.lost_cycles)
        metrics[m], results[m] = mm, r
    return metrics, results


def _pooled(records, key):
    errs = [r[key] for r in records if len(r[key])]
    return np.concatenate(errs) if errs else np.zeros(0)


def summarise(trials, methods=METHODS, within_px=2.0) -> dict:
    """Aggregate trial metrics per method: counts of the paper's criteria (each with its 95 % Wilson interval,
    ``<key>_ci95`` as fractions), pooled per-cycle errors, re-lock times and no-estimate shares."""
    out = {}
    for m in methods:
        recs = [t["methods"][m] for t in trials if m in t["methods"]]
        if not recs:
            continue
        locks = np.array([r["lock_ms"] for r in recs], dtype=np.float64)
        relock = np.array([v for r in recs for v in r["relock_ms"]], dtype=np.float64)
        counts = {k: int(sum(r[k] for r in recs)) for k in ("failed", "failed_both_visible", "never_tracked")}
        in_view, hidden = sum(r["in_view_cycles"] for r in recs), sum(r["hidden_cycles"] for r in recs)
        out[m] = {
            "trials": len(recs),
            **counts,
            **{f"{k}_ci95": list(binomial_ci(v, len(recs))) for k, v in counts.items()},
            "error": _stats(_pooled(recs, "_err0"), within_px),
            "error_at_lag": _stats(_pooled(recs, "_errb"), within_px),
            "lag_ms_median": float(np.median([r["lag_ms"] for r in recs])),
            "lock_ms_median": float(np.nanmedian(locks)) if np.isfinite(locks).any() else np.nan,
            "lock_never": int(np.sum(~np.isfinite(locks))),
            "occlusions": int(relock.size), "relock_never": int(np.sum(~np.isfinite(relock))),
            "relock_ms_median": float(np.nanmedian(relock)) if np.isfinite(relock).any() else np.nan,
            "no_estimate_in_view_share": sum(r["no_estimate_in_view"] for r in recs) / in_view if in_view else np.nan,
            "no_estimate_hidden_share": sum(r["no_estimate_hidden"] for r in recs) / hidden if hidden else np.nan,
            "trials_without_estimate_after_lock": int(sum(r["no_estimate_after_lock"] > 0 for r in recs)),
            "reported_lost": int(sum(r.get("reported_lost", 0) for r in recs)),
            "cycles_per_s_median": float(np.median([r["cycles_per_s"] for r in recs])),
        }
    return out


def _f(v, fmt="{:.2f}"):
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v)


def _count(s, key):
    lo, hi = s[f"{key}_ci95"]
    return f"{s[key]} of {s['trials']} ({100 * lo:.0f}–{100 * hi:.0f} %)"


def markdown_table(summary: dict, title: str = "") -> str:
    """The paper's result (failed / never-tracked trials per filter, with 95 % Wilson intervals) and the
    twin-only figures."""
    lines = [f"**{title}**", ""] if title else []
    lines += ["| filter | failed trials (95 % CI) | failed, both in view | never-tracked trials | "
              "paper (of 40): failed / never | median err px | p95 px | within 2 px | lag ms | median err px at lag | "
              "within 2 px at lag | first lock ms | re-lock ms (never / occlusions) | no estimate: in view / hidden | "
              "cycles/s |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for m, s in summary.items():
        e, el = s["error"], s["error_at_lag"]
        paper = f"{PAPER[m]['failed']} / {PAPER[m]['never']}" if m in PAPER else "–"
        lines.append(
            f"| {NAMES.get(m, m)} | {_count(s, 'failed')} | {_count(s, 'failed_both_visible')} | "
            f"{_count(s, 'never_tracked')} | {paper} | {_f(e['median_px'])} | {_f(e['p95_px'])} | "
            f"{_f(100 * e['within_share'], '{:.1f}')} % | {_f(s['lag_ms_median'], '{:.0f}')} | "
            f"{_f(el['median_px'])} | {_f(100 * el['within_share'], '{:.1f}')} % | {_f(s['lock_ms_median'], '{:.0f}')} | "
            f"{_f(s['relock_ms_median'], '{:.0f}')} ({s['relock_never']} / {s['occlusions']}) | "
            f"{_f(100 * s['no_estimate_in_view_share'], '{:.1f}')} % / {_f(100 * s['no_estimate_hidden_share'], '{:.0f}')} % | "
            f"{_f(s['cycles_per_s_median'], '{:.0f}')} |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------- plots

def plot_trails(path, t_us, results, gt_t_us, gt_px, gt_visible, title=""):
    """x and y of the four markers over time, tracked vs ground truth (as Fig. 12)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = gt_at(t_us, gt_t_us, gt_px, gt_visible)
    ts = (np.asarray(t_us) - t_us[0]) / 1e6
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    colours = ["tab:red", "tab:blue", "tab:green", "tab:orange"]
    styles = {"smp": "-", "pf": ":", "sir": "--", "smp-noresel": "-.", "pf-noresel": (0, (1, 3)),
              "smp-map": (0, (5, 1))}
    for k, ax in enumerate(axes):
        for l in range(g.shape[1]):
            ax.plot(ts, g[:, l, k], color="k", lw=2.5, alpha=0.25, label="ground truth" if l == 0 else None)
            for m, r in results.items():
                ax.plot(ts, r.xy[:, l, k], linestyle=styles.get(m, "-"), color=colours[l % 4], lw=0.9,
                        label=f"{m} LED {l + 1}" if k == 0 else None)
        ax.set_ylabel(f"{'xy'[k]} (px)")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=5, fontsize=7, loc="upper right")
    axes[1].set_xlabel("time in step (s)")
    fig.suptitle(title or "LED trails: tracked (solid SMP, dotted PF) vs ground truth (grey)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_overlays(path, events, results, t_us, gt_t_us, gt_px, gt_visible, width, height, window_us=10_000,
                  n_panels=8, title=""):
    """Event heat maps of the window at sampled cycles with tracked and true LEDs (as Fig. 11)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = np.linspace(0, len(t_us) - 1, n_panels).round().astype(int)
    g = gt_at(t_us, gt_t_us, gt_px, gt_visible)
    cols = 4
    rows = int(np.ceil(n_panels / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.9 * rows), squeeze=False)
    for ax, k in zip(np.ravel(axes), idx):
        tc = int(t_us[k])
        sel = events[(events["t"] >= tc - window_us // 2) & (events["t"] < tc + window_us // 2)]
        heat = np.zeros((height, width))
        np.add.at(heat, (sel["y"].astype(int), sel["x"].astype(int)), 1)
        ax.imshow(np.log1p(heat), cmap="gray", interpolation="nearest")
        ax.plot(g[k, :, 0], g[k, :, 1], "o", mfc="none", mec="lime", ms=11, label="ground truth")
        marks = {"smp": ("*", "yellow", 10), "pf": ("x", "red", 6), "sir": ("+", "cyan", 7),
                 "smp-noresel": ("1", "magenta", 8), "pf-noresel": ("2", "orange", 8), "smp-map": ("^", "white", 5)}
        for m, r in results.items():
            mk, c, ms = marks.get(m, ("+", "cyan", 6))
            ax.plot(r.xy[k, :, 0], r.xy[k, :, 1], mk, color=c, ms=ms, label=m)
        ax.set_title(f"t = {(tc - t_us[0]) / 1e3:.0f} ms", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    np.ravel(axes)[0].legend(fontsize=6, loc="lower left")
    fig.suptitle(title or "events of the 10 ms window; yellow star: SMP, red cross: general PF, green: ground truth")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------- episodes

def sync_figures(ep, led_step, sigma_ms, rng, period_error_us=0.0):
    """Eq. (1) with by-eye boundaries: map the LED step onto each object-only step and measure the cost."""
    from evgrasp.tracking import sync

    T = ep.motion_period_us
    if T is None:
        return None
    T_us = T + period_error_us
    steps = ep.steps
    picked = sync.pick_boundaries(steps, sigma_ms, rng)
    n, win = sync.aligned_windows(picked[:, 1], T_us, int(picked[:, 1].max()))
    i = [s.name for s in steps].index(led_step.name)
    gt_t, pose = ep.gt("t_us"), ep.gt("cam_pose")
    pts = ep.scene(f"led_world/{led_step.leds}")
    out = {}
    for j, s in enumerate(steps):
        if s.leds is not None:
            continue
        t_src = np.arange(win[i][0], win[i][1], 1000)
        off = sync.step_offset_us(n, i, j, T_us)
        t_dst = t_src + off
        inside = float(np.mean((t_src >= led_step.t_start_us) & (t_src < led_step.t_end_us)
                               & (t_dst >= s.t_start_us) & (t_dst < s.t_end_us)))
        f = sync.misalignment(t_src, t_dst, gt_t, pose, ep.K, pts)
        f["window_inside_steps_share"] = inside
        f["boundary_pick_error_ms"] = float(np.abs(picked - [[x.t_start_us, x.t_end_us] for x in steps]).max() / 1e3)
        out[s.name] = f
    return out


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items() if not str(k).startswith("_")}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def _episode_trials(files, max_trials, pick_sigma_ms, rng, period_error_us=0.0):
    """Yield one trial source per LED step of each episode file (via evgrasp.io)."""
    from evgrasp.io import EpisodeFile

    n = 0
    for path in files:
        with EpisodeFile(path) as ep:
            periods = ep.scene("led_period_us")
            gt = (ep.gt("t_us"), ep.gt("led_px"), ep.gt("led_visible"))
            for step in ep.steps:
                if step.leds is None or n >= max_trials:
                    continue
                n += 1
                yield {"trial": f"{path.stem}:{step.name}", "tag": f"{path.stem}_{step.name}", "episode": str(path),
                       "step": step.name, "leds": step.leds, "lighting": step.lighting,
                       "events": ep.events(step.t_start_us, step.t_end_us), "periods_us": periods,
                       "t0_us": step.t_start_us, "t1_us": step.t_end_us, "gt": gt, "width": ep.width,
                       "height": ep.height, "sync": sync_figures(ep, step, pick_sigma_ms, rng, period_error_us)}


def _synthetic_trials(n, seed):
    """Yield ``n`` rendering-free trials (evgrasp.tracking.synth.synthetic_trial)."""
    from evgrasp.tracking.synth import synthetic_trial

    for i in range(n):
        tr = synthetic_trial(np.random.default_rng([seed, i]))
        yield {"trial": f"synthetic:{i}", "tag": f"synthetic_{i}", "episode": None, "step": None, "leds": None,
               "lighting": "synthetic", "events": tr["events"], "periods_us": tr["periods_us"], "t0_us": 0,
               "t1_us": int(tr["gt_t_us"][-1]) + 1000, "gt": (tr["gt_t_us"], tr["gt_px"], tr["gt_visible"]),
               "width": 240, "height": 180, "sync": None, "info": tr["info"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evgrasp.tracking.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("episodes", nargs="?", default=None, help="folder of episode files (*.h5, searched recursively)")
    ap.add_argument("--out", default="runs/tracking_eval", help="output folder")
    ap.add_argument("--trials", type=int, default=40, help="at most this many LED steps (2 per episode)")
    ap.add_argument("--synthetic", type=int, default=0, metavar="N",
                    help="instead of episodes, N rendering-free trials (synth.synthetic_trial)")
    ap.add_argument("--noise-hz", default="0", help="comma-separated added background noise rates per pixel (Hz)")
    ap.add_argument("--seed", type=int, default=0, help="filter seed (and noise/boundary-pick seed)")
    ap.add_argument("--plots", type=int, default=2, help="trials that get trail and overlay plots")
    ap.add_argument("--pick-sigma-ms", type=float, default=20.0, help="by-eye step-boundary error σ (ms)")
    ap.add_argument("--methods", default=",".join(METHODS),
                    help=f"comma-separated filters to compare, of {','.join(METHODS)} (docs/tracking.md)")
    ap.add_argument("--min-evidence-frac", type=float, default=0.0,
                    help="TrackerParams.min_evidence_frac for every filter (0 = the paper's filters)")
    ap.add_argument("--lost-cycles", type=int, default=0, metavar="K",
                    help="TrackerParams.lost_cycles: report a marker lost (NaN) after K cycles below Th_l (0 = off)")
    ap.add_argument("--period-error-us", type=float, default=0.0,
                    help="error of the motion period used by eq. (1) against the arm's true one (µs)")
    ap.add_argument("--overwrite", action="store_true", help="replace an earlier run's results in --out")
    args = ap.parse_args(argv)
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        ap.error(f"--methods: unknown {unknown or 'empty list'}; choose from {','.join(METHODS)}")
    try:
        tracker = TrackerParams(min_evidence_frac=args.min_evidence_frac, lost_cycles=args.lost_cycles)
    except ValueError as exc:
        ap.error(str(exc))
    if args.trials < 1 or args.synthetic < 0 or args.plots < 0:
        ap.error(f"--trials must be at least 1 and --synthetic, --plots at least 0; got {args.trials}, "
                 f"{args.synthetic}, {args.plots}")
    if not (np.isfinite(args.pick_sigma_ms) and args.pick_sigma_ms >= 0 and np.isfinite(args.period_error_us)):
        ap.error(f"--pick-sigma-ms must be a finite number >= 0 and --period-error-us finite; got {args.pick_sigma_ms}, "
                 f"{args.period_error_us}")
    try:
        noise_levels = [float(v) for v in args.noise_hz.split(",")]
    except ValueError:
        ap.error(f"--noise-hz takes comma-separated rates in Hz, e.g. 0,20,100; got {args.noise_hz!r}")
    if not all(np.isfinite(v) and v >= 0 for v in noise_levels):
        ap.error(f"--noise-hz rates must be finite and >= 0, got {args.noise_hz!r}")
    check_not_replacing(Path(args.out) / "results.json", args.overwrite)
    rng = np.random.default_rng(args.seed)
    if args.synthetic > 0:
        files, sources, what = [], _synthetic_trials(args.synthetic, args.seed), f"{args.synthetic} synthetic trials"
    else:
        if args.episodes is None:
            ap.error("give an EPISODES folder or --synthetic N")
        files = sorted(p for p in Path(args.episodes).rglob("*.h5"))
        if not files:
            ap.error(f"no *.h5 episode files under {args.episodes}; pass a folder written by generate.py")
        sources, what = _episode_trials(files, args.trials, args.pick_sigma_ms, rng, args.period_error_us), \
            f"{len(files)} episode files"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    trials, plotted = [], 0
    for src in sources:
        gt_t, gt_px, gt_vis = src["gt"]
        for noise in noise_levels:
            ev = src["events"]
            if noise > 0:
                ev = add_background_noise(ev, noise, src["t0_us"], src["t1_us"], src["width"], src["height"], rng)
            metrics, results = evaluate_trial(ev, src["periods_us"], src["t0_us"], src["t1_us"], gt_t, gt_px, gt_vis,
                                              src["width"], src["height"], methods, args.seed, tracker)
            rec = {k: src.get(k) for k in ("trial", "episode", "step", "leds", "lighting", "sync", "info")}
            rec.update(noise_hz=noise, events=int(len(ev)), methods=metrics)
            trials.append(rec)
            print(f"{src['trial']} noise {noise:g} Hz: " + ", ".join(
                f"{m}: failed={v['failed']} never={v['never_tracked']} median={v['error']['median_px']:.2f}px "
                f"lag={v['lag_ms']}ms {v['cycles_per_s']:.0f} cyc/s" for m, v in metrics.items()), flush=True)
            if noise == noise_levels[0] and plotted < args.plots:
                t_us = results[methods[0]].t_us
                plot_trails(out / f"trails_{src['tag']}.png", t_us, results, gt_t, gt_px, gt_vis,
                            title=f"{src['tag']}: x and y trails ({', '.join(methods)}; grey ground truth)")
                plot_overlays(out / f"overlay_{src['tag']}.png", ev, results, t_us, gt_t, gt_px, gt_vis,
                              src["width"], src["height"],
                              title=f"{src['tag']}: tracked ({', '.join(methods)}) and true (green) LEDs")
                plotted += 1
    report = {"params": {"tracker": dataclasses.asdict(tracker), "eval": dataclasses.asdict(EvalParams()),
                         "pick_sigma_ms": args.pick_sigma_ms, "seed": args.seed, "source": what},
              "paper": PAPER, "groups": {}, "trials": trials}
    n_trials = len(trials) // len(noise_levels)
    md = [f"# Tracking comparison: {n_trials} trials from {what}", ""]
    for noise in noise_levels:
        for light in sorted({t["lighting"] for t in trials}) + ["all"]:
            sel = [t for t in trials if t["noise_hz"] == noise and (light == "all" or t["lighting"] == light)]
            if not sel or (light == "all" and len({t["lighting"] for t in trials}) == 1):
                continue
            s = summarise(sel, methods)
            key = f"noise={noise:g}Hz,lighting={light}"
            report["groups"][key] = s
            md.append(markdown_table(s, f"added noise {noise:g} Hz/pixel, lighting {light} ({len(sel)} trials)"))
    syncs = [t["sync"] for t in trials if t.get("sync") and t["noise_hz"] == noise_levels[0]]
    if syncs:
        agg = {}
        for k in ("px_median", "px_p95", "ms_best", "window_inside_steps_share"):
            vals = [v[k] for s in syncs for v in s.values()]
            agg[k] = {"median": float(np.median(vals)), "max": float(np.max(np.abs(vals)))}
        report["sync_summary"] = agg
        md.append(f"**Synchronisation (eq. 1), by-eye boundaries σ = {args.pick_sigma_ms:g} ms, period error "
                  f"{args.period_error_us:g} µs**: LED-step "
                  f"annotation vs the object-step frame, median {agg['px_median']['median']:.2f} px "
                  f"(p95 median {agg['px_p95']['median']:.2f} px), time offset median {agg['ms_best']['median']:.0f} ms "
                  f"(max |·| {agg['ms_best']['max']:.0f} ms), aligned windows inside their steps "
                  f"{100 * agg['window_inside_steps_share']['median']:.0f} % (median).\n")
    write_text_atomic(out / "table.md", "\n".join(md))
    write_json_atomic(out / "results.json", _clean(report), indent=1)  # last: its presence says the run finished
    print("\n".join(md))
    print(f"wrote {out / 'results.json'}, {out / 'table.md'} and plots")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
