"""Data pre-processing (Section III-B): raw events -> states -> transitions -> intervals.

Per pixel the state is "+" or "-".  The first event at a pixel only sets the
state.  An ON event in state "-" is a positive transition ("p") at that event's
time; an OFF event in state "+" is a negative one ("n"); any other event leaves
the state as it is.  An interval (eq. 2) is the time between two successive
transitions of the same type at the same pixel; only the last "p" and "n"
transition times are kept per pixel.
"""
from __future__ import annotations

import numba
import numpy as np

from evgrasp.events import check_events

__all__ = ["INTERVAL_DTYPE", "transition_intervals"]

# t: time of the later transition (µs); x, y: pixel; dt_us: the interval (eq. 2).
INTERVAL_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("dt_us", "<i8")])

_UNSET = np.int64(-(2**62))


@numba.njit(cache=True, nogil=True)
def _is_sorted(t):
    for k in range(1, t.shape[0]):
        if t[k] < t[k - 1]:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _intervals_kernel(t, x, y, p, width, height, out_t, out_x, out_y, out_dt):
    """One pass over the events; writes at most one interval per event; returns the count."""
    n_pix = width * height
    state = np.full(n_pix, -1, dtype=np.int8)  # -1 unset, 0 "-", 1 "+"
    last_p = np.full(n_pix, _UNSET, dtype=np.int64)
    last_n = np.full(n_pix, _UNSET, dtype=np.int64)
    m = 0
    for k in range(t.shape[0]):
        i = np.int64(y[k]) * width + np.int64(x[k])
        s = state[i]
        on = p[k] != 0
        if s < 0:
            state[i] = 1 if on else 0
            continue
        if on and s == 0:
            state[i] = 1
            prev = last_p[i]
            last_p[i] = t[k]
        elif (not on) and s == 1:
            state[i] = 0
            prev = last_n[i]
            last_n[i] = t[k]
        else:
            continue
        if prev != _UNSET:
            out_t[m] = t[k]
            out_x[m] = x[k]
            out_y[m] = y[k]
            out_dt[m] = t[k] - prev
            m += 1
    return m


def transition_intervals(events: np.ndarray, width: int, height: int) -> np.ndarray:
    """Transition intervals of an event stream (Section III-B, eq. 2).

    events: EVENT_DTYPE array (sorted by ``t``; an unsorted one is sorted stably first).
    Returns an INTERVAL_DTYPE array (t µs of the later transition, x, y, dt_us), sorted by ``t``.
    The input is not modified.
    """
    check_events(events, width, height)
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise ValueError(f"width and height must be positive, got {width}x{height}")
    n = len(events)
    if n == 0:
        return np.zeros(0, dtype=INTERVAL_DTYPE)
    if n > 1 and not _is_sorted(events["t"]):
        events = events[np.argsort(events["t"], kind="stable")]
    out = np.empty(n, dtype=INTERVAL_DTYPE)
    # Strided field views: no copies of the input.
    m = _intervals_kernel(events["t"], events["x"], events["y"], events["p"], width, height,
                          out["t"], out["x"], out["y"], out["dt_us"])
    out = out[:m].copy()
    return out
