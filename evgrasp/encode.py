"""Event-to-frame encodings of the base dataset (Section IV-A): Frequency, SAE, LIF and merged.

Every function takes any structured event array with integer fields ``t``
(microseconds), ``x``, ``y`` and ``p`` (:data:`evgrasp.events.EVENT_DTYPE`, a
tonic or DSEC array, ...) and encodes the half-open window
``[t0_us, t1_us)`` into a ``uint8`` image of shape ``(height, width)``; events
outside the window are ignored (except that the LIF neurons integrate
``LIFParams.history_us`` of events before ``t0_us``, without counting their
firings: the paper's membrane potential carries over between windows), the
input is never modified, and polarity is ignored (the paper counts ON and OFF
alike).  Sorted input is sliced by binary search; unsorted input is accepted
(its events are sorted by time, stably, into a copy first).

- Frequency, eq. (2): ``σ(n) = 255·2·(1/(1+e^(−n)) − 0.5)`` with ``n`` the
  event count at the pixel.
- SAE, eq. (3): ``255·(t_p − t0)/T`` with ``t_p`` the latest event time at the
  pixel and ``T = t1 − t0``; 0 where the pixel has no event (an event exactly
  at ``t0`` also maps to 0).
- LIF: one leaky integrate-and-fire neuron per pixel (see :class:`LIFParams`);
  the firing count ``n`` in the window is mapped with eq. (2).
- merged: ``[R, G, B] = [Frequency, SAE, LIF]`` (Section V-A), ``(H, W, 3)``.

Rounding: every value is rounded half up, ``floor(v + 0.5)`` (SAE in exact
integer arithmetic), so eq. (2) gives 0, 118, 194, 231, 246, 252, 254 for
n = 0..6 and 255 for n >= 7.

The per-event loops are numba kernels (``cache=True``), one pass per window
over the window's events (plus LIF's history); :func:`encode_windows` encodes many windows of a
long sorted stream in one call (the dataset builder's path).  Throughput:
``python -m evgrasp.bench.encode``.
"""
from __future__ import annotations

import dataclasses
import math
import numbers

import numba
import numpy as np

__all__ = [
    "LIFParams", "EncodeParams", "ENCODINGS", "FREQUENCY_LUT",
    "frequency", "sae", "lif", "merged",
    "window_starts", "encode_windows", "merged_windows", "encode_range",
]

ENCODINGS = ("frequency", "sae", "lif", "merged")
_CHANNEL = {"frequency": 0, "sae": 1, "lif": 2}  # position in the merged [R, G, B] image


def _sigma_lut() -> np.ndarray:
    """Eq. (2) for n = 0..255, rounded half up; counts above 255 use the last entry (255)."""
    n = np.arange(256, dtype=np.float64)
    v = 255.0 * 2.0 * (1.0 / (1.0 + np.exp(-n)) - 0.5)
    return np.floor(v + 0.5).astype(np.uint8)


FREQUENCY_LUT = _sigma_lut()
FREQUENCY_LUT.setflags(write=False)


@dataclasses.dataclass(frozen=True)
class LIFParams:
    """Per-pixel leaky integrate-and-fire neuron (Section IV-A, "LIF").

    Each event at the pixel (either polarity) adds ``step`` to its membrane
    potential ``v``; between events ``v`` decays exponentially with time
    constant ``tau_us`` (``v ← v·exp(−Δt/tau_us)``: a fixed decay rate
    ``1/tau_us``); when ``v`` exceeds ``threshold`` (strictly) the pixel fires
    once and ``v`` resets to 0.  The frame counts the firings in its window.

    The paper resets only the firing counter after each interval, so the
    potential carries over from one window to the next: here the neuron starts
    from ``v = 0`` at ``t0 − history_us`` and integrates the events of
    ``[t0 − history_us, t1)``, counting firings only from ``t0``.  A frame is
    thus a pure function of those events, the same in the single-window and
    batch forms; ``history_us = 0`` makes it depend on its own window alone.

    Defaults (``step=1, threshold=1.5, tau_us=20000, history_us=20000``): a
    pixel fires when two events arrive within ``tau_us·ln 2 ≈ 14 ms`` of each
    other, which an edge crossing a pixel does and isolated sensor noise does
    not (a lone event never fires: ``step < threshold``); about one firing per
    two events of a burst, so the channel saturates later than Frequency.  One
    window of history (``e^(−1)`` of a step remains after it) lets an edge
    pixel with a single event in the window fire on the strength of the
    previous one, which matters at the rig's slow image speeds (tens of px/s);
    see ``docs/encodings.md`` for the measurements behind these values.
    """

    step: float = 1.0
    threshold: float = 1.5
    tau_us: float = 20000.0
    history_us: int = 20000

    def __post_init__(self):
        for name in ("step", "threshold", "tau_us"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, numbers.Real) and math.isfinite(v) and v > 0):
                raise ValueError(f"LIFParams.{name} must be a finite positive number, got {v!r}")
        h = self.history_us
        if isinstance(h, bool) or not (isinstance(h, numbers.Integral) and h >= 0):
            raise ValueError(f"LIFParams.history_us must be a non-negative integer (µs; 0: no history), got {h!r}")


