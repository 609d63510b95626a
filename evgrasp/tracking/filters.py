"""The spatiotemporal mixed particle (SMP) filter (Section III-C, Algorithm 1), the general particle
filter it is compared with, a bootstrap (SIR) particle filter and the ablations of SMP's parts.

Each 1 ms cycle k looks at the transition intervals of the window [t_k - window, t_k); the
per-pixel evidence is kept incrementally as the window slides (intervals and events enter at
the front and leave at the back).  Per marker l, each cycle:
  random walk x ~ N(x_{k-1}, σ² I)                                    (Algorithm 1)
  ET at each particle's pixel (eq. 8; 0 where the pixel has < 3 events)
  reselection if Σ ET < Th_l (eq. 9): particles redrawn where ET_l is, weights 1/N_s   [reselect]
  ET normalised; μT, ΣT = ET-weighted mean and covariance of the particles (or of the whole ET_l map)
  ES = N(x | μT, ΣT) normalised (eq. 10)                                               [spatial]
  w ← w·(ET + α·ES) (eq. 6; w ← w·ET without the spatial term), normalised
  resampling if N_eff = 1/Σw² < Th_eff·N_s (eq. 11), or every cycle                    [resample]
  estimate = Σ w x.
The bracketed switches are the fields of :class:`FilterMethod`; ``METHODS`` names the combinations.
The random-walk steps come from a table of standard normals drawn once per run (see run_tracker).
"""
from __future__ import annotations

import dataclasses

import numba
import numpy as np

from evgrasp.events import check_events
from evgrasp.markers import check_periods
from evgrasp.tracking.evidence import TRIANGLE_HALF_BASE_SIGMA, _slide, _window_state
from evgrasp.tracking.intervals import _is_sorted, transition_intervals

__all__ = ["FilterMethod", "METHODS", "filter_method", "TrackerParams", "TrackResult", "track", "run_tracker"]

_NORMAL_TABLE = 1 << 18  # standard normals for the random walk (2 MiB)
_SPATIAL = ("off", "particles", "map")
_RESAMPLE = ("neff", "always")


@dataclasses.dataclass(frozen=True)
class FilterMethod:
    """Which parts of Algorithm 1 a filter runs (docs/tracking.md, "Methods").

    spatial: "particles" — eq. (10) with μT, ΣT the ET-weighted mean and covariance of the particle positions
      (the reading "smp" uses); "map" — μT, ΣT of the image-wide ET_l map (every pixel weighted by its
      evidence); "off" — no spatial term, w ← w·ET.
    reselect: eq. (9), redraw the set where ET_l is when Σ_j ET_j < Th_l.
    resample: "neff" — systematic resampling when N_eff < Th_eff·N_s (eq. 11); "always" — every cycle (SIR)."""

    spatial: str = "particles"
    reselect: bool = True
    resample: str = "neff"

    def __post_init__(self):
        if self.spatial not in _SPATIAL:
            raise ValueError(f"spatial must be one of {_SPATIAL}, got {self.spatial!r}")
        if not isinstance(self.reselect, bool):
            raise ValueError(f"reselect must be True or False, got {self.reselect!r}")
        if self.resample not in _RESAMPLE:
            raise ValueError(f"resample must be one of {_RESAMPLE}, got {self.resample!r}")


METHODS = {
    "smp": FilterMethod("particles", True, "neff"),  # Algorithm 1 as read in docs/tracking.md
    "pf": FilterMethod("off", True, "neff"),  # the general particle filter: Algorithm 1 without eq. (10)
    "sir": FilterMethod("off", False, "always"),  # a bootstrap particle filter
    "smp-noresel": FilterMethod("particles", False, "neff"),  # ablation: SMP without eq. (9)
    "pf-noresel": FilterMethod("off", False, "neff"),  # ablation: neither eq. (9) nor eq. (10)
    "smp-map": FilterMethod("map", True, "neff"),  # the other reading of eq. (10)
}


