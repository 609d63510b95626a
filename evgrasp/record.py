"""Recording an episode: the twin's frames -> DAVIS events -> one episode file.

Temporal sampling (issue 3): the scene is rendered at least every ``max_dt_us`` and more
often where the camera moves fast enough that some pixel's log intensity changes by more
than ``max_log_change`` x the smallest contrast threshold between renders (ESIM's adaptive
sampling, Rebecq et al. 2018).  LED switching instants get samples of their own, composited
from the neighbouring render's LED mask instead of re-rendering: the background is interpolated
in log intensity exactly as the emulator interpolates between samples, and the LED pixels switch
at the exact instant, so blink edges are exact.  Only the LED pixels leave the straight line
between two renders, so only they are fed at those instants (``DVSEmulator.feed_log_sparse``;
``SamplingParams.sparse_leds=False`` feeds whole composited frames instead).

With LED optics (sim.envs.leds.LedOptics, realism "real") a frame is linear in the LED state,
gain * base + sum_l state_l * light_l (evgrasp.scene.compose): the pixels an LED changes are those of
its light layer (its blurred image, its light on the surfaces; between two renders only the pixels of the LEDs that switch there), and a flickering room light
(evgrasp.scene.Flicker, in the scene's facts) adds its quarter-period instants to the schedule,
where every pixel gets a composited frame.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import NamedTuple

import numba
import numpy as np

import evgrasp
from evgrasp.emulator import DVSEmulator, DVSParams
from evgrasp.events import concat_events
from evgrasp.io import EpisodeWriter
from evgrasp.seeding import identity_seed, library_versions

__all__ = ["SamplingParams", "episode_seed", "scene_cuts", "pixel_for", "stream_events", "record_episode"]


@dataclasses.dataclass(frozen=True)
class SamplingParams:
    """Scene sampling for the emulator.

    max_dt_us: longest interval between renders (500 Hz; the default image motion is <= 0.2 px/ms).
    min_dt_us: shortest interval adaptive refinement may reach.
    max_log_change: refinement bound, as a fraction of min(c_pos, c_neg) (ESIM's adaptive sampling).
    refine_quantile: the share of scene pixels that must respect that bound (see ``needs_refinement``).
    flush_ms: events are written to the file every this many milliseconds of simulated time.
    sparse_leds: at LED switching instants only the LED pixels get samples of their own
        (``DVSEmulator.feed_log_sparse``); off, every pixel gets a composited frame there.
    """

    max_dt_us: int = 2000
    min_dt_us: int = 250
    max_log_change: float = 1.0
    refine_quantile: float = 0.995
    flush_ms: int = 200
    sparse_leds: bool = True

    def __post_init__(self):
        if not 0 < self.min_dt_us <= self.max_dt_us:
            raise ValueError(f"need 0 < min_dt_us <= max_dt_us, got {self.min_dt_us}, {self.max_dt_us}")
        if self.max_log_change <= 0:
            raise ValueError("max_log_change must be positive")
        if not 0 < self.refine_quantile <= 1:
            raise ValueError("refine_quantile must be in (0, 1]")


def episode_seed(run_seed: int, object_name: str, index: int) -> int:
    """Per-episode seed from the run seed and the episode's identity (never from order or worker)."""
    return int(identity_seed(int(run_seed), object_name, int(index)).generate_state(1, dtype=np.uint32)[0])


def scene_cuts(rig) -> np.ndarray:
    """Instants c where the scene jumps between c - 1 and c: LEDs placed or removed at the LED steps'
    bounds, the room lighting switched (``rig.lighting_at``) in the gaps.  Renders are forced at
    c - 1 and c so those jumps take 1 us, as they would in the room, instead of a whole interval."""
    cuts = set()
    for s in rig.steps:
        if s.leds is not None:
            cuts.update((s.t_start_us, s.t_end_us))
    for a, b in zip(rig.steps[:-1], rig.steps[1:]):
        if a.lighting != b.lighting:
            c = int(np.ceil((a.t_end_us + b.t_start_us) / 2))
            assert rig.lighting_at(c - 1) == a.lighting and rig.lighting_at(c) == b.lighting
            cuts.add(c)
    return np.array(sorted(c for c in cuts if 0 < c <= rig.duration_us), dtype=np.int64)


class _Sample(NamedTuple):
    """One render in the recorder's terms (see _Recorder.sample)."""

    log_base: np.ndarray        # (H, W) log(base + eps)
    led_id: np.ndarray          # (H, W) int8
    log_on: np.ndarray          # (4,) log of each lit LED's value (clean LEDs)
    px: np.ndarray              # flat indices of the pixels a lit LED changes
    lid: np.ndarray | None      # clean LEDs: the LED each of px shows; light layer: None
    light: np.ndarray | None    # light layer: (4, H * W) intensity each lit LED adds
    changed: np.ndarray | None  # light layer: (H * W,) uint8, bit k set where lit LED k changes the pixel


class _Recorder:
    """Feeds the emulator frame by frame over one episode (see the module docstring).

    Frames are handled in log space, log(I + eps), and given to ``DVSEmulator.feed_log``.
    """

    def __init__(self, rig, emulator: DVSEmulator, sampling: SamplingParams, eps: float, c_min: float):
        self.rig, self.emu, self.sampling = rig, emulator, sampling
        self.eps, self.bound = eps, sampling.max_log_change * c_min
        self.t_last = None
        self.timing = {"render_s": 0.0, "emulate_s": 0.0, "compose_s": 0.0}
        self.renders = 0
        self.feeds = 0
        self.switches = rig.led_switch_times_us(0, int(rig.duration_us) + 1)  # every LED switching instant, once
        self.flicker = rig.facts().flicker  # evgrasp.scene.Flicker or None

    def sample(self, t_us) -> _Sample:
        """Render at t (rig.layers) -> _Sample."""
        t = time.perf_counter()
        lay = self.rig.layers(int(t_us))
        self.timing["render_s"] += time.perf_counter() - t
        self.renders += 1
        log_base = np.log(lay.base + np.float32(self.eps))
        log_on = np.log(np.asarray(lay.led_on) + self.eps)
        if lay.light is None:
            led_px = np.flatnonzero(lay.led_id >= 0)
            return _Sample(log_base, lay.led_id, log_on, led_px, lay.led_id.reshape(-1)[led_px], None, None)
        light = lay.light.reshape(len(lay.light), -1)
        bits = _light_bits(light)
        return _Sample(log_base, lay.led_id, log_on, np.flatnonzero(bits), None, light, bits)

    def gain(self, t_us):
        """Room-light flicker at t (1.0 without flicker)."""
        return 1.0 if self.flicker is None else float(self.flicker.gain(t_us))

    def frame(self, log_base, sample: _Sample, state, gain: float = 1.0):
        """The frame over ``log_base`` (the base with dark LEDs) for the LED ``state``: clean LEDs set
        their pixels of ``sample`` to their lit value; a light layer adds state @ light (evgrasp.scene.compose),
        the base scaled by the room light's ``gain``."""
        if sample.light is None:
            lit = np.asarray(state, bool)[sample.lid]
            if not lit.any():
                return log_base
            out = log_base.copy()
            out.reshape(-1)[sample.px[lit]] = sample.log_on[sample.lid[lit]]
            return out
        eps = np.float32(self.eps)
        out = log_base if gain == 1.0 else np.log(np.float32(gain) * (np.exp(log_base) - eps) + eps)
        state = np.asarray(state, bool)
        if not state.any() or not len(sample.px):
            return out
        out = out.copy()
        flat = out.reshape(-1)
        flat[sample.px] = np.log(np.exp(flat[sample.px]) + state.astype(np.float32) @ sample.light[:, sample.px])
        return out

    def feed(self, t_us: int, log_frame: np.ndarray, out: list, sparse=None):
        """Feed one frame; ``sparse`` = (idx, t_sub, log_sub): extra samples of the pixels idx before it."""
        if self.t_last is not None and t_us <= self.t_last:
            return
        t = time.perf_counter()
        if sparse is None:
            ev = self.emu.feed_log(int(t_us), log_frame)
        else:
            ev = self.emu.feed_log_sparse(int(t_us), log_frame, *sparse)
        self.timing["emulate_s"] += time.perf_counter() - t
        self.feeds += 1 + (0 if sparse is None else len(sparse[1]))
        self.t_last = t_us
        if len(ev):
            out.append(ev)

    def needs_refinement(self, A, B) -> bool:
        """ESIM-style bound on the log change between renders, on the ``refine_quantile`` of the pixels.

        The renderer has no anti-aliasing: an edge pixel jumps in one step whatever the sampling
        rate, so the bound is tested on a high quantile of the scene pixels, not on their maximum.
        """
        over, n = _count_over(A.log_base.reshape(-1), B.log_base.reshape(-1), A.led_id.reshape(-1),
                              B.led_id.reshape(-1), np.float32(self.bound))
        return n > 0 and over > (1.0 - self.sampling.refine_quantile) * n

    def interval(self, ta, A, tb, B, out: list):
        """Frames in (ta, tb]; A, B = samples at ta and tb."""
        if tb - ta > self.sampling.min_dt_us and self.needs_refinement(A, B):
            tm = (ta + tb) // 2
            M = self.sample(tm)
            self.interval(ta, A, tm, M, out)
            self.interval(tm, M, tb, B, out)
            return
        t = time.perf_counter()
        t_sub, near = [], []  # sample times strictly inside (ta, tb), and the render whose LED mask each uses
        sw = self.switches
        # A switch at tb itself needs its old state at tb - 1, or the LED would ramp over the whole interval.
        for ts in sw[np.searchsorted(sw, ta, "right"):np.searchsorted(sw, tb, "right")]:
            for tf in (ts - 1, ts):  # the old state up to the instant, the new one from it: an exact edge
                if (t_sub[-1] if t_sub else ta) < tf < tb:
                    t_sub.append(tf)
                    near.append(A if (ts - ta) * 2 < (tb - ta) else B)
        if self.flicker is not None:  # the flicker's extrema and mid-points: every pixel changes there
            extra = [int(x) for x in self.flicker.instants_us(ta + 1, tb) if int(x) not in t_sub]
            t_sub += extra
            near += [A if (x - ta) * 2 < (tb - ta) else B for x in extra]
            order = np.argsort(t_sub, kind="stable")
            t_sub, near = [t_sub[i] for i in order], [near[i] for i in order]
        states_all = self.rig.led_state(np.asarray([ta] + t_sub + [tb]))  # (K + 2, 4): at ta, t_sub, tb
        final = self.frame(B.log_base, B, states_all[-1], self.gain(tb))
        frames, sparse = [], None
        # Only the pixels a lit LED changes leave the straight line from A to B between the renders.
        idx = None
        if t_sub and self.sampling.sparse_leds and self.flicker is None:
            if A.changed is None:
                idx = np.union1d(A.px, B.px)
            else:  # the pixels of the LEDs that switch in (ta, tb); the others' light is constant here
                switching = (states_all[:-1] != states_all[0]).any(axis=0)
                idx = np.flatnonzero((A.changed | B.changed) & np.uint8((switching * (1 << np.arange(4))).sum()))
        if idx is not None and len(idx):
            t_arr = np.asarray(t_sub)
            a = ((t_arr - ta) / (tb - ta)).astype(np.float32)[:, None]
            sub = (1 - a) * A.log_base.reshape(-1)[idx] + a * B.log_base.reshape(-1)[idx]
            states = states_all[1:-1]  # (K, 4)
            from_b = np.array([smp is B for smp in near])
            for smp, rows in ((A, ~from_b), (B, from_b)):  # light the LED pixels of the nearer render
                if not rows.any():
                    continue
                if smp.light is not None:  # the light layer, added in linear intensity
                    add = states[rows].astype(np.float32) @ smp.light[:, idx]
                    sub[rows] = np.log(np.exp(sub[rows]) + add)
                    continue
                lid = smp.led_id.reshape(-1)[idx].astype(np.intp)
                has = np.flatnonzero(lid >= 0)
                if not len(has):
                    continue
                blk = sub[rows]
                lit = states[rows][:, lid[has]]
                blk[:, has] = np.where(lit, smp.log_on[lid[has]], blk[:, has])
                sub[rows] = blk
            sparse = (idx, t_sub, sub)
        elif idx is None:
            for tf, smp, st in zip(t_sub, near, states_all[1:-1]):
                a = np.float32((tf - ta) / (tb - ta))
                frames.append((tf, self.frame((1 - a) * A.log_base + a * B.log_base, smp, st, self.gain(tf))))
        self.timing["compose_s"] += time.perf_counter() - t
        for tf, fr in frames:
            self.feed(tf, fr, out)
        self.feed(tb, final, out, sparse)


@numba.njit(cache=True, nogil=True)
def _count_over(a, b, led_a, led_b, bound):  # pragma: no cover - numba
    """needs_refinement in one pass: (pixels showing no LED in either render whose |b - a| > bound
    (float32), pixels showing no LED in either)."""
    over = 0
    n = 0
    for i in range(a.shape[0]):
        if led_a[i] < 0 and led_b[i] < 0:
            n += 1
            if abs(b[i] - a[i]) > bound:
                over += 1
    return over, n


@numba.njit(cache=True, nogil=True)
def _light_bits(light):  # pragma: no cover - numba
    """(4, N) light layer -> (N,) uint8, bit k set where LED k adds light (> 0)."""
    out = np.zeros(light.shape[1], np.uint8)
    for k in range(light.shape[0]):
        b = np.uint8(1 << k)
        for i in range(light.shape[1]):
            if light[k, i] > 0:
                out[i] |= b
    return out


def pixel_for(rig) -> DVSParams:
    """The pixel model of a scene's realism level (its config's ``realism``, "clean" when it has none):
    ``DVSParams.twin_v02()`` for "clean", ``DVSParams.davis240()`` for "real"."""
    return DVSParams.for_realism(rig.config_dict().get("realism", "clean"))


def stream_events(rig, *, seed: int, dvs: DVSParams | None = None, sampling: SamplingParams | None = None,
                  t0_us: int = 0, t1_us: int | None = None, stats: dict | None = None):
    """Yield the episode's events over [t0_us, t1_us] in time-ordered chunks of ``sampling.flush_ms``.

    rig: the scene, through its named interface evgrasp.scene.RecordableScene (sim.envs.GraspRig).
    dvs: the pixel model; None takes the one of the rig's realism level (``pixel_for``).

    stats: optional dict filled with render/emulation counts and timings.
    """
    dvs = dvs or pixel_for(rig)
    sampling = sampling or SamplingParams()
    cam = rig.camera
    rec = _Recorder(rig, DVSEmulator(cam.width, cam.height, dvs, seed=seed), sampling, eps=dvs.eps,
                    c_min=min(dvs.c_pos, dvs.c_neg))
    t1_us = int(rig.duration_us if t1_us is None else t1_us)
    t_prev = int(t0_us)
    prev = rec.sample(t_prev)
    rec.feed(t_prev, rec.frame(prev.log_base, prev, rig.led_state(t_prev), rec.gain(t_prev)), [])  # reference levels
    pending: list = []
    next_flush = t_prev + sampling.flush_ms * 1000
    cuts = scene_cuts(rig)
    forced = np.unique(np.concatenate([cuts - 1, cuts]))
    while t_prev < t1_us:
        t_next = min(t_prev + sampling.max_dt_us, t1_us)
        i = np.searchsorted(forced, t_prev, side="right")
        if i < len(forced) and forced[i] < t_next:
            t_next = int(forced[i])
        cur = rec.sample(t_next)
        rec.interval(t_prev, prev, t_next, cur, pending)
        if t_next >= next_flush or t_next >= t1_us:
            yield t_next, concat_events(pending)
            pending = []
            next_flush += sampling.flush_ms * 1000
        t_prev, prev = t_next, cur
    if stats is not None:
        stats.update({"renders": rec.renders, "feeds": rec.feeds, **rec.timing})


def record_episode(rig, path, *, seed: int, dvs: DVSParams | None = None, sampling: SamplingParams | None = None,
                   attrs: dict | None = None, overwrite: bool = False, progress=None) -> dict:
    """Render, emulate and write one episode of ``rig`` (an evgrasp.scene.RecordableScene) to ``path``.
    Returns statistics (events, timings).

    dvs: the pixel model, stored in the file's config; None takes the one of the rig's realism level.
    progress: optional callable ``progress(sim_ms_done, n_new_events)``.
    """
    dvs = dvs or pixel_for(rig)
    sampling = sampling or SamplingParams()
    cam = rig.camera
    duration = int(rig.duration_us)
    facts = rig.facts()
    meta = {
        "config": {"rig": rig.config_dict(), "dvs": dataclasses.asdict(dvs), "sampling": dataclasses.asdict(sampling)},
        "seed": int(seed),
        "evgrasp_version": evgrasp.__version__,
        "library_versions": library_versions(),
        "object": facts.object_name,
        **(attrs or {}),
    }
    wall0 = time.perf_counter()
    stats: dict = {}
    with EpisodeWriter(path, width=cam.width, height=cam.height, K=cam.K, attrs=meta, overwrite=overwrite) as w:
        for t_done, ev in stream_events(rig, seed=seed, dvs=dvs, sampling=sampling, stats=stats):
            w.add_events(ev)
            if progress is not None:
                progress(t_done / 1000.0, len(ev))
        t = time.perf_counter()
        t_gt = np.arange(0, duration, 1000, dtype=np.int64)
        w.set_steps(rig.steps)
        w.set_group("gt", {"t_us": t_gt, **rig.ground_truth(t_gt)})
        w.set_group("scene", {
            "led_world/good": facts.led_world["good"], "led_world/bad": facts.led_world["bad"],
            "led_period_us": np.asarray(facts.led_periods_us, dtype=np.int64),
            "led_phase_us": np.asarray(facts.led_phase_us, dtype=np.int64),
            "grasps_world": facts.grasps_world, "grasps_good": np.asarray(facts.grasps_good, dtype=bool),
            "grasps_reason": np.asarray(facts.grasps_reason, dtype="S16"),
            "led_grasp_index": np.asarray([facts.grasp_index["good"], facts.grasp_index["bad"]], dtype=np.int64),
            **({} if facts.led_visibility is None else
               {"led_visibility": np.asarray([facts.led_visibility["good"], facts.led_visibility["bad"]])}),
        })
        gt_s = time.perf_counter() - t
        n = w.n_events
        w.close(duration)
    return {"path": str(Path(path)), "events": int(n), "sim_s": duration / 1e6,
            "wall_s": time.perf_counter() - wall0, "gt_s": gt_s, **stats}