@dataclasses.dataclass(frozen=True)
class EncodeParams:
    """Frame windows over a time range (Section IV-A: 20 ms windows, sliding by 20 ms).

    ``stride_ms < window_ms`` gives overlapping windows, ``>`` leaves gaps.
    Both are rounded to whole microseconds.
    """

    window_ms: float = 20.0
    stride_ms: float = 20.0
    lif: LIFParams = dataclasses.field(default_factory=LIFParams)

    def __post_init__(self):
        for name in ("window_ms", "stride_ms"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, numbers.Real) and math.isfinite(v) and round(v * 1000) >= 1):
                raise ValueError(f"EncodeParams.{name} must be at least 0.001 ms (1 µs), got {v!r}")
        if not isinstance(self.lif, LIFParams):
            raise ValueError(f"EncodeParams.lif must be an evgrasp.encode.LIFParams, got {type(self.lif).__name__}")

    @property
    def window_us(self) -> int:
        return int(round(self.window_ms * 1000))

    @property
    def stride_us(self) -> int:
        return int(round(self.stride_ms * 1000))


# ----------------------------------------------------------------------------- kernels

@numba.njit(cache=True, nogil=True)
def _is_sorted(t) -> bool:
    for i in range(1, t.shape[0]):
        if t[i] < t[i - 1]:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _searchsorted_left(t, values):
    """np.searchsorted(t, values, side="left") for a sorted, possibly strided t (no contiguous copy)."""
    out = np.empty(values.shape[0], np.int64)
    for k in range(values.shape[0]):
        lo, hi, v = 0, t.shape[0], values[k]
        while lo < hi:
            mid = (lo + hi) >> 1
            if t[mid] < v:
                lo = mid + 1
            else:
                hi = mid
        out[k] = lo
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _lif_update(v, dt_us, step, inv_tau):
    """Membrane potential after a decay over dt_us and one event's step."""
    if v > 0.0:
        v *= math.exp(-dt_us * inv_tau)
    return v + step


@numba.njit(cache=True, nogil=True)
def _encode_kernel(t, x, y, ihs, i0s, i1s, t0s, dur_us, lut, step, threshold, inv_tau, c_f, c_s, c_l, out):
    """Encode windows k = 0..N-1 into out (N, H, W, C).

    Window k: events i0s[k]:i1s[k], start t0s[k], length dur_us; LIF also integrates the history
    events ihs[k]:i0s[k] (without counting their firings).  t must be sorted, and the history plus
    the window shorter than 2**31 µs.  out must be zero-filled: only pixels with events are
    written.  c_f, c_s, c_l: output channel of Frequency, SAE, LIF, or -1 to skip it.  Returns
    the number of events in the windows outside the H x W sensor (skipped).
    """
    n_win, height, width = out.shape[0], out.shape[1], out.shape[2]
    n_pix = height * width
    # Per-pixel state, one int32 row per pixel (small, for the cache): [stamp, count, latest t - t_ref,
    # firings]; reset lazily: stamp == k + 1 once the pixel has had an event for window k.
    st = np.zeros((n_pix, 4), np.int32)
    v = np.zeros(n_pix, np.float64)  # LIF potential; its last update is the latest t (t is sorted)
    touched = np.empty(n_pix, np.int64)
    two_t = 2 * dur_us
    bad = 0
    for k in range(n_win):
        t0 = t0s[k]
        n_touched = 0
        stamp = np.int32(k + 1)
        has_history = c_l >= 0 and ihs[k] < i0s[k]
        t_ref = np.int64(t[ihs[k]]) if has_history else t0
        if has_history:
            # LIF only: integrate the history, firings not counted
            for i in range(ihs[k], i0s[k]):
                xi = np.int64(x[i])
                yi = np.int64(y[i])
                if xi < 0 or xi >= width or yi < 0 or yi >= height:
                    continue
                tr = np.int32(np.int64(t[i]) - t_ref)
                q = yi * width + xi
                if st[q, 0] != stamp:
                    st[q, 0] = stamp
                    st[q, 1] = 0
                    st[q, 3] = 0
                    touched[n_touched] = q
                    n_touched += 1
                    vv = step
                else:
                    vv = _lif_update(v[q], tr - st[q, 2], step, inv_tau)
                v[q] = 0.0 if vv > threshold else vv
                st[q, 2] = tr
        for i in range(i0s[k], i1s[k]):
            xi = np.int64(x[i])
            yi = np.int64(y[i])
            if xi < 0 or xi >= width or yi < 0 or yi >= height:
                bad += 1
                continue
            tr = np.int32(np.int64(t[i]) - t_ref)
            q = yi * width + xi
            if st[q, 0] != stamp:
                # first event at this pixel for window k: LIF starts from v = 0
                st[q, 0] = stamp
                st[q, 1] = 1
                st[q, 3] = 0
                touched[n_touched] = q
                n_touched += 1
                if c_l >= 0:
                    if step > threshold:
                        st[q, 3] = 1
                        v[q] = 0.0
                    else:
                        v[q] = step
            else:
                st[q, 1] += 1
                if c_l >= 0:
                    vv = _lif_update(v[q], tr - st[q, 2], step, inv_tau)
                    if vv > threshold:
                        vv = 0.0
                        st[q, 3] += 1
                    v[q] = vv
            st[q, 2] = tr
        for j in range(n_touched):
            q = touched[j]
            if st[q, 1] == 0:
                continue  # history events only: the pixel is blank in this window
            r = q // width
            c = q - r * width
            if c_f >= 0:
                out[k, r, c, c_f] = lut[min(st[q, 1], 255)]
            if c_s >= 0:
                # round half up of 255 (t_p - t0) / T, exact: floor((510 (t_p - t0) + T) / 2T)
                out[k, r, c, c_s] = (510 * (np.int64(st[q, 2]) + t_ref - t0) + dur_us) // two_t
            if c_l >= 0:
                out[k, r, c, c_l] = lut[min(st[q, 3], 255)]
    return bad


