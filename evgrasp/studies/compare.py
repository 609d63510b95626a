"""Two evaluations of the same test objects compared object by object (for example a detector trained on the clean
world against one trained on the realistic world, or two training settings), each side one run or several runs
of its settings from different training seeds.

Frames of one object are near-duplicates of each other, so a binomial interval over frames is too narrow for a
difference between runs.  Here the unit is the object: the interval of a score, and of the paired difference B − A,
comes from resampling the test objects with replacement (``evgrasp.metrics.object_bootstrap``, the interval the
evaluation's tables give "by object"), each object weighted by its frames.  That covers the test objects, not the
training: two checkpoints of the same settings from different seeds differed by 4.7 points [−9.3, −0.5] on 19 test
objects (docs/validation_detection.md).  Give a side several runs (comma-separated) and each resample also draws
that side's runs with replacement (a two-level bootstrap: objects shared by every run, runs within their side), so
the interval holds the spread between seeds as well.  With few runs it is approximate (the draw of m runs gives the
seeds' effect (m − 1) / m of its variance, and the object-by-run noise is counted in both draws), so the runs' own
scores are printed beside it.

A run may also be the folds of one split joined by '+' (``F0/results.json+F1/results.json``): their test objects
are disjoint (checked as ``studies.folds`` does), so together they are one evaluation of all their objects.  With
``--common`` the comparison keeps the objects both sides test and drops the rest (say, object-wise folds 0–2
against all five family-wise folds: the same objects held out alone and with their kind).  Paths may not contain
commas or '+'.

    python -m evgrasp.studies.compare A/results.json B/results.json [--names clean,real] [--source gt] [--json F]
    python -m evgrasp.studies.compare A1/results.json,A2/results.json B1/results.json,B2/results.json
    python -m evgrasp.studies.compare OW0/results.json+OW1/results.json FW0/results.json+...+FW4/results.json --common
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from evgrasp.cli import check_output_file, run_cli
from evgrasp.io import write_json_atomic
from evgrasp.metrics import pct_mean_interval, two_level_bootstrap
from evgrasp.studies.folds import check_folds, check_per_object, fold_scores, read_json, single_run


def per_object(results: dict, source: str) -> dict:
    """{object: {"frames": n, scorer: top-1 at (25 %, 30°)}} of an evaluation's single run (evaluate's results.json)."""
    r = single_run(results)
    if source not in r["by_source"]:
        raise ValueError(f"the results have no per-object scores against '{source}'; choose --source from "
                         f"{sorted(r['by_source'])}")
    return check_per_object(r["by_source"][source].get("per_object"))


def _differs(r: dict, ref: dict) -> str | None:
    """How two evaluations' per-object scores differ in what they test: "objects", "frames" or None."""
    if set(r) != set(ref):
        return "objects"
    return "frames" if any(r[o]["frames"] != ref[o]["frames"] for o in r) else None


def _runs(side, name: str) -> list:
    """A side's per-object dicts (one dict: one run), checked to test the same objects and frames."""
    side = [side] if isinstance(side, dict) else list(side)
    if not side:
        raise ValueError(f"side {name} has no runs")
    for i, r in enumerate(side[1:], 2):
        if _differs(r, side[0]):
            raise ValueError(f"run {i} of side {name} tests other objects or frames than its first; give a side runs "
                             "of one split and fold on the same dataset")
    return side


def common_objects(a, b) -> tuple:
    """Both sides (:func:`compare`'s ``a`` and ``b``) cut to the objects every run of both tests."""
    a, b = ([x] if isinstance(x, dict) else list(x) for x in (a, b))
    keep = set.intersection(*(set(r) for r in a + b))
    if not keep:
        raise ValueError("the two sides test no object in common; --common needs evaluations that share objects")
    return tuple([{o: r[o] for o in sorted(keep)} for r in side] for side in (a, b))


