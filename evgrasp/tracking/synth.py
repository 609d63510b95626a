"""A tiny synthetic blinking-LED event generator, for tests and benchmarks (no rendering).

Each LED is a disc of pixels; at each on-edge (off-edge) of its 50% duty-cycle blink
(evgrasp.markers.led_on) every pixel of the disc emits ON (OFF) events with µs jitter.
Uniform background events are added at ``noise_hz`` per pixel.
"""
from __future__ import annotations

import numpy as np

from evgrasp.events import make_events
from evgrasp.markers import DEFAULT_PERIODS_US

__all__ = ["synthetic_leds"]


def synthetic_leds(duration_us: int, centres, periods_us=DEFAULT_PERIODS_US, phases_us=None, radius_px: float = 1.5,
                   events_per_edge: int = 2, jitter_us: float = 20.0, noise_hz: float = 1.0, width: int = 240,
                   height: int = 180, rng=0):
    """Events of blinking LED discs.

    centres: (L, 2) fixed pixel centres, or a callable t_us (E,) -> (E, L, 2) (NaN = LED absent).
    Returns (events EVENT_DTYPE sorted by t, centre_fn) with centre_fn(t_us) -> (len(t), L, 2) true centres.
    """
    rng = np.random.default_rng(rng)
    periods = np.asarray(periods_us, dtype=np.int64)
    n_led = len(periods)
    if callable(centres):
        centre_fn = centres
    else:
        c = np.asarray(centres, dtype=np.float64).reshape(n_led, 2)
        centre_fn = lambda tt: np.broadcast_to(c, (len(np.atleast_1d(tt)), n_led, 2)).copy()  # noqa: E731
    phases = rng.integers(0, periods) if phases_us is None else np.asarray(phases_us, dtype=np.int64)
    r = int(np.ceil(radius_px))
    off = np.array([(dx, dy) for dy in range(-r, r + 1) for dx in range(-r, r + 1)], dtype=np.float64)
    ts, xs, ys, ps = [], [], [], []
    for l in range(n_led):
        k0 = -1
        edges = phases[l] + periods[l] * np.arange(k0, duration_us // periods[l] + 2)
        t_edge = np.concatenate([edges, edges + periods[l] // 2])
        pol = np.concatenate([np.ones(len(edges), np.uint8), np.zeros(len(edges), np.uint8)])
        keep = (t_edge >= 0) & (t_edge < duration_us)
        t_edge, pol = t_edge[keep], pol[keep]
        cen = centre_fn(t_edge)[:, l, :]  # (E, 2)
        ok = np.all(np.isfinite(cen), axis=1)
        t_edge, pol, cen = t_edge[ok], pol[ok], cen[ok]
        pix = np.round(cen[:, None, :] + off[None, :, :])  # (E, P, 2)
        inside = np.linalg.norm(pix - cen[:, None, :], axis=2) <= radius_px
        inside &= (pix[..., 0] >= 0) & (pix[..., 0] < width) & (pix[..., 1] >= 0) & (pix[..., 1] < height)
        e_idx, p_idx = np.nonzero(inside)
        e_idx = np.repeat(e_idx, events_per_edge)
        p_idx = np.repeat(p_idx, events_per_edge)
        jit = np.abs(rng.normal(0.0, jitter_us, len(e_idx)))
        ts.append(t_edge[e_idx] + np.round(jit).astype(np.int64))
        xs.append(pix[e_idx, p_idx, 0])
        ys.append(pix[e_idx, p_idx, 1])
        ps.append(pol[e_idx])
    n_noise = rng.poisson(noise_hz * width * height * duration_us * 1e-6)
    ts.append(rng.integers(0, duration_us, n_noise))
    xs.append(rng.integers(0, width, n_noise))
    ys.append(rng.integers(0, height, n_noise))
    ps.append(rng.integers(0, 2, n_noise).astype(np.uint8))
    t = np.concatenate(ts)
    keep = t < duration_us
    ev = make_events(t[keep], np.concatenate(xs)[keep], np.concatenate(ys)[keep], np.concatenate(ps)[keep])
    return ev, centre_fn
