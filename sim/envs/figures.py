"""Scene figures for docs/scene.md: ``python -m sim.envs.figures [--out docs/figures]``.

scene_outside.png: the rig from outside during the led_good step.
scene_wrist.png: wrist-camera views (LEDs lit) of a few objects in the led_good, led_bad and
object_bright steps, with the projected LED positions marked.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sim.envs import GraspRig, RigConfig

OBJECTS = ("mug_00", "hammer_00", "bottle_02", "torus_00")


def _mark(img, uv, colour=(255, 255, 255)):
    """Draw small crosses at pixel positions (OpenCV convention) into a uint8 image, in place."""
    h, w = img.shape[:2]
    for u, v in np.rint(uv).astype(int):
        for du, dv in [(-3, 0), (-2, 0), (2, 0), (3, 0), (0, -3), (0, -2), (0, 2), (0, 3)]:
            if 0 <= u + du < w and 0 <= v + dv < h:
                img[v + dv, u + du] = colour


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/figures")
    a = ap.parse_args(argv)
    import matplotlib.pyplot as plt

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, name in enumerate(OBJECTS):
        rig = GraspRig(RigConfig(object_name=name), seed=i)
        if i == 0:
            t = rig.steps[0].t_start_us + rig.motion_period_us // 4
            plt.imsave(out / "scene_outside.png", rig.render_outside(t, width=480, height=360))
        row = []
        for step in rig.steps[0], rig.steps[1], rig.steps[3]:
            t = step.t_start_us + rig.motion_period_us // 3
            img = rig.render_rgb(t, np.ones(4, bool))
            if step.leds is not None:
                gt = rig.ground_truth([t])
                _mark(img, gt["led_px"][0][gt["led_visible"][0]])
            row.append(img)
            row.append(np.full((img.shape[0], 2, 3), 255, np.uint8))
        rows.append(np.concatenate(row[:-1], axis=1))
        rows.append(np.full((2, rows[-1].shape[1], 3), 255, np.uint8))
        rig.close()
    plt.imsave(out / "scene_wrist.png", np.concatenate(rows[:-1], axis=0))
    print(f"wrote {out / 'scene_outside.png'} and {out / 'scene_wrist.png'}")


if __name__ == "__main__":
    main()