def compare(a, b, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Per scorer (the detector and each baseline): A's and B's intervals and the paired B − A.  ``a`` and ``b``:
    one evaluation's per-object scores (:func:`per_object`) or a list of them (runs of one setting from different
    training seeds), resampled as :func:`two_level_bootstrap` does; objects B better / A better compare the
    per-object means over each side's runs.  Both must test the same objects (:func:`common_objects` cuts them to
    those they share)."""
    a, b = _runs(a, "A"), _runs(b, "B")
    differs = _differs(b[0], a[0])
    if differs == "objects":
        raise ValueError(f"the two evaluations test different objects ({len(set(a[0]) ^ set(b[0]))} not in both); "
                         "compare runs of the same split and fold on datasets of the same objects, or pass "
                         "--common to compare the objects both test")
    if differs == "frames":
        raise ValueError("the two evaluations test different frames of the same objects; build both datasets with "
                         "the same protocol")
    objs = sorted(a[0])
    w = np.array([a[0][o]["frames"] for o in objs])
    out = {"n_objects": len(objs), "n_frames": int(w.sum()), "runs": {"a": len(a), "b": len(b)}}
    have = [set(r[o]) for r in a + b for o in objs]  # scorers every run has for every object, in A's order
    scorers = [k for k in a[0][objs[0]] if k != "frames" and all(k in h for h in have)]
    col = {s: {k: np.array([[r[o][k] for o in objs] for r in runs]) for k in scorers} for s, runs in
           (("a", a), ("b", b))}
    for scorer in scorers:
        sa, sb = col["a"][scorer], col["b"][scorer]
        boot = two_level_bootstrap(sa, sb, w, n_boot, seed)
        mean_a, mean_b = sa.mean(0), sb.mean(0)  # per object, over each side's runs
        out[scorer] = {**boot, "a_runs": list(sa @ w / w.sum()), "b_runs": list(sb @ w / w.sum()),
                       "objects_b_better": int((mean_b > mean_a).sum()),
                       "objects_a_better": int((mean_a > mean_b).sum())}
    baselines = [k for k in scorers if k != "detector"]
    if "detector" in scorers and baselines:  # each side's margin over its best baseline, resampled the same way
        base = {side: max(baselines, key=lambda k: out[k][side][0]) for side in ("a", "b")}
        d = {side: col[side]["detector"] - col[side][base[side]] for side in base}
        margins = two_level_bootstrap(d["a"], d["b"], w, n_boot, seed)  # each side's own run draws
        for side in base:
            out[f"margin_{side}"] = {"over": base[side], "interval": margins[side]}
    return out


def table(c: dict, names: tuple[str, str]) -> str:
    """Markdown: a row per scorer, top-1 (%) [95 % interval] of A, B and B − A; then each side's runs and its
    margin over its best baseline."""
    a, b = names
    rows = [f"| scorer | {a} | {b} | {b} − {a} | objects {b} better / {a} better |", "|---|---|---|---|---|"]
    pct = pct_mean_interval
    rows += [f"| {k} | {pct(v['a'])} | {pct(v['b'])} | {pct(v['b_minus_a'], '+')} | {v['objects_b_better']} / "
             f"{v['objects_a_better']} |" for k, v in c.items() if isinstance(v, dict) and "b_minus_a" in v]
    for side, name in (("a", a), ("b", b)):
        if c.get("runs", {}).get(side, 1) > 1 and "detector" in c:
            rows.append(f"\n{name}: {c['runs'][side]} runs, detector "
                        + ", ".join(f"{100 * x:.1f}" for x in c["detector"][f"{side}_runs"]))
        if f"margin_{side}" in c:
            rows.append(f"\n{name}: the detector's margin over its best baseline ({c[f'margin_{side}']['over']}) "
                        f"{pct_mean_interval(c[f'margin_{side}']['interval'], '+')} points")
    return "\n".join(rows)


def _read(path: str, source: str) -> dict:
    """One run's per-object scores: an evaluation, or folds of one split joined by '+' (their objects together)."""
    def load(p, read):
        if not p:
            raise ValueError(f"{path!r} has an empty part; join results.json files with '+', e.g. F0.json+F1.json")
        try:
            return read(read_json(p), source)
        except ValueError as e:
            raise ValueError(f"{p}: {e}") from None

    parts = path.split("+")
    if len(parts) == 1:
        return load(path, per_object)
    folds = [load(p, fold_scores) for p in parts]
    check_folds(folds, [f["per_object"] for f in folds])
    return {o: v for f in folds for o, v in f["per_object"].items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", help="results.json of evaluate (one run), or several runs of one setting, comma-separated; "
                              "a run may be the folds of one split joined by '+'")
    ap.add_argument("b", help="the same for B (the same test objects)")
    ap.add_argument("--names", default="A,B", help="two names for the table, comma-separated")
    ap.add_argument("--source", default="gt", help="annotation source scored against (gt or tracked)")
    ap.add_argument("--boot", type=int, default=10_000, help="bootstrap resamples")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="also write the comparison here")
    ap.add_argument("--common", action="store_true", help="compare only the objects both sides test")
    a = ap.parse_args(argv)
    if a.boot < 100:
        raise ValueError(f"--boot must be at least 100 resamples, got {a.boot}")
    check_output_file(a.json, "--json")
    names = tuple(a.names.split(","))
    if len(names) != 2:
        raise ValueError(f"--names takes two names separated by a comma, got {a.names!r}")
    sides = [[_read(p, a.source) for p in s.split(",") if p] for s in (a.a, a.b)]
    dropped = ""
    if a.common:
        n = [len(set().union(*map(set, side))) for side in sides]
        sides = common_objects(*sides)
        k = len(sides[0][0])
        dropped = f" (the {k} both test; {n[0] - k} of A's and {n[1] - k} of B's left out)"
    c = compare(*sides, n_boot=a.boot, seed=a.seed)
    runs = "" if max(c["runs"].values()) == 1 else f", runs resampled within each side ({c['runs']['a']} / " \
                                                    f"{c['runs']['b']})"
    print(f"{c['n_objects']} test objects{dropped}, {c['n_frames']} frames; top-1 at (25%, 30°) against '{a.source}', "
          f"object-bootstrap 95 % intervals ({a.boot} resamples{runs})")
    print(table(c, names))
    if a.json:
        write_json_atomic(Path(a.json), c, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
