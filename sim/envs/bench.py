"""Render and simulation timings of the default scene: ``python -m sim.envs.bench``
(``--grasps``: the grasp labeller's statistics and time per object instead; ``--visibility``: how
well the camera sees the placed LED layouts of each family's first object, docs/scene.md).

Prints the time per wrist-camera frame at the camera's resolution (RGB, depth, segmentation,
LED layers, brute-force intensity), compositing and ground truth per sample, the physics step
time, and the share of each in one simulated millisecond at one render per millisecond.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from sim.envs import GraspRig, RigConfig, compose
from sim.envs.grasps import grasp_candidates
from sim.envs.objects import FAMILIES, OBJECT_NAMES, build_object


def grasp_stats():
    """Per-object grasp candidates (good count, bad reasons) and the labeller's time."""
    t_all, counts = 0.0, {}
    for name in OBJECT_NAMES:
        obj = build_object(name)
        t0 = time.perf_counter()
        g = grasp_candidates(obj, np.random.default_rng(0))
        dt = time.perf_counter() - t0
        t_all += dt
        for r in g.reason:
            counts[r] = counts.get(r, 0) + 1
        print(f"{name:12s} {dt * 1e3:7.1f} ms  good {int(g.good.sum())}  bad {list(g.reason[int(g.good.sum()):])}")
    print(f"total {t_all:.2f} s for {len(OBJECT_NAMES)} objects; grasps by reason {counts}")


def visibility_stats(seed: int = 0, realism: str = "real"):
    """Per family's first object: how many good / bad candidates meet ``led_min_visible`` and the
    share of the period the least-seen LED of each placed layout is seen."""
    met = {"good": 0, "bad": 0}
    for fam in FAMILIES:
        rig = GraspRig(RigConfig(object_name=f"{fam}_00", realism=realism), seed=seed)
        least, need = rig.candidate_visibility.min(axis=1), rig.config.led_min_visible
        cells = []
        for k, sel in (("good", rig.grasps_good), ("bad", ~rig.grasps_good)):
            placed = float(rig.led_visibility[k].min())
            met[k] += placed >= need
            cells.append(f"{k} {int(np.sum(least[sel] >= need))}/{int(sel.sum())} eligible, placed {placed:.2f}")
        print(f"{fam + '_00':16s} " + "; ".join(cells))
        rig.close()
    print(f"layouts meeting led_min_visible: good {met['good']}/{len(FAMILIES)}, bad {met['bad']}/{len(FAMILIES)}")


def _per_call(fn, ts):
    """-> (wall s, CPU s of this process incl. the GL rasteriser threads) per call."""
    fn(int(ts[0]))  # warm-up (GL context, buffers, numba)
    t, c = time.perf_counter(), time.process_time()
    for x in ts:
        fn(int(x))
    return (time.perf_counter() - t) / len(ts), (time.process_time() - c) / len(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="mug_00", help="object name (default mug_00)")
    ap.add_argument("--frames", type=int, default=200, help="frames per measurement (default 200)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--realism", default=RigConfig.realism, choices=("clean", "real"),
                    help=f"RigConfig.realism: clean or real (textures, LED optics, ...; default the rig's, "
                         f"{RigConfig.realism!r})")
    ap.add_argument("--grasps", action="store_true", help="the grasp labeller's statistics per object instead")
    ap.add_argument("--visibility", action="store_true", help="the placed LED layouts' visibility per family instead")
    a = ap.parse_args(argv)
    if a.grasps:
        return grasp_stats()
    if a.visibility:
        return visibility_stats(a.seed, a.realism)

    t = time.perf_counter()
    rig = GraspRig(RigConfig(object_name=a.object, realism=a.realism), seed=a.seed)
    build = time.perf_counter() - t
    cam = rig.camera
    step_us = rig.timing["physics_s"] / rig.timing["physics_steps"] * 1e6
    print(f"scene: {a.object} ({a.realism}, table {rig.table_texture or 'plain'}), {cam.width}x{cam.height}, "
          f"{rig.model.ngeom} geoms, "
          f"episode {rig.duration_us / 1e6:.1f} s "
          f"(+{-rig.t0_us / 1e6:.1f} s settle), physics dt {rig.dt_us} us")
    print(f"construction {build:.2f} s: IK {rig.timing['ik_s']:.2f} s, physics {rig.timing['physics_s']:.2f} s "
          f"({rig.timing['physics_steps']} steps, {step_us:.1f} us/step incl. Python loop)")

    rng = np.random.default_rng(0)
    led = [s for s in rig.steps if s.leds is not None][0]
    ts = np.sort(rng.integers(led.t_start_us, led.t_end_us, a.frames))
    rows = {
        "render RGB": lambda x: rig.render_rgb(x),
        "render depth": lambda x: rig.render_depth(x),
        "render segmentation": lambda x: rig.render_segmentation(x),
        "layers (RGB + intensity + LED ids)": lambda x: rig.layers(x),
        "intensity (brute force)": lambda x: rig.intensity(x),
    }
    res = {k: _per_call(f, ts) for k, f in rows.items()}
    L = rig.layers(int(ts[0]))
    states = rng.random((len(ts), 4)) < 0.5
    res["compose (LED switch frame)"] = _per_call(lambda x: compose(L, states[x % len(ts)]), np.arange(len(ts)))
    gt_t = np.arange(led.t_start_us, led.t_start_us + 1000 * a.frames, 1000)
    w, c = _per_call(lambda x: rig.ground_truth(gt_t), [0])
    res["ground truth (per 1 ms sample)"] = (w / len(gt_t), c / len(gt_t))
    print(f"{'per call':38s} {'wall ms':>8s} {'CPU ms':>8s}")
    for k, (w, c) in res.items():
        print(f"{k:38s} {w * 1e3:8.3f} {c * 1e3:8.3f}")
    phys_s = step_us * 1e-6 * (1000 / rig.dt_us)  # physics time per simulated ms
    for k in ("render RGB", "render depth", "render segmentation", "layers (RGB + intensity + LED ids)"):
        tot = phys_s + res[k][0]
        print(f"one simulated ms + one {k.split(' (')[0].replace('render ', '')} frame: {tot * 1e3:.2f} ms wall, "
              f"physics {100 * phys_s / tot:.1f} %, rendering {100 * res[k][0] / tot:.1f} %")
    rig.close()


if __name__ == "__main__":
    main()
