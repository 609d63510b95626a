"""Folds of one split pooled into one cross-validated score (evgrasp.studies.folds)."""
import json

import numpy as np
import pytest

from evgrasp.metrics import object_bootstrap
from evgrasp.studies.folds import fold_scores, main, pool


def _results(fold, per, split="family_wise", dataset="/d", all_labels=None):
    run = {"dataset": dataset, "split": split, "fold": fold, "by_source": {"gt": {"per_object": per}}}
    if all_labels is not None:
        run["by_source_all_labels"] = {"gt": {"per_object": all_labels}}
    return {"runs": [run]}


F0 = {"a": {"frames": 100, "detector": 0.5, "train_mean": 1.0},
      "b": {"frames": 300, "detector": 0.7, "train_mean": 0.9}}
F1 = {"c": {"frames": 200, "detector": 0.8, "train_mean": 0.1}}


def test_pooled_scores_are_frame_weighted_over_every_fold_and_match_the_object_bootstrap():
    p = pool([fold_scores(_results(0, F0)), fold_scores(_results(1, F1))], n_boot=2000, seed=3)
    assert (p["n_objects"], p["n_frames"], p["folds"]) == (3, 600, [0, 1])
    det, tm = p["scorers"]["detector"], p["scorers"]["train_mean"]
    assert det["pooled"][0] == pytest.approx((100 * 0.5 + 300 * 0.7 + 200 * 0.8) / 600)  # 0.7
    assert det["folds"] == pytest.approx([(50 + 210) / 400, 0.8])
    assert tm["pooled"][0] == pytest.approx((100 + 270 + 20) / 600) and tm["folds"] == pytest.approx([0.925, 0.1])
    w = np.array([100, 300, 200])
    assert det["pooled"] == pytest.approx(object_bootstrap([0.5, 0.7, 0.8], w, 2000, 3))
    assert p["margin"]["over"] == "train_mean"  # the only baseline
    assert p["margin"]["interval"] == pytest.approx(object_bootstrap([-0.5, -0.2, 0.7], w, 2000, 3))


def test_folds_must_be_distinct_disjoint_folds_of_one_split():
    f0, f1 = fold_scores(_results(0, F0)), fold_scores(_results(1, F1))
    with pytest.raises(ValueError, match="at least two folds"):
        pool([f0])
    with pytest.raises(ValueError, match="given twice"):
        pool([f0, fold_scores(_results(0, F1))])
    with pytest.raises(ValueError, match="a is a test object of folds 0 and 1"):
        pool([f0, fold_scores(_results(1, {"a": F0["a"]}))])
    with pytest.raises(ValueError, match="pool folds of one split of one dataset"):
        pool([f0, fold_scores(_results(1, F1, split="object_wise"))])
    with pytest.raises(ValueError, match="pool folds of one split of one dataset"):
        pool([f0, fold_scores(_results(1, F1, dataset="/other"))])
    with pytest.raises(ValueError, match="all labels"):
        fold_scores(_results(0, F0), all_labels=True)


def test_cli_pools_the_all_label_scores(tmp_path, capsys):
    paths = []
    for fold, per in ((0, F0), (1, F1)):
        full = {o: {**v, "detector": 1.0} for o, v in per.items()}
        paths.append(tmp_path / f"f{fold}.json")
        paths[-1].write_text(json.dumps(_results(fold, per, all_labels=full)))
    assert main([str(p) for p in paths] + ["--json", str(tmp_path / "p.json")]) == 0
    assert "| detector | 70.0 [" in capsys.readouterr().out
    assert json.loads((tmp_path / "p.json").read_text())["n_objects"] == 3
    assert main([str(p) for p in paths] + ["--all-labels"]) == 0
    out = capsys.readouterr().out
    assert "| detector | 100.0 [100.0, 100.0] | 100.0 | 100.0 |" in out and "(train_mean)" in out
