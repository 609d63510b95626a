"""End-to-end recording benchmark on the default scene: sim s per wall s, events/s, frames/s,
and the split between physics, rendering, compositing and emulation.

    python -m evgrasp.bench.record [--object box_00] [--seconds 4] [--step led_good] [--dense-leds] [--realism clean]
    python -m evgrasp.bench.record --phenomena [--seconds 2] [--repeats 3]

--dense-leds: every pixel gets a composited frame at each LED switching instant (the slower
reference path) instead of sparse LED-pixel updates.
--phenomena: clean, real, and real with each phenomenon group switched off in turn, in one process
(the machine may be shared: compare the rows of one run), as sim s per CPU s and against clean;
--repeats R runs the rows in turn R times and gives each row's median and range, and what it costs against real.

Both wall and CPU time (this process) are printed: on a shared machine the CPU figures are
the ones to compare.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from evgrasp.cli import run_cli
from evgrasp.record import SamplingParams, stream_events


def phenomena() -> list:
    """(label, RigConfig overrides, DVSParams or None) per row of ``--phenomena``: clean, real, and real
    with one phenomenon group off (its clean setting)."""
    from evgrasp.emulator import DVSParams
    from sim.envs import RigConfig

    real = RigConfig(realism="real")
    o, look = real.led_optics, real.look
    return [
        ("clean", {"realism": "clean"}, None),
        ("real", {}, None),
        ("real, table plain (table_kinds=())", {"look": dataclasses.replace(look, table_kinds=())}, None),
        ("real, objects one colour (no regions, prints)",
         {"look": dataclasses.replace(look, object_regions=False, object_prints=())}, None),
        ("real, no LED light on surfaces (intensity_mcd=0)",
         {"led_optics": dataclasses.replace(o, intensity_mcd=0.0)}, None),
        ("real, sharp LED discs (no PSF)", {"led_optics": dataclasses.replace(o, psf_sigma_px=0.0, halo_share=0.0)},
         None),
        ("real, LEDs as bright as clean (on_gain=1)", {"led_optics": dataclasses.replace(o, on_gain=1.0)}, None),
        ("real, exact motion (motion_noise.off())", {"motion_noise": real.motion_noise.off()}, None),
        ("real, clean pixel (DVSParams.twin_v02())", {}, DVSParams.twin_v02()),
        ("real + flicker depth 0.1", {"led_optics": dataclasses.replace(o, flicker_depth=0.1)}, None),
    ]


def phenomena_table(speeds: dict, events: dict) -> str:
    """The ``--phenomena`` table: per row (clean first, real second) the median sim s per CPU s over the rounds and
    its range, against clean, the events per sim s, and the CPU s per simulated s the row costs beyond real
    (negative: cheaper than real, i.e. minus the cost of what it switches off)."""
    med = {k: float(np.median(v)) for k, v in speeds.items()}
    clean, real = list(med)[:2]
    lines = [f"{'setting':52s} {'sim s/CPU s':>11s} {'range':>13s} {'vs clean':>8s} {'events/sim s':>12s} "
             f"{'CPU s/sim s vs real':>19s}"]
    for k, v in speeds.items():
        lines.append(f"{k:52s} {med[k]:11.3f} {f'{min(v):.3f}-{max(v):.3f}':>13s} {med[k] / med[clean]:8.2f} "
                     f"{events[k]:12,.0f} {1 / med[k] - 1 / med[real]:+19.3f}")
    return "\n".join(lines)


def measure(rig, t0: int, t1: int, dvs=None, sampling=None) -> dict:
    """stream_events over [t0, t1] (after a 20 ms warm-up): wall and CPU seconds, events, the recorder's stats."""
    sampling = sampling or SamplingParams()
    sum(len(ev) for _, ev in stream_events(rig, seed=rig.seed, dvs=dvs, t0_us=t0, t1_us=t0 + 20_000,
                                           sampling=sampling))
    stats: dict = {}
    w0, c0 = time.perf_counter(), time.process_time()
    n = sum(len(ev) for _, ev in stream_events(rig, seed=rig.seed, dvs=dvs, t0_us=t0, t1_us=t1, stats=stats,
                                               sampling=sampling))
    return {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0, "events": n, **stats}


def step_named(rig, name: str):
    """The rig's step called ``name`` (ValueError listing the steps when there is none)."""
    for s in rig.steps:
        if s.name == name:
            return s
    raise ValueError(f"--step {name!r} is not a step of this rig; choose from {', '.join(s.name for s in rig.steps)}")


