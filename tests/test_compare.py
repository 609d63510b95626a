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
