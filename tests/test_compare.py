"""Object-by-object comparison of two evaluations (evgrasp.studies.compare)."""
import json

import numpy as np
import pytest

from evgrasp.metrics import object_bootstrap
from evgrasp.studies.compare import compare, main


def test_bootstrap_interval_matches_the_normal_one_of_many_equal_objects():
    s = np.random.default_rng(3).uniform(0, 1, 60)
    mean, lo, hi = object_bootstrap(s, np.full(60, 400), n_boot=40_000)
    half = 1.959964 * s.std() / np.sqrt(len(s))  # the bootstrap's spread of a mean: sd (ddof 0) / sqrt(n)
    assert mean == pytest.approx(s.mean())
    assert lo == pytest.approx(s.mean() - half, abs=0.1 * half) and hi == pytest.approx(s.mean() + half, abs=0.1 * half)


def test_the_point_is_frame_weighted_and_a_constant_difference_has_no_spread():
    a = {"x": {"frames": 100, "detector": 0.2}, "y": {"frames": 300, "detector": 0.6}}
    b = {o: {"frames": v["frames"], "detector": v["detector"] + 0.05} for o, v in a.items()}
    c = compare(a, b, n_boot=500)
    assert c["detector"]["a"][0] == pytest.approx((100 * 0.2 + 300 * 0.6) / 400)
    assert c["detector"]["b_minus_a"] == pytest.approx((0.05, 0.05, 0.05))
    assert (c["detector"]["objects_b_better"], c["detector"]["objects_a_better"]) == (2, 0)
    with pytest.raises(ValueError, match="different objects"):
        compare(a, {"x": b["x"], "z": b["y"]})


def test_cli_reads_two_evaluations(tmp_path, capsys):
    paths = []
    for name, shift in (("a", 0.0), ("b", 0.1)):
        per = {f"o{i}": {"frames": 400, "detector": 0.5 + 0.02 * i + shift, "mean_centre": 0.4} for i in range(5)}
        p = tmp_path / f"{name}.json"
        p.write_text(json.dumps({"runs": [{"by_source": {"gt": {"per_object": per}}}]}))
        paths.append(str(p))
    assert main(paths + ["--names", "clean,real", "--json", str(tmp_path / "c.json")]) == 0
    out = capsys.readouterr().out
    assert "| detector | 54.0 [" in out and "| +10.0 [+10.0, +10.0] | 5 / 0 |" in out
    assert "| mean_centre | 40.0 [40.0, 40.0] | 40.0 [40.0, 40.0] | +0.0 [+0.0, +0.0] | 0 / 0 |" in out
    assert json.loads((tmp_path / "c.json").read_text())["n_objects"] == 5
    with pytest.raises(ValueError, match="choose --source"):
        main(paths + ["--source", "tracked"])


def test_margin_is_over_each_runs_best_baseline_object_by_object():
    a = {o: {"frames": 200, "detector": d, "mean_centre": m, "train_mean": t}
         for o, d, m, t in (("x", 0.9, 0.5, 0.7), ("y", 0.7, 0.5, 0.6), ("z", 0.8, 0.5, 0.8))}
    c = compare(a, a, n_boot=2000)
    assert c["margin_a"]["over"] == "train_mean"  # 70 % against mean_centre's 50 %
    m, lo, hi = c["margin_a"]["interval"]
    assert m == pytest.approx(0.1) and lo == pytest.approx(0.0) and hi == pytest.approx(0.2)  # per object 0.2, 0.1, 0


def _side(*scores, frames=(100, 300)):
    return [{f"o{i}": {"frames": f, "detector": s[i]} for i, f in enumerate(frames)} for s in scores]


def test_one_run_per_side_is_the_paired_object_bootstrap():
    rng = np.random.default_rng(5)
    frames = rng.integers(50, 400, 9)
    a, b = ({f"o{i}": {"frames": int(f), "detector": float(s)} for i, (f, s) in
             enumerate(zip(frames, rng.uniform(0, 1, 9)))} for _ in range(2))
    c = compare(a, [b], n_boot=3000, seed=7)
    objs = sorted(a)
    w = np.array([a[o]["frames"] for o in objs])
    sa, sb = (np.array([r[o]["detector"] for o in objs]) for r in (a, b))
    for key, ref in (("a", sa), ("b", sb), ("b_minus_a", sb - sa)):
        assert c["detector"][key] == pytest.approx(object_bootstrap(ref, w, 3000, 7), abs=1e-12)
    assert c["runs"] == {"a": 1, "b": 1}


def test_runs_are_drawn_within_a_side():
    # B's two runs are A's single run plus 0.02 and plus 0.10 on every object: the object draw cancels in B - A and
    # the run draw gives 0.02, 0.06 or 0.10 with chances 1/4, 1/2, 1/4
    a = _side((0.3, 0.7))
    b = _side((0.32, 0.72), (0.40, 0.80))
    d = compare(a, b, n_boot=4000)["detector"]
    assert d["b_minus_a"] == pytest.approx((0.06, 0.02, 0.10))
    assert d["b_runs"] == pytest.approx([(100 * 0.32 + 300 * 0.72) / 400, (100 * 0.40 + 300 * 0.80) / 400])


