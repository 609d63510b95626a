"""Two evaluations of the same test objects compared object by object (for example a detector trained on the clean
world against one trained on the realistic world, or two training seeds).

Frames of one object are near-duplicates of each other, so a binomial interval over frames is too narrow for a
difference between runs.  Here the unit is the object: the interval of a score, and of the paired difference B − A,
comes from resampling the test objects with replacement (``evgrasp.metrics.object_bootstrap``, the interval the
evaluation's tables give "by object"), each object weighted by its frames.  It covers the test objects, not the
training: two checkpoints of the same settings from different seeds differed by 4.7 points [−9.3, −0.5] on 19 test
objects (docs/validation_detection.md), so a difference between two settings needs several seeds of each.

    python -m evgrasp.studies.compare A/results.json B/results.json [--names clean,real] [--source gt] [--json F]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from evgrasp.cli import run_cli
from evgrasp.io import write_json_atomic
from evgrasp.metrics import object_bootstrap


def per_object(results: dict, source: str) -> dict:
    """{object: {"frames": n, scorer: top-1 at (25 %, 30°)}} of an evaluation's single run (evaluate's results.json)."""
    runs = results["runs"]
    if len(runs) != 1:
        raise ValueError(f"the results hold {len(runs)} runs; compare one run's evaluation (evaluate RUN/last.pt)")
    try:
        return runs[0]["by_source"][source]["per_object"]
    except KeyError:
        raise ValueError(f"the results have no per-object scores against '{source}'; choose --source from "
                         f"{sorted(runs[0]['by_source'])}") from None


def compare(a: dict, b: dict, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Per scorer (the detector and each baseline): A's and B's object-bootstrap intervals and the paired B − A."""
    if set(a) != set(b):
        raise ValueError(f"the two evaluations test different objects ({len(set(a) ^ set(b))} not in both); compare "
                         "runs of the same split and fold on datasets of the same objects")
    objs = sorted(a)
    if any(a[o]["frames"] != b[o]["frames"] for o in objs):
        raise ValueError("the two evaluations test different frames of the same objects; build both datasets with "
                         "the same protocol")
    w = np.array([a[o]["frames"] for o in objs])
    out = {"n_objects": len(objs), "n_frames": int(w.sum())}
    scorers = [k for k in a[objs[0]] if k != "frames"]
    for scorer in scorers:
        sa, sb = (np.array([r[o][scorer] for o in objs]) for r in (a, b))
        out[scorer] = {"a": object_bootstrap(sa, w, n_boot, seed), "b": object_bootstrap(sb, w, n_boot, seed),
                       "b_minus_a": object_bootstrap(sb - sa, w, n_boot, seed),
                       "objects_b_better": int((sb > sa).sum()), "objects_a_better": int((sa > sb).sum())}
    baselines = [k for k in scorers if k != "detector"]
    if "detector" in scorers and baselines:  # each run's margin over its best baseline, resampled by object as well
        for side, r in (("a", a), ("b", b)):
            base = max(baselines, key=lambda k: out[k][side][0])
            d = np.array([r[o]["detector"] - r[o][base] for o in objs])
            out[f"margin_{side}"] = {"over": base, "interval": object_bootstrap(d, w, n_boot, seed)}
    return out


def _pct(interval: tuple, sign: str = "") -> str:
    m, lo, hi = (100 * x for x in interval)
    return f"{m:{sign}.1f} [{lo:{sign}.1f}, {hi:{sign}.1f}]"


def table(c: dict, names: tuple[str, str]) -> str:
    """Markdown: a row per scorer, top-1 (%) [object-bootstrap 95 % interval] of A, B and B − A; then the margins."""
    a, b = names
    rows = [f"| scorer | {a} | {b} | {b} − {a} | objects {b} better / {a} better |", "|---|---|---|---|---|"]
    rows += [f"| {k} | {_pct(v['a'])} | {_pct(v['b'])} | {_pct(v['b_minus_a'], '+')} | {v['objects_b_better']} / "
             f"{v['objects_a_better']} |" for k, v in c.items() if isinstance(v, dict) and "b_minus_a" in v]
    rows += [f"\n{name}: the detector's margin over its best baseline ({c[f'margin_{side}']['over']}) "
             f"{_pct(c[f'margin_{side}']['interval'], '+')} points" for side, name in (("a", a), ("b", b))
             if f"margin_{side}" in c]
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", help="results.json of evaluate (one run)")
    ap.add_argument("b", help="results.json of evaluate (one run, the same test objects)")
    ap.add_argument("--names", default="A,B", help="two names for the table, comma-separated")
    ap.add_argument("--source", default="gt", help="annotation source scored against (gt or tracked)")
    ap.add_argument("--boot", type=int, default=10_000, help="bootstrap resamples")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="also write the comparison here")
    a = ap.parse_args(argv)
    names = tuple(a.names.split(","))
    if len(names) != 2:
        raise ValueError(f"--names takes two names separated by a comma, got {a.names!r}")
    res = [per_object(json.loads(Path(p).read_text()), a.source) for p in (a.a, a.b)]
    c = compare(*res, n_boot=a.boot, seed=a.seed)
    print(f"{c['n_objects']} test objects, {c['n_frames']} frames; top-1 at (25%, 30°) against '{a.source}', "
          f"object-bootstrap 95 % intervals ({a.boot} resamples)")
    print(table(c, names))
    if a.json:
        write_json_atomic(Path(a.json), c, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