def filter_method(method) -> FilterMethod:
    """The FilterMethod of a name in METHODS (or a FilterMethod itself)."""
    if isinstance(method, FilterMethod):
        return method
    if method not in METHODS:
        raise ValueError(f"method must be one of {tuple(METHODS)} or a FilterMethod, got {method!r}")
    return METHODS[method]


@dataclasses.dataclass(frozen=True)
class TrackerParams:
    """Tracker constants.  Paper values: n_particles, window_ms, step_ms, min_events (Section III-C,
    Algorithm 1).  The paper gives no value for the others; the choices are explained per field."""

    n_particles: int = 1000  # N_s per marker (Section III-C)
    window_ms: float = 10.0  # sliding window (Section III-C)
    step_ms: float = 1.0  # sliding step = one cycle (Section III-C)
    min_events: int = 3  # pixels with fewer raw events in the window get no evidence (Algorithm 1)
    # Random-walk σ per cycle: the paper bounds marker motion to < 1 px/ms, i.e. < 1 px per cycle.
    walk_sigma_px: float = 1.0
    # σ_l = sigma_frac·T_l.  2.5 % keeps the four default triangles (base 5σ, Fig. 7) disjoint:
    # 3000±188, 3800±238, 4400±275, 5000±313 µs; the twin's blink intervals fall within ±5 % (issue 3).
    sigma_frac: float = 0.025
    # Th_l (eq. 9) = reselect_frac · N_s · (triangle peak of marker l): reselect when the particles' mean
    # evidence is below a tenth of one interval exactly at the period.  A locked set sees several per particle.
    reselect_frac: float = 0.1
    alpha: float = 1.0  # α of eq. (6): ET and ES are each normalised to sum 1, so 1 weighs them equally
    th_eff: float = 0.5  # Th_eff of eq. (11): resample when N_eff < N_s/2, the usual choice
    # Added to ΣT's diagonal (px²): the variance of a position uniform within one pixel, so a set that
    # sits on a single pixel still has a proper Gaussian in eq. (10).
    spatial_reg_px2: float = 1.0 / 12.0
    # Not in the paper (0 = the paper's filter, which always reports): report NaN for a cycle whose particles'
    # mean evidence, after reselection, is below this many intervals at the triangle peak.  A hidden marker's
    # set otherwise sits on stray intervals, often on another marker (a "tracked together" failure).
    min_evidence_frac: float = 0.0
    # Not in the paper (0 = off): report a marker as lost (NaN) once its particles' evidence at their predicted
    # positions, before any reselection, has been below Th_l (eq. 9) for this many consecutive cycles, until it
    # is above Th_l again.  The filter still runs.
    lost_cycles: int = 0

    def __post_init__(self):
        if int(self.n_particles) < 1:
            raise ValueError(f"n_particles must be >= 1, got {self.n_particles}")
        if not (self.window_ms > 0 and self.step_ms > 0):
            raise ValueError(f"window_ms and step_ms must be positive, got {self.window_ms}, {self.step_ms}")
        if self.step_ms > self.window_ms:
            raise ValueError(f"step_ms ({self.step_ms}) must not exceed window_ms ({self.window_ms})")
        if int(self.min_events) < 0:
            raise ValueError(f"min_events must be >= 0, got {self.min_events}")
        if not (self.walk_sigma_px >= 0 and self.sigma_frac > 0 and self.reselect_frac >= 0):
            raise ValueError("walk_sigma_px must be >= 0, sigma_frac > 0 and reselect_frac >= 0")
        if self.alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha}")
        if not 0.0 <= self.th_eff <= 1.0:
            raise ValueError(f"th_eff must be in [0, 1], got {self.th_eff}")
        if not 0 <= self.min_evidence_frac < float("inf"):
            raise ValueError(f"min_evidence_frac must be a finite number >= 0, got {self.min_evidence_frac}")
        if int(self.lost_cycles) < 0:
            raise ValueError(f"lost_cycles must be >= 0 (0 = off), got {self.lost_cycles}")
        if self.spatial_reg_px2 <= 0:
            raise ValueError(f"spatial_reg_px2 must be > 0, got {self.spatial_reg_px2}")

    def sigmas_us(self, periods_us) -> np.ndarray:
        """σ_l of each marker's interval distribution (eq. 8), µs."""
        return self.sigma_frac * np.asarray(periods_us, dtype=np.float64)

    def peak_evidence(self, periods_us) -> np.ndarray:
        """ET of one interval exactly at the period (the triangle's height), per µs."""
        return 1.0 / (TRIANGLE_HALF_BASE_SIGMA * self.sigmas_us(periods_us))

    def reselect_thresholds(self, periods_us) -> np.ndarray:
        """Th_l of eq. (9), in ET units (per µs)."""
        return self.reselect_frac * self.n_particles * self.peak_evidence(periods_us)


