"""Folds of one split pooled into one cross-validated score (evgrasp.studies.folds)."""
import json

import numpy as np
import pytest

from evgrasp.metrics import object_bootstrap
from evgrasp.studies.folds import check_folds, fold_scores, main, pool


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
        check_folds([f0], [f0["per_object"]])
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


def _execution(fold, objects, det, lab, dataset="/d"):
    """An execute JSON run: per object (successes, grasps) of the detector and of the labelled good grasps."""
    def block(counts):
        per = {o: {"success": s, "n": n, "rate": s / n} for o, (s, n) in zip(objects, counts)}
        s, n = sum(c[0] for c in counts), sum(c[1] for c in counts)
        return {"success": s, "n": n, "rate": s / n, "by_object": per}
    d, lb = block(det), block(lab)
    return {"checkpoint": f"/r/f{fold}/last.pt", "dataset": dataset, "split": "family_wise", "fold": fold,
            "executed": {"detector": d}, "labelled_good": lb, "ratio_to_labelled": d["rate"] / lb["rate"]}


def test_pooled_executions_against_hand_counts_and_the_object_bootstrap():
    from evgrasp.metrics import object_bootstrap
    from evgrasp.studies.folds import executed_table, pool_executed
    runs = [_execution(0, ["a", "b"], [(3, 4), (1, 2)], [(2, 2), (1, 2)]), _execution(1, ["c"], [(2, 2)], [(3, 4)])]
    p = pool_executed(runs, n_boot=4000, seed=3)
    det, lab = p["scorers"]["detector"], p["scorers"]["labelled_good"]
    assert (det["success"], det["n"], lab["success"], lab["n"]) == (6, 8, 6, 8)
    assert det["rate"][0] == pytest.approx(0.75) and p["ratio"][0] == pytest.approx(1.0)
    assert det["folds"] == pytest.approx([4 / 6, 1.0]) and p["ratio_folds"] == pytest.approx([(4 / 6) / 0.75, 4 / 3])
    # a pooled rate is the grasp-weighted mean of the objects' rates: the object bootstrap's, draw for draw
    assert det["rate"] == pytest.approx(list(object_bootstrap([0.75, 0.5, 1.0], [4, 2, 2], 4000, 3)))
    assert lab["rate"] == pytest.approx(list(object_bootstrap([1.0, 0.5, 0.75], [2, 2, 4], 4000, 3)))
    # the ratio on the same draws, by brute force
    pick = np.random.default_rng(3).integers(0, 3, (4000, 3))
    ds, dn, ls, ln = (np.array(v, float) for v in ([3, 1, 2], [4, 2, 2], [2, 1, 3], [2, 2, 4]))
    ratios = [(ds[k].sum() / dn[k].sum()) / (ls[k].sum() / ln[k].sum()) for k in pick]
    assert p["ratio"][1:] == pytest.approx(list(np.quantile(ratios, [0.025, 0.975])))
    assert "Ratio of the detector's top-1 to the labelled good grasps: 1.000" in executed_table(p)
    assert p["per_object"]["b"] == {"fold": 0, "frames": 2, "executed": 0.5, "rectangle": None, "labelled_good": 0.5}
    with pytest.raises(ValueError, match="disjoint objects"):
        pool_executed([runs[0], _execution(1, ["a"], [(1, 1)], [(1, 1)])])
    with pytest.raises(ValueError, match="one split of one dataset"):
        pool_executed([runs[0], _execution(1, ["c"], [(1, 1)], [(1, 1)], dataset="/other")])
    old = _execution(2, ["d"], [(1, 1)], [(1, 1)])
    del old["labelled_good"]["by_object"]
    with pytest.raises(ValueError, match="run evgrasp.detect.execute again"):
        pool_executed([runs[0], old])


def test_pooled_executions_cli_and_figure(tmp_path, capsys):
    runs = [_execution(0, ["a", "b"], [(3, 4), (1, 2)], [(2, 2), (1, 2)]), _execution(1, ["c"], [(2, 2)], [(3, 4)])]
    for r, rect in zip(runs, ({"a": 0.5, "b": 1.0}, {"c": 0.0})):
        r["rectangle"] = {"by_object": {o: {"rate": v} for o, v in rect.items()}}
    paths = []
    for k, r in enumerate(runs):
        paths.append(tmp_path / f"e{k}.json")
        paths[-1].write_text(json.dumps({"runs": [r]}))
    out = tmp_path / "pooled.json"
    assert main(["--executed", *map(str, paths), "--json", str(out), "--figure", str(tmp_path / "f.png")]) == 0
    assert "| detector | 8 | 75.0 [" in capsys.readouterr().out
    assert json.loads(out.read_text())["per_object"]["c"]["rectangle"] == 0.0
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    paths[1].write_text(json.dumps({"runs": [runs[1], runs[1]]}))
    with pytest.raises(ValueError, match="executions of one run each"):
        main(["--executed", *map(str, paths)])


