"""Parameters of the DVS pixel model (see ``docs/emulator.md`` for each default's source).

Intensities are linear and relative: ``i_ref`` is "full brightness" (a well-lit
white surface in the twin renders at about 1.0).  Contrast thresholds are in
natural-log units.  Times are microseconds, rates Hz.
"""
from __future__ import annotations

import dataclasses
import math

__all__ = ["DVSParams"]


@dataclasses.dataclass(frozen=True)
class DVSParams:
    """A DAVIS240-like pixel: every non-ideality on by default; ``DVSParams.ideal()`` turns them off.

    c_pos, c_neg: ON / OFF contrast thresholds, natural-log units (v2e default 0.2).
    sigma_c: per-pixel threshold mismatch, std in log units, fixed per pixel (v2e 0.03).
    refractory_us: after an event the pixel is held in reset this long; the reference is
        memorised when the reset is released (the pixel's reset switch,
        Lichtsteiner 2008).  0 disables.
    cutoff_hz: photoreceptor first-order low-pass cutoff at full brightness ``i_ref``; the
        cutoff scales with intensity below ``i_ref`` (as in v2e).  2000 Hz with refractory_us = 50
        reproduces the paper's LED frequency selection (docs/emulator.md).  0 disables.
    i_ref: intensity of "full brightness", where ``cutoff_hz`` and ``shot_rate_hz`` apply.
    leak_rate_hz: background-activity (leak) ON events per pixel per second in a static scene.
    leak_jitter: relative std of the per-pixel leak rate (fixed pattern; v2e 0.1).
    shot_rate_hz: shot-noise events (ON + OFF) per pixel per second at ``i_ref``; the rate
        grows as sqrt(i_ref / (I + eps)) as light falls.  0 disables.
    eps: offset of the log, log(I + eps), same units as I (ESIM's log_eps 1e-3).
    """

    c_pos: float = 0.2
    c_neg: float = 0.2
    sigma_c: float = 0.03
    refractory_us: float = 50.0
    cutoff_hz: float = 2000.0
    i_ref: float = 1.0
    leak_rate_hz: float = 0.01
    leak_jitter: float = 0.1
    shot_rate_hz: float = 0.1
    eps: float = 1e-3

    def __post_init__(self):
        for name in ("c_pos", "c_neg", "i_ref", "eps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"DVSParams.{name} must be a finite number > 0, got {v!r}")
        for name in ("sigma_c", "refractory_us", "cutoff_hz", "leak_rate_hz", "leak_jitter", "shot_rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"DVSParams.{name} must be a finite number >= 0 (0 disables it), got {v!r}")
        if self.sigma_c > 0.5 * min(self.c_pos, self.c_neg):
            raise ValueError(
                f"DVSParams.sigma_c={self.sigma_c} is more than half the smallest threshold "
                f"{min(self.c_pos, self.c_neg)}; lower sigma_c or raise c_pos/c_neg"
            )

    @classmethod
    def ideal(cls, c: float = 0.2) -> "DVSParams":
        """Every non-ideality off: equal thresholds ``c``, no mismatch, refractory, low-pass or noise."""
        return cls(c_pos=c, c_neg=c, sigma_c=0.0, refractory_us=0.0, cutoff_hz=0.0,
                   leak_rate_hz=0.0, leak_jitter=0.0, shot_rate_hz=0.0)

    @classmethod
    def davis240(cls) -> "DVSParams":
        """The default preset (a DAVIS240-like sensor)."""
        return cls()

    def replace(self, **changes) -> "DVSParams":
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)