@dataclasses.dataclass(frozen=True)
class TrackResult:
    """Per-cycle output.  t_us (K,) int64: the time the cycle's evidence represents (see :func:`run_tracker`);
    xy (K, L, 2) float64 pixels, NaN where no
    estimate; reselected (K, L) bool; n_eff (K, L) before any resampling; evidence (K, L) Σ ET over
    the particles (per µs, after reselection); lost (K, L) bool: reported lost by ``lost_cycles``.
    method: the name given (or the FilterMethod's repr)."""

    t_us: np.ndarray
    xy: np.ndarray
    reselected: np.ndarray
    n_eff: np.ndarray
    evidence: np.ndarray
    lost: np.ndarray
    method: str


@numba.njit(cache=True, inline="always")
def _pix_evidence(x, y, l, etm, n_led, width, height):
    """ET_l at the pixel containing (x, y) (pixel centres at integers); 0 outside the image."""
    xf = x + 0.5
    yf = y + 0.5
    if not (xf >= 0.0 and yf >= 0.0 and xf < width and yf < height):
        return 0.0
    return etm[(int(yf) * width + int(xf)) * n_led + l]


@numba.njit(cache=True)
def _systematic(w, n_out, u0):
    """Indices of a systematic resample of weights w (sum > 0), n_out draws, offset u0 in [0, 1)."""
    total = 0.0
    for i in range(w.shape[0]):
        total += w[i]
    idx = np.empty(n_out, np.int64)
    step = total / n_out
    u = u0 * step
    c = w[0]
    i = 0
    for j in range(n_out):
        while u > c and i < w.shape[0] - 1:
            i += 1
            c += w[i]
        idx[j] = i
        u += step
    return idx