@pytest.mark.parametrize("content, says", [
    ("{", "is not JSON"),
    ("[]", "no list of runs"),
    ('{"runs": null}', "no list of runs"),
    ('{"runs": [{}]}', "its run has no .*by_source"),
    (json.dumps(_results(0, {"a": {"detector": 0.5}})), "the scores of object 'a' are not"),
    (json.dumps(_results(0, {"a": {"frames": 10, "detector": "x"}})), "the scores of object 'a' are not"),
    (json.dumps(_results(0, {})), "empty"),
])
def test_malformed_results_are_one_line_errors(tmp_path, content, says):
    """A file that is not an evaluation's results.json, for folds and compare alike: a ValueError naming the file
    and what is wrong (no KeyError or TypeError)."""
    from evgrasp.studies.compare import main as compare_main
    bad, good = tmp_path / "bad.json", tmp_path / "good.json"
    bad.write_text(content)
    good.write_text(json.dumps(_results(1, F1)))
    for run in (lambda: main([str(bad), str(good)]), lambda: compare_main([str(bad), str(good)]),
                lambda: compare_main([f"{good}+{bad}", str(good), "--common"])):
        with pytest.raises(ValueError, match=says) as e:
            run()
        assert str(bad) in str(e.value)


def test_bootstrap_count_and_executions_are_checked(tmp_path):
    from evgrasp.studies.compare import main as compare_main
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_results(0, F0)))
    b.write_text(json.dumps(_results(1, F1)))
    with pytest.raises(ValueError, match="--boot must be at least 100"):
        main([str(a), str(b), "--boot", "0"])
    with pytest.raises(ValueError, match="--boot must be at least 100"):
        compare_main([str(a), str(a), "--boot", "-5"])
    with pytest.raises(ValueError, match="its run has no executed, labelled_good"):
        main(["--executed", str(a), str(b)])  # evaluations where executions are expected
    with pytest.raises(ValueError, match="has an empty part"):
        compare_main([f"{a}+", str(a)])
    for run in (lambda out: main([str(a), str(b), "--json", out]),
                lambda out: compare_main([str(a), str(a), "--json", out])):
        with pytest.raises(ValueError, match="is a folder; name a file"):
            run(str(tmp_path))
        with pytest.raises(ValueError, match="does not exist"):
            run(str(tmp_path / "no" / "c.json"))


def test_the_label_blind_reference_is_pooled_beside_the_detector_and_is_not_a_baseline():
    """--label-blind: the reference an evaluation recorded joins each object's scores; it scores above every
    baseline here and still is not what the margin is taken over; the detector minus it is paired by object."""
    blind = [{"a": 0.9, "b": 0.8}, {"c": 0.6}]
    res = []
    for fold, per, lb in ((0, F0, blind[0]), (1, F1, blind[1])):
        r = _results(fold, per)
        r["runs"][0]["good_per_object"] = 6
        r["runs"][0]["by_source"]["gt"]["label_blind"] = {"per_object": lb}
        res.append(r)
    p = pool([fold_scores(r, label_blind=True) for r in res], n_boot=2000, seed=3)
    w = np.array([100, 300, 200])
    assert p["scorers"]["label_blind"]["pooled"][0] == pytest.approx((90 + 240 + 120) / 600)
    assert p["margin"]["over"] == "train_mean"
    assert p["vs_reference"]["label_blind"] == pytest.approx(object_bootstrap([0.5 - 0.9, 0.7 - 0.8, 0.8 - 0.6], w,
                                                                              2000, 3))
    with pytest.raises(ValueError, match="label density"):
        fold_scores(_results(0, F0), label_blind=True)  # scored against every label: nothing to be blind to
    single = pool([fold_scores(_results(0, F0))], n_boot=500)  # one evaluation: its own scores
    assert single["n_objects"] == 2 and single["scorers"]["detector"]["folds"] == pytest.approx([(50 + 210) / 400])