# ----------------------------------------------------------------------------- input handling

def _check_size(width, height) -> tuple[int, int]:
    w, h = int(width), int(height)
    if w <= 0 or h <= 0 or w != width or h != height:
        raise ValueError(f"width and height must be positive integers (pixels), got {width!r} x {height!r}")
    return w, h


def _fields(events):
    """(t int64, x, y) field views of a structured event array (no copy when t is already int64)."""
    names = getattr(getattr(events, "dtype", None), "names", None)
    if names is None or not {"t", "x", "y", "p"} <= set(names):
        raise ValueError("events must be a structured array with fields t, x, y, p; "
                         "build one with evgrasp.events.make_events(t, x, y, p)")
    events = np.atleast_1d(events)
    if events.ndim != 1:
        raise ValueError(f"events must be a 1-D array, got shape {events.shape}")
    t, x, y = events["t"], events["x"], events["y"]
    for name, a in (("t", t), ("x", x), ("y", y)):
        if a.dtype.kind not in "iu":
            raise ValueError(f"events['{name}'] must be integers (t in microseconds), got dtype {a.dtype}")
    if t.dtype != np.int64:
        t = t.astype(np.int64)
    return t, x, y


def _sorted_fields(events):
    """Field views sorted by t: the input's own views if already sorted, else a stably sorted copy."""
    t, x, y = _fields(events)
    if not _is_sorted(t):
        order = np.argsort(t, kind="stable")
        t, x, y = t[order], x[order], y[order]
    return t, x, y


def _channels(encoding: str) -> tuple[int, int, int, int]:
    """(c_f, c_s, c_l, n_channels) for an encoding name."""
    if encoding == "merged":
        return 0, 1, 2, 3
    if encoding not in _CHANNEL:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    c = [-1, -1, -1]
    c[_CHANNEL[encoding]] = 0
    return c[0], c[1], c[2], 1


def _run(t, x, y, t0s, window_us, width, height, encoding, lif_params):
    """Encode the windows [t0s[k], t0s[k] + window_us) of sorted fields t, x, y."""
    if not isinstance(lif_params, LIFParams):
        raise ValueError(f"lif_params must be an evgrasp.encode.LIFParams, got {type(lif_params).__name__}")
    c_f, c_s, c_l, n_ch = _channels(encoding)
    if int(window_us) + int(lif_params.history_us) >= 2 ** 31:
        raise ValueError(f"window_us + LIFParams.history_us must be under 2**31 µs (35 min), "
                         f"got {window_us} + {lif_params.history_us}; encode shorter windows")
    t0s = np.ascontiguousarray(t0s, dtype=np.int64)
    i0s = _searchsorted_left(t, t0s)
    i1s = _searchsorted_left(t, t0s + int(window_us))
    ihs = _searchsorted_left(t, t0s - int(lif_params.history_us)) if lif_params.history_us else i0s
    out = np.zeros((len(t0s), height, width, n_ch), dtype=np.uint8)
    bad = _encode_kernel(t, x, y, ihs, i0s, i1s, t0s, np.int64(window_us), FREQUENCY_LUT,
                         float(lif_params.step), float(lif_params.threshold), 1.0 / float(lif_params.tau_us),
                         c_f, c_s, c_l, out)
    if bad:
        raise ValueError(f"{bad} events lie outside the {width}x{height} sensor; pass the right width and height")
    return out if n_ch == 3 else out[..., 0]