@numba.njit(cache=True)
def _map_moments(active, n_active, etm, n_led, width, out):
    """out[l] = Σ ET_l over the image and the ET_l-weighted sums of pixel centres x, y, x², y², xy, for every
    marker at once ("map" reading of eq. 10).  out: (L, 6) float64, overwritten."""
    out[:] = 0.0
    for a in range(n_active):
        p = active[a]
        x = np.float64(p % width)
        y = np.float64(p // width)
        for l in range(n_led):
            v = etm[p * n_led + l]
            out[l, 0] += v
            out[l, 1] += v * x
            out[l, 2] += v * y
            out[l, 3] += v * x * x
            out[l, 4] += v * y * y
            out[l, 5] += v * x * y


# Reassociation lets LLVM vectorise the sums; no 'nnan'/'ninf', the NaN outputs and checks stay exact.
@numba.njit(cache=True, fastmath={"reassoc", "contract", "arcp", "nsz"})
def _run(iv_t, iv_pix, iv_dt, ev_t, ev_pix, t_ends, window_us, width, height, mus, sigmas, th, min_ev, sigma_walk,
         alpha, spatial_mode, reselect, th_eff, lost_cycles, min_events, reg, px, py, w, rng, normals, out_xy,
         out_resel, out_neff, out_evsum, out_lost):
    """spatial_mode: 0 off, 1 particles, 2 map (FilterMethod.spatial); th_eff = inf resamples every cycle."""
    n_led, n_part = px.shape
    use_spatial = spatial_mode != 0
    low_run = np.zeros(n_led, np.int64)  # consecutive cycles with the set's predicted evidence below Th_l
    mom = np.zeros((n_led, 6))  # the ET maps' moments, spatial_mode 2
    n_pix = width * height
    n_tab = normals.shape[0]
    et, etm, count_ev, count_iv, active, where, ptr = _window_state(n_pix, n_led)
    e = np.empty(n_part)
    es = np.empty(n_part)
    nx = np.empty(n_part)
    ny = np.empty(n_part)
    cand = np.empty(n_pix)
    for k in range(t_ends.shape[0]):
        te = t_ends[k]
        _slide(te, te - window_us, iv_t, iv_pix, iv_dt, ev_t, ev_pix, mus, sigmas, min_events, et, etm, count_ev,
               count_iv, active, where, ptr)
        n_active = ptr[4]
        if spatial_mode == 2:
            _map_moments(active, n_active, etm, n_led, width, mom)
        # --- per marker
        for l in range(n_led):
            xl = px[l]
            yl = py[l]
            wl = w[l]
            s = 0.0
            sx = sy = sxx = syy = sxy = 0.0  # ET-weighted moments, for eq. (10)
            o = rng.integers(0, n_tab - 2 * n_part)  # this set's block of the normal table
            for j in range(n_part):  # random walk + temporal evidence
                x = xl[j] + sigma_walk * normals[o + 2 * j]
                y = yl[j] + sigma_walk * normals[o + 2 * j + 1]
                xl[j] = x
                yl[j] = y
                v = _pix_evidence(x, y, l, etm, n_led, width, height)
                e[j] = v
                s += v
                sx += v * x
                sy += v * y
                sxx += v * x * x
                syy += v * y * y
                sxy += v * x * y
            if lost_cycles > 0:  # TrackerParams.lost_cycles, judged before any reselection
                low_run[l] = low_run[l] + 1 if s < th[l] else 0
                out_lost[k, l] = low_run[l] >= lost_cycles
            if reselect and s < th[l]:  # reselection (eq. 9)
                z = 0.0
                for a in range(n_active):
                    p = active[a]
                    v = etm[p * n_led + l]
                    cand[a] = v
                    z += v
                if z > 0.0:
                    idx = _systematic(cand[:n_active], n_part, rng.random())
                    s = 0.0
                    sx = sy = sxx = syy = sxy = 0.0
                    for j in range(n_part):
                        p = active[idx[j]]
                        x = (p % width) + rng.random() - 0.5
                        y = (p // width) + rng.random() - 0.5
                        xl[j] = x
                        yl[j] = y
                        v = cand[idx[j]]
                        e[j] = v
                        s += v
                        sx += v * x
                        sy += v * y
                        sxx += v * x * x
                        syy += v * y * y
                        sxy += v * x * y
                        wl[j] = 1.0 / n_part
                    out_resel[k, l] = True
            out_evsum[k, l] = s
            if s <= 0.0:  # no evidence anywhere for this marker: keep the set, no estimate
                out_xy[k, l, 0] = np.nan
                out_xy[k, l, 1] = np.nan
                out_neff[k, l] = np.nan
                continue
            weak = s < min_ev[l]  # reported as NaN, the filter still runs
            inv_s = 1.0 / s
            scale = 0.0
            if use_spatial:  # eq. (10): Gaussian of the ET-weighted particle (or map) mean and covariance
                inv_m = inv_s
                if spatial_mode == 2:  # moments of the whole ET_l map; its total is > 0 since s > 0
                    sx, sy, sxx, syy, sxy = mom[l, 1], mom[l, 2], mom[l, 3], mom[l, 4], mom[l, 5]
                    inv_m = 1.0 / mom[l, 0]
                mx = sx * inv_m
                my = sy * inv_m
                cxx = max(sxx * inv_m - mx * mx, 0.0) + reg
                cyy = max(syy * inv_m - my * my, 0.0) + reg
                cxy = sxy * inv_m - mx * my
                det = cxx * cyy - cxy * cxy
                if det < reg * reg:  # rounding made the covariance (nearly) singular: drop the correlation
                    cxy = 0.0
                    det = cxx * cyy
                ixx = -0.5 * cyy / det
                iyy = -0.5 * cxx / det
                ixy = cxy / det  # -0.5 * 2 * (-cxy / det)
                ses = 0.0
                for j in range(n_part):
                    dx = xl[j] - mx
                    dy = yl[j] - my
                    # float32 exp: twice as fast, and ES is normalised right after
                    g = np.float64(np.exp(np.float32(ixx * dx * dx + ixy * dx * dy + iyy * dy * dy)))
                    es[j] = g
                    ses += g
                if ses > 0.0:
                    scale = alpha / ses
            sw = sw2 = swx = swy = 0.0
            for j in range(n_part):  # eq. (6): w <- w (ET + alpha ES), ET and ES each normalised
                g = e[j] * inv_s
                if use_spatial:
                    g += scale * es[j]
                es[j] = g
                v = wl[j] * g
                wl[j] = v
                sw += v
                sw2 += v * v
                swx += v * xl[j]
                swy += v * yl[j]
            if not (sw > 0.0 and sw < np.inf):  # evidence only where the old weights were 0: restart
                sw = sw2 = swx = swy = 0.0
                for j in range(n_part):
                    v = es[j]
                    wl[j] = v
                    sw += v
                    sw2 += v * v
                    swx += v * xl[j]
                    swy += v * yl[j]
            neff = sw * sw / sw2  # eq. (11) on the normalised weights
            out_neff[k, l] = neff
            if neff < th_eff * n_part:  # conditional resampling (eq. 11)
                idx = _systematic(wl, n_part, rng.random())
                for j in range(n_part):
                    nx[j] = xl[idx[j]]
                    ny[j] = yl[idx[j]]
                ex = ey = 0.0
                for j in range(n_part):
                    xl[j] = nx[j]
                    yl[j] = ny[j]
                    ex += nx[j]
                    ey += ny[j]
                    wl[j] = 1.0 / n_part
                out_xy[k, l, 0] = ex / n_part
                out_xy[k, l, 1] = ey / n_part
            else:
                inv = 1.0 / sw
                for j in range(n_part):
                    wl[j] *= inv
                out_xy[k, l, 0] = swx * inv
                out_xy[k, l, 1] = swy * inv
            if weak or out_lost[k, l]:
                out_xy[k, l, 0] = np.nan
                out_xy[k, l, 1] = np.nan


def run_tracker(events, periods_us, method="smp", params=None, seed=0, width=240, height=180, t0_us=None,
                t1_us=None, intervals=None) -> TrackResult:
    """Track the markers over [t0_us, t1_us) (default: the span of ``events``); see module docstring.

    events: EVENT_DTYPE sorted by t.  periods_us: (L,) blink periods, one particle set per marker.
    method: a name in METHODS ("smp", "pf", "sir", "smp-noresel", "pf-noresel", "smp-map") or a FilterMethod.
    intervals: precomputed ``transition_intervals(events, width, height)`` (computed if None).
    seed: int or numpy Generator.  Cycle k covers [t0 + k·step, t0 + k·step + window).  Its t_us is the
    window centre minus half the mean blink period: an interval stamped at t needs the marker on the pixel at
    both t - Δ and t, so the window's evidence is centred half a period before the window's centre.
    """
    flags = filter_method(method)
    params = TrackerParams() if params is None else params
    if not isinstance(params, TrackerParams):
        raise ValueError("params must be a TrackerParams (or None for the paper's values)")
    periods = np.asarray(check_periods(periods_us), dtype=np.float64)
    check_events(events, width, height)
    if len(events) > 1 and not _is_sorted(events["t"]):
        events = events[np.argsort(events["t"], kind="stable")]
    rng = np.random.default_rng(seed)
    window_us = int(round(params.window_ms * 1000))
    step_us = int(round(params.step_ms * 1000))
    if len(events) == 0 and (t0_us is None or t1_us is None):
        t0_us = 0 if t0_us is None else t0_us
        t1_us = t0_us if t1_us is None else t1_us
    t0 = int(events["t"][0]) if t0_us is None else int(t0_us)
    t1 = int(events["t"][-1]) + 1 if t1_us is None else int(t1_us)
    n_cycles = max(0, (t1 - t0 - window_us) // step_us + 1)
    t_ends = t0 + window_us + step_us * np.arange(n_cycles, dtype=np.int64)
    if intervals is None:
        intervals = transition_intervals(events, width, height)
    ev = events[(events["t"] >= t0) & (events["t"] < t1)]
    iv = intervals[(intervals["t"] >= t0) & (intervals["t"] < t1)]
    n_led, n_part = len(periods), int(params.n_particles)
    out_xy = np.full((n_cycles, n_led, 2), np.nan)
    out_resel = np.zeros((n_cycles, n_led), bool)
    out_neff = np.full((n_cycles, n_led), np.nan)
    out_evsum = np.zeros((n_cycles, n_led))
    out_lost = np.zeros((n_cycles, n_led), bool)
    # Initial particles: uniform over the image (nothing is known), weights 1/N_s.
    px = rng.uniform(-0.5, width - 0.5, (n_led, n_part))
    py = rng.uniform(-0.5, height - 0.5, (n_led, n_part))
    w = np.full((n_led, n_part), 1.0 / n_part)
    # Random-walk steps are read from a table of standard normals drawn once from the Generator, each set and
    # cycle at its own random offset: within a cycle every particle gets its own draw, and two cycles share a
    # draw only if their offsets coincide (1 in ~250 000).  Drawing 8000 normals per cycle would take half
    # the cycle's time.
    normals = rng.standard_normal(max(_NORMAL_TABLE, 4 * n_part))
    _run(np.ascontiguousarray(iv["t"]), iv["y"].astype(np.int64) * width + iv["x"],
         np.ascontiguousarray(iv["dt_us"]).astype(np.float64), np.ascontiguousarray(ev["t"]),
         ev["y"].astype(np.int64) * width + ev["x"], t_ends, float(window_us), int(width), int(height), periods,
         params.sigmas_us(periods), params.reselect_thresholds(periods),
         params.min_evidence_frac * n_part * params.peak_evidence(periods), float(params.walk_sigma_px),
         float(params.alpha), _SPATIAL.index(flags.spatial), flags.reselect,
         np.inf if flags.resample == "always" else float(params.th_eff), int(params.lost_cycles),
         int(params.min_events), float(params.spatial_reg_px2), px, py, w, rng, normals, out_xy, out_resel, out_neff,
         out_evsum, out_lost)
    t_rep = t_ends - window_us // 2 - int(round(periods.mean() / 2))
    return TrackResult(t_us=t_rep, xy=out_xy, reselected=out_resel, n_eff=out_neff, evidence=out_evsum,
                       lost=out_lost, method=method if isinstance(method, str) else repr(flags))


def track(events, periods_us, method="smp", params=None, seed=0, width=240, height=180, t0_us=None, t1_us=None):
    """Track the LED markers (Algorithm 1).

    Returns t_us (K,) int64 cycle times (window centre less half the mean period) and xy (K, L, 2) float64
    pixels, NaN where the filter has no estimate.  See :func:`run_tracker`."""
    r = run_tracker(events, periods_us, method, params, seed, width, height, t0_us, t1_us)
    return r.t_us, r.xy