def test_two_level_interval_matches_the_enumerated_resamples():
    from itertools import product
    from evgrasp.studies.compare import two_level_bootstrap
    a = np.array([[0.2, 0.9], [0.5, 0.6]])
    b = np.array([[0.1, 0.7], [0.8, 0.95]])
    w = np.array([1.0, 3.0])
    exact = []
    for objs, ra, rb in product(product(range(2), repeat=2), product(range(2), repeat=2), product(range(2), repeat=2)):
        o, ww = list(objs), w[list(objs)]
        side = lambda x, r: np.mean([(x[i, o] * ww).sum() / ww.sum() for i in r])  # noqa: E731
        exact.append(side(b, rb) - side(a, ra))
    lo, hi = np.quantile(exact, [0.1, 0.9], method="inverted_cdf")  # 6.4, 57.6 of 64 outcomes: not on a boundary
    m, blo, bhi = two_level_bootstrap(a, b, w, n_boot=40_000, seed=1, level=0.8)["b_minus_a"]
    assert m == pytest.approx((b @ w).mean() / 4 - (a @ w).mean() / 4)
    assert (blo, bhi) == pytest.approx((lo, hi), abs=0.01)


def test_cli_takes_several_runs_per_side(tmp_path, capsys):
    paths = []
    for name, shift in (("a1", 0.0), ("a2", 0.04), ("b", 0.1)):
        per = {f"o{i}": {"frames": 400, "detector": 0.5 + 0.02 * i + shift} for i in range(4)}
        p = tmp_path / f"{name}.json"
        p.write_text(json.dumps({"runs": [{"by_source": {"gt": {"per_object": per}}}]}))
        paths.append(str(p))
    assert main([f"{paths[0]},{paths[1]}", paths[2]]) == 0
    out = capsys.readouterr().out
    assert "runs resampled within each side (2 / 1)" in out and "A: 2 runs, detector 53.0, 57.0" in out
    assert "| +8.0 [+6.0, +10.0] |" in out  # B - mean(A) = 0.08; one A run drawn twice: 0.10 or 0.06
    other = {"o9": {"frames": 400, "detector": 0.5}}
    (tmp_path / "x.json").write_text(json.dumps({"runs": [{"by_source": {"gt": {"per_object": other}}}]}))
    with pytest.raises(ValueError, match="run 2 of side A tests other objects"):
        main([f"{paths[0]},{tmp_path / 'x.json'}", paths[2]])
    with pytest.raises(ValueError, match=r"a1\.json: the results have no per-object scores against 'tracked'"):
        main([f"{paths[0]},{paths[1]}", paths[2], "--source", "tracked"])


def test_only_the_scorers_every_run_has_are_compared():
    a = {o: {"frames": 100, "detector": d, "nearest_neighbour": 0.5} for o, d in (("x", 0.6), ("y", 0.8))}
    older = {o: {"frames": 100, "detector": v["detector"]} for o, v in a.items()}  # an evaluation without the NN
    c = compare(a, [a, older], n_boot=200)
    assert "detector" in c and "nearest_neighbour" not in c and "margin_a" not in c


def _folds_results(tmp_path, name, split, folds):
    """results.json files of hand-made fold evaluations: folds = {fold: {object: detector score}}, 100 frames each."""
    paths = []
    for fold, scores in folds.items():
        per = {o: {"frames": 100, "detector": d, "train_mean": 0.5} for o, d in scores.items()}
        p = tmp_path / f"{name}{fold}.json"
        p.write_text(json.dumps({"runs": [{"dataset": "/d", "split": split, "fold": fold,
                                            "by_source": {"gt": {"per_object": per}}}]}))
        paths.append(str(p))
    return "+".join(paths)


def test_folds_joined_by_plus_are_one_run_and_common_keeps_the_shared_objects(tmp_path, capsys):
    """Object-wise folds {x, y} and {z} against family-wise folds {x, w} and {y, z}: with --common the
    comparison is over x, y, z (w left out), the same as compare() of the dicts cut by hand."""
    ow = _folds_results(tmp_path, "ow", "object_wise", {0: {"x": 0.9, "y": 0.6}, 1: {"z": 0.8}})
    fw = _folds_results(tmp_path, "fw", "family_wise", {0: {"x": 0.7, "w": 0.1}, 1: {"y": 0.6, "z": 0.5}})
    with pytest.raises(ValueError, match="different objects.*--common"):
        main([ow, fw])
    assert main([ow, fw, "--common", "--names", "object-wise,family-wise", "--json", str(tmp_path / "c.json")]) == 0
    out = capsys.readouterr().out
    assert "3 test objects (the 3 both test; 0 of A's and 1 of B's left out)" in out
    c = json.loads((tmp_path / "c.json").read_text())
    cut = lambda d: {o: {"frames": 100, "detector": v, "train_mean": 0.5} for o, v in d.items()}  # noqa: E731
    ref = compare(cut({"x": 0.9, "y": 0.6, "z": 0.8}), cut({"x": 0.7, "y": 0.6, "z": 0.5}))
    assert c["detector"]["b_minus_a"] == pytest.approx(ref["detector"]["b_minus_a"])
    assert c["detector"]["b_minus_a"][0] == pytest.approx(-(0.2 + 0.0 + 0.3) / 3)
    overlapping = _folds_results(tmp_path, "bad", "object_wise", {0: {"x": 0.9}, 1: {"x": 0.8}})
    with pytest.raises(ValueError, match="x is a test object of folds 0 and 1"):
        main([overlapping, fw, "--common"])
    disjoint = _folds_results(tmp_path, "far", "object_wise", {0: {"v": 0.9}, 1: {"u": 0.8}})
    with pytest.raises(ValueError, match="no object in common"):
        main([disjoint, fw, "--common"])