def _window(events, t0_us, t1_us, width, height, encoding, lif_params):
    width, height = _check_size(width, height)
    t0, t1 = int(t0_us), int(t1_us)
    if t0 != t0_us or t1 != t1_us or t1 <= t0:
        raise ValueError(f"the window [t0_us, t1_us) must be integer microseconds with t1_us > t0_us, "
                         f"got [{t0_us}, {t1_us})")
    t, x, y = _sorted_fields(events)
    return _run(t, x, y, np.array([t0], np.int64), t1 - t0, width, height, encoding, lif_params)[0]


# ----------------------------------------------------------------------------- public API

def frequency(events, t0_us: int, t1_us: int, width: int, height: int) -> np.ndarray:
    """Frequency encoding, eq. (2), of the events in [t0_us, t1_us) -> (height, width) uint8."""
    return _window(events, t0_us, t1_us, width, height, "frequency", LIFParams())


def sae(events, t0_us: int, t1_us: int, width: int, height: int) -> np.ndarray:
    """SAE encoding, eq. (3): 255 (t_p - t0) / T of the latest event per pixel -> (height, width) uint8; 0 where none."""
    return _window(events, t0_us, t1_us, width, height, "sae", LIFParams())


def lif(events, t0_us: int, t1_us: int, width: int, height: int, params: LIFParams = LIFParams()) -> np.ndarray:
    """LIF encoding: per-pixel firing count in [t0_us, t1_us) mapped by eq. (2) -> (height, width) uint8.

    The neurons integrate from t0_us - params.history_us (see :class:`LIFParams`).
    """
    return _window(events, t0_us, t1_us, width, height, "lif", params)


def merged(events, t0_us: int, t1_us: int, width: int, height: int,
           lif_params: LIFParams = LIFParams()) -> np.ndarray:
    """Merged frame [R, G, B] = [Frequency, SAE, LIF] (Section V-A) -> (height, width, 3) uint8."""
    return _window(events, t0_us, t1_us, width, height, "merged", lif_params)


def window_starts(t0_us: int, t1_us: int, params: EncodeParams = EncodeParams()) -> np.ndarray:
    """Start times (N,) int64 µs of the full windows [s, s + window_us) inside [t0_us, t1_us), every stride_us.

    Only whole windows are returned (a trailing partial window is dropped).
    """
    t0, t1 = int(t0_us), int(t1_us)
    last = t1 - params.window_us
    if last < t0:
        return np.zeros(0, dtype=np.int64)
    return np.arange(t0, last + 1, params.stride_us, dtype=np.int64)


def encode_windows(events, t_starts_us, window_us: int, width: int, height: int, encoding: str = "merged",
                   lif_params: LIFParams = LIFParams()) -> np.ndarray:
    """Encode many windows [s, s + window_us) of one stream in one pass each.

    t_starts_us: (N,) int µs (any order; windows may overlap).  Returns
    (N, height, width, 3) uint8 for "merged", else (N, height, width).  Frame k
    equals ``frequency/sae/lif/merged(events, s_k, s_k + window_us, ...)``.
    """
    width, height = _check_size(width, height)
    if int(window_us) != window_us or window_us < 1:
        raise ValueError(f"window_us must be a positive integer (microseconds), got {window_us!r}")
    starts = np.asarray(t_starts_us)
    if starts.ndim != 1 or (starts.size and starts.dtype.kind not in "iu"):
        raise ValueError(f"t_starts_us must be a 1-D array of integer microseconds, got {starts.dtype} {starts.shape}")
    starts = starts.astype(np.int64)
    t, x, y = _sorted_fields(events)
    return _run(t, x, y, starts, int(window_us), width, height, encoding, lif_params)


def merged_windows(events, t_starts_us, window_us: int, width: int, height: int,
                   lif_params: LIFParams = LIFParams()) -> np.ndarray:
    """(N, height, width, 3) uint8 merged frames of the windows [s, s + window_us); see :func:`encode_windows`."""
    return encode_windows(events, t_starts_us, window_us, width, height, "merged", lif_params)


def encode_range(events, t0_us: int, t1_us: int, width: int, height: int,
                 params: EncodeParams = EncodeParams(), encoding: str = "merged"):
    """Frames over [t0_us, t1_us) with ``params``' windows (default 20 ms every 20 ms).

    Returns (t_starts_us (N,) int64, frames (N, height, width[, 3]) uint8).
    """
    starts = window_starts(t0_us, t1_us, params)
    return starts, encode_windows(events, starts, params.window_us, width, height, encoding, params.lif)