def main(argv=None) -> int:
    from sim.envs import GraspRig, RigConfig

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="box_00")
    ap.add_argument("--seconds", type=float, default=None, help="simulated seconds to record (4; --phenomena: 2)")
    ap.add_argument("--step", default="led_good", help="start at this step (led_good, led_bad, object_dark, ...)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dense-leds", action="store_true", help="composite whole frames at LED switching instants")
    ap.add_argument("--realism", default=RigConfig.realism, choices=("clean", "real"),
                    help=f"RigConfig.realism (default the rig's, {RigConfig.realism!r})")
    ap.add_argument("--phenomena", action="store_true", help="clean, real and real minus each phenomenon")
    ap.add_argument("--repeats", type=int, default=1,
                    help="--phenomena: rounds over the rows in turn; the table gives each row's median and range")
    a = ap.parse_args(argv)
    if a.seconds is not None and not 0 < a.seconds < float("inf"):
        raise ValueError(f"--seconds must be a positive number of simulated seconds, got {a.seconds}")
    if a.repeats < 1:
        raise ValueError(f"--repeats must be at least 1, got {a.repeats}")
    if a.phenomena:
        seconds = a.seconds if a.seconds is not None else 2.0
        print(f"scene {a.object}, {a.step} + {seconds:.2f} sim s, CPU time of this process, {a.repeats} round(s) "
              "over the rows in turn")
        rows = []
        for label, over, dvs in phenomena():
            rig = GraspRig(RigConfig(**{"object_name": a.object, "realism": "real", **over}), seed=a.seed)
            s = step_named(rig, a.step)
            rows.append((label, rig, s.t_start_us, min(rig.duration_us, s.t_start_us + int(seconds * 1e6)), dvs))
        speeds = {label: [] for label, *_ in rows}
        events = {}
        for _ in range(a.repeats):  # round-robin: a load that comes and goes falls on every row alike
            for label, rig, t0, t1, dvs in rows:
                r = measure(rig, t0, t1, dvs)
                speeds[label].append((t1 - t0) / 1e6 / r["cpu_s"])
                events[label] = r["events"] / ((t1 - t0) / 1e6)
        for _, rig, *_ in rows:
            rig.close()
        print(phenomena_table(speeds, events))
        return 0

    seconds = a.seconds if a.seconds is not None else 4.0
    w0, c0 = time.perf_counter(), time.process_time()
    rig = GraspRig(RigConfig(object_name=a.object, realism=a.realism), seed=a.seed)
    build_wall, build_cpu = time.perf_counter() - w0, time.process_time() - c0
    s = step_named(rig, a.step)
    t0, t1 = s.t_start_us, min(rig.duration_us, s.t_start_us + int(seconds * 1e6))
    sim_s = (t1 - t0) / 1e6
    r = measure(rig, t0, t1, sampling=SamplingParams(sparse_leds=not a.dense_leds))
    wall, cpu, n = r["wall_s"], r["cpu_s"], r["events"]
    physics_cpu = build_cpu * sim_s / (rig.duration_us / 1e6)  # the whole episode is simulated at construction
    other = wall - r["render_s"] - r["emulate_s"] - r["compose_s"]
    print(f"scene {a.object} ({a.realism}), {a.step} + {sim_s:.2f} sim s; rig construction (physics of the whole "
          f"{rig.duration_us / 1e6:.1f} s episode + IK): {build_wall:.2f} s wall, {build_cpu:.2f} s CPU")
    print(f"sim s per wall s: {sim_s / wall:.3f}   per CPU s: {sim_s / cpu:.3f}")
    print(f"events: {n:,} ({n / sim_s:,.0f} per sim s, {n / wall:,.0f} per wall s)")
    print(f"renders: {r['renders']} ({r['renders'] / wall:,.0f}/s), emulator frames: {r['feeds']} "
          f"({r['feeds'] / r['emulate_s']:,.0f} frames/s inside the emulator)")
    print("split of the recording wall time: "
          f"render {100 * r['render_s'] / wall:.0f}%, emulate {100 * r['emulate_s'] / wall:.0f}%, "
          f"composite {100 * r['compose_s'] / wall:.0f}%, other {100 * other / wall:.0f}%; "
          f"physics (at construction) {physics_cpu:.2f} CPU s for this span = {100 * physics_cpu / cpu:.1f}% of its CPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
