"""The objects' catalogue: list the generated objects of a seed range (sim.envs.procedural) with kind and
difficulty, draw a grid of them, or list the library's names (sim.envs.objects).

    python -m sim.envs.catalogue list 0-99 [--difficulty LO HI] [--json PATH]
    python -m sim.envs.catalogue figure [--out docs/figures]
    python -m sim.envs.catalogue library

A module of its own, not procedural's or objects' ``__main__``: the package sim.envs imports both, and running an
imported module with ``-m`` executes it a second time.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from evgrasp.cli import run_cli
from evgrasp.io import write_json_atomic
from sim.envs.objects import OBJECT_NAMES
from sim.envs.procedural import build_generated, expand_generated, generated_info

__all__ = ["write_figure"]


def write_figure(path, names, cols: int = 6) -> None:
    """A grid of the generated objects `names` drawn in 3D (flat-shaded faces, their own colours), with their
    kind and difficulty: docs/figures/procedural_objects.png."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    rows = -(-len(names) // cols)
    fig = plt.figure(figsize=(1.9 * cols, 2.0 * rows), dpi=80)
    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for i, n in enumerate(names):
        o, info = build_generated(n), generated_info(n)
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        shade = 0.35 + 0.65 * np.clip(o.mesh.face_normals @ light, 0, 1)
        ax.add_collection3d(Poly3DCollection(o.mesh.triangles, facecolors=np.array(o.rgba[:3]) * shade[:, None] * 1.6,
                                             edgecolors="none"))
        r = 0.5 * float(o.mesh.extents.max())
        c = o.mesh.bounds.mean(0)
        ax.set(xlim=(c[0] - r, c[0] + r), ylim=(c[1] - r, c[1] + r), zlim=(0, 2 * r))
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=35, azim=-60)
        ax.set_axis_off()
        ax.set_title(f"{n}\n{info.kind}, {1e3 * o.mesh.extents.max():.0f} mm, d {info.difficulty:.2f}", fontsize=7)
    fig.subplots_adjust(0, 0, 1, 0.95, 0.0, 0.15)
    fig.savefig(path)
    plt.close(fig)


def _main(argv=None):
    """python -m sim.envs.catalogue list 0-99 [--difficulty LO HI] | figure [--out docs/figures] | library"""
    ap = argparse.ArgumentParser(description="objects: list generated ones with kind and difficulty, draw a grid "
                                             "of them, or list the library's names")
    sub = ap.add_subparsers(dest="cmd", required=True)
    ls = sub.add_parser("list", help="names, kinds and difficulty of a seed range")
    ls.add_argument("range", help="seeds A-B (inclusive), e.g. 0-99")
    ls.add_argument("--difficulty", nargs=2, type=float, default=None, metavar=("LO", "HI"))
    ls.add_argument("--json", default=None, metavar="PATH", help="also write the listed objects' GenInfo as JSON")
    fg = sub.add_parser("figure", help="procedural_objects.png: the first 24 generated objects")
    fg.add_argument("--out", default="docs/figures")
    sub.add_parser("library", help="the library objects' names, one per line")
    a = ap.parse_args(argv)
    if a.cmd == "library":
        print("\n".join(OBJECT_NAMES))
        return
    if a.cmd == "figure":
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        write_figure(out / "procedural_objects.png", expand_generated("gen:0-23"))
        print(f"wrote {out / 'procedural_objects.png'}")
        return
    if a.difficulty is not None and not a.difficulty[0] < a.difficulty[1]:
        raise ValueError(f"--difficulty LO HI needs LO < HI (objects with LO <= difficulty < HI), got {a.difficulty}")
    names = expand_generated(f"gen:{a.range}")
    t0 = time.perf_counter()
    kept = []
    for n in names:
        info = generated_info(n)
        if a.difficulty is None or a.difficulty[0] <= info.difficulty < a.difficulty[1]:
            kept.append(dataclasses.asdict(info))
            print(f"{n} {info.kind:12s} difficulty {info.difficulty:.2f} complexity {info.complexity_bits:.2f} bits "
                  f"attempt {info.attempt} {' '.join(info.parts)}")
    print(f"{len(kept)} of {len(names)} objects in {time.perf_counter() - t0:.1f} s")
    if a.json:
        write_json_atomic(Path(a.json), kept)


if __name__ == "__main__":
    raise SystemExit(run_cli(_main))
