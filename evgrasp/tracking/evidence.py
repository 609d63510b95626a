"""Temporal evidence (Section III-C, eq. 8, Fig. 7).

Each interval Δ at pixel i contributes N(Δ | μ_l, σ_l²) to marker l's evidence at i.
The narrow Gaussian is replaced by the isosceles triangle of base 5σ (Fig. 7) and unit
area: height 2 / (5σ) = 0.4/σ (the Gaussian's peak is 0.399/σ), zero for |Δ - μ| ≥ 2.5σ.
Pixels with fewer than ``min_events`` raw events in the window get no evidence (Algorithm 1).
Units: evidence is a density per µs, summed over the pixel's intervals.
"""
from __future__ import annotations

import numba
import numpy as np

__all__ = ["TRIANGLE_HALF_BASE_SIGMA", "triangle_pdf", "evidence_matrix", "sliding_evidence"]

TRIANGLE_HALF_BASE_SIGMA = 2.5  # Fig. 7: base of 5 sigma


@numba.njit(cache=True, inline="always")
def _tri(dt, mu, sigma):
    half = TRIANGLE_HALF_BASE_SIGMA * sigma
    d = abs(dt - mu)
    if d >= half:
        return 0.0
    return (1.0 / half) * (1.0 - d / half)


def triangle_pdf(dt_us, mu_us, sigma_us) -> np.ndarray:
    """The triangle approximation of N(Δ | μ, σ²) (Fig. 7), per µs; broadcasts."""
    dt = np.asarray(dt_us, dtype=np.float64)
    half = TRIANGLE_HALF_BASE_SIGMA * np.asarray(sigma_us, dtype=np.float64)
    return np.clip(1.0 - np.abs(dt - mu_us) / half, 0.0, None) / half


def evidence_matrix(intervals, events, t0_us, t1_us, periods_us, sigmas_us, width, height, min_events=3):
    """ET of every marker for the window [t0_us, t1_us) (eq. 8), computed in one go (no sliding).

    intervals: INTERVAL_DTYPE; events: EVENT_DTYPE (for the per-pixel event count).
    Returns (L, height, width) float64, per µs.
    """
    iv = intervals[(intervals["t"] >= t0_us) & (intervals["t"] < t1_us)]
    ev = events[(events["t"] >= t0_us) & (events["t"] < t1_us)]
    count = np.zeros((height, width), np.int64)
    np.add.at(count, (ev["y"].astype(np.int64), ev["x"].astype(np.int64)), 1)
    out = np.zeros((len(periods_us), height, width))
    for l, (mu, sg) in enumerate(zip(periods_us, sigmas_us)):
        np.add.at(out[l], (iv["y"].astype(np.int64), iv["x"].astype(np.int64)), triangle_pdf(iv["dt_us"], mu, sg))
    out[:, count < min_events] = 0.0
    return out


# --- the sliding window, incremental (used by the filters every cycle) -------------------------------

@numba.njit(cache=True)
def _window_state(n_pix, n_led):
    et = np.zeros((n_pix, n_led))  # Σ triangle over the pixel's intervals in the window
    etm = np.zeros(n_pix * n_led)  # et where the pixel has >= min_events events in the window, else 0
    count_ev = np.zeros(n_pix, np.int32)
    count_iv = np.zeros(n_pix, np.int32)
    active = np.empty(n_pix, np.int64)  # pixels holding at least one interval, unordered
    where = np.full(n_pix, -1, np.int64)  # position of a pixel in `active`
    ptr = np.zeros(5, np.int64)  # iv_lo, iv_hi, ev_lo, ev_hi, n_active
    return et, etm, count_ev, count_iv, active, where, ptr


@numba.njit(cache=True, inline="always")
def _refresh(p, et, etm, count_ev, n_led, min_events):
    """etm[p] = max(et[p], 0) if pixel p has >= min_events events in the window, else 0 (Algorithm 1)."""
    ok = count_ev[p] >= min_events
    for l in range(n_led):
        v = et[p, l]
        etm[p * n_led + l] = v if (ok and v > 0.0) else 0.0


@numba.njit(cache=True)
def _slide(te, ts, iv_t, iv_pix, iv_dt, ev_t, ev_pix, mus, sigmas, min_events, et, etm, count_ev, count_iv, active,
           where, ptr):
    """Move the window to [ts, te): add intervals/events at the front, remove them at the back."""
    n_led = mus.shape[0]
    iv_lo, iv_hi, ev_lo, ev_hi, n_active = ptr[0], ptr[1], ptr[2], ptr[3], ptr[4]
    while iv_hi < iv_t.shape[0] and iv_t[iv_hi] < te:
        p = iv_pix[iv_hi]
        for l in range(n_led):
            et[p, l] += _tri(iv_dt[iv_hi], mus[l], sigmas[l])
        count_iv[p] += 1
        if count_iv[p] == 1:
            where[p] = n_active
            active[n_active] = p
            n_active += 1
        _refresh(p, et, etm, count_ev, n_led, min_events)
        iv_hi += 1
    while iv_lo < iv_hi and iv_t[iv_lo] < ts:
        p = iv_pix[iv_lo]
        count_iv[p] -= 1
        if count_iv[p] == 0:
            for l in range(n_led):
                et[p, l] = 0.0  # exact zero, no rounding residue
            q = where[p]
            n_active -= 1
            last = active[n_active]
            active[q] = last
            where[last] = q
            where[p] = -1
        else:
            for l in range(n_led):
                et[p, l] -= _tri(iv_dt[iv_lo], mus[l], sigmas[l])
        _refresh(p, et, etm, count_ev, n_led, min_events)
        iv_lo += 1
    while ev_hi < ev_t.shape[0] and ev_t[ev_hi] < te:
        p = ev_pix[ev_hi]
        count_ev[p] += 1
        if count_ev[p] == min_events:
            _refresh(p, et, etm, count_ev, n_led, min_events)
        ev_hi += 1
    while ev_lo < ev_hi and ev_t[ev_lo] < ts:
        p = ev_pix[ev_lo]
        count_ev[p] -= 1
        if count_ev[p] == min_events - 1:
            _refresh(p, et, etm, count_ev, n_led, min_events)
        ev_lo += 1
    ptr[0], ptr[1], ptr[2], ptr[3], ptr[4] = iv_lo, iv_hi, ev_lo, ev_hi, n_active


def sliding_evidence(intervals, events, t_ends_us, window_us, periods_us, sigmas_us, width, height, min_events=3):
    """ET (eq. 8) for each window [t_end - window_us, t_end) of increasing ``t_ends_us``, kept incrementally
    as the filters keep it.  Returns (K, L, height, width) float64 per µs (for checks; the filters never
    materialise it)."""
    mus = np.asarray(periods_us, dtype=np.float64)
    sig = np.asarray(sigmas_us, dtype=np.float64)
    state = _window_state(width * height, len(mus))
    iv_pix = intervals["y"].astype(np.int64) * width + intervals["x"]
    ev_pix = events["y"].astype(np.int64) * width + events["x"]
    out = np.zeros((len(t_ends_us), len(mus), height, width))
    for k, te in enumerate(np.asarray(t_ends_us, dtype=np.int64)):
        _slide(te, te - window_us, np.ascontiguousarray(intervals["t"]), iv_pix,
               intervals["dt_us"].astype(np.float64), np.ascontiguousarray(events["t"]), ev_pix, mus, sig,
               min_events, *state)
        out[k] = state[1].reshape(height, width, len(mus)).transpose(2, 0, 1)
    return out
