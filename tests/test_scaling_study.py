"""The scaling study (evgrasp.studies.scaling) end to end on a tiny pool: its tables are the evaluations' numbers,
and a second call finds every stage done."""
import json

import pytest

from evgrasp.studies import scaling

ARGS = ["--sizes", "1,2", "--minutes", "0.05", "--test-generated", "1", "--families", "1", "--quick",
        "--replicates", "1:1"]


@pytest.mark.slow
def test_scaling_study_tiny_pool(tmp_path, monkeypatch):
    out = tmp_path / "sc"
    assert scaling.main(["--out", str(out), *ARGS]) == 0
    summary = json.loads((out / "scaling.json").read_text())
    assert summary["sizes"] == [1, 2] and (out / "scaling.png").stat().st_size > 0
    for t in scaling.TESTS:
        for row in summary[t]:
            n = row["n_objects"]
            res = json.loads((out / "eval" / f"n{n}_{t}" / "results.json").read_text())["runs"][0]
            src = res["by_source"]["gt"]
            assert res["split"] == "all" and res["good_per_object"] == 6
            assert row["detector"] == src["detector"]["accuracy"][0] and row["frames"] == src["detector"]["n_images"]
            # the baselines that need training frames came from the run's own pool frames
            assert res["baselines_trained_on"] == str(out / "pool_ds")
            assert set(src["baselines"]) == {"mean_centre", "train_mean", "nearest_neighbour"}
            run = json.loads((out / "runs" / f"n{n}" / "run.json").read_text())
            assert run["max_train_objects"] == n and run["split"] == "all"
            # epochs: the frames the run learnt from (history.csv) over its training frames
            hist = (out / "runs" / f"n{n}" / "history.csv").read_text().splitlines()
            col = hist[0].split(",").index("frames")
            seen = sum(int(line.split(",")[col]) for line in hist[1:])
            assert row["epochs"] == round(seen / run["n_train"], 2) and row["n_train_frames"] == run["n_train"]
            # size 1 has a replicate from the next training seed, on the same frames, evaluated the same way
            reps = row.get("replicates", [])
            assert len(reps) == (1 if n == 1 else 0)
            for rep in reps:
                res = json.loads((out / "eval" / f"n{n}_s1_{t}" / "results.json").read_text())["runs"][0]
                assert rep["detector"] == res["by_source"]["gt"]["detector"]["accuracy"][0]
                r1 = json.loads((out / "runs" / f"n{n}_s1" / "run.json").read_text())
                assert (r1["seed"], r1["n_train"]) == (run["seed"] + 1, run["n_train"])
    # the pool's first object alone, then its first two: a smaller pool is a prefix of a larger one
    n1 = json.loads((out / "runs" / "n1" / "run.json").read_text())["n_train"]
    n2 = json.loads((out / "runs" / "n2" / "run.json").read_text())["n_train"]
    assert 0 < n1 < n2
    md = (out / "scaling.md").read_text()
    assert "**families**" in md and "**generated**" in md and "| 1 (seed +1) |" in md
    assert "families, 1 objects, one run per training seed" in md
    lb = json.loads((out / "eval" / "n1_families" / "results.json").read_text())["runs"][0]["by_source"]["gt"]
    assert "label-blind reference" in md and summary["families"][0]["label_blind"] == lb["label_blind"]["accuracy"][0]
    fam = summary["families"][-1]["per_object"]
    assert len(fam) == 1 and f"| {next(iter(fam))} | " in md  # one family: its first object, row by row
    assert "**families, where the top-1 lands**" in md and summary["families"][-1]["miss_modes"]["hit"] == \
        pytest.approx(summary["families"][-1]["detector"])
    # everything is done: a second call runs no stage and writes the same summary
    monkeypatch.setattr(scaling, "_run", lambda *a: pytest.fail(f"stage rerun: {a}"))
    monkeypatch.setattr(scaling, "_run_parallel", lambda *a: pytest.fail(f"stage rerun: {a}"))
    assert scaling.main(["--out", str(out), *ARGS]) == 0
    assert json.loads((out / "scaling.json").read_text()) == summary
    monkeypatch.undo()
    # a larger size grows the pool: only the new object is generated, the dataset is rebuilt over all three,
    # and the finished sizes are neither retrained nor re-evaluated
    manifest = json.loads((out / "pool" / "manifest.json").read_text())["episodes"]
    stamps = {p: p.stat().st_mtime_ns for p in [*(out / "pool" / "episodes").iterdir(), *(out / "runs").glob("n*/*.pt"),
                                               *(out / "eval").glob("n*_*/results.json")]}
    assert scaling.main(["--out", str(out), *ARGS[2:], "--sizes", "1,2,3"]) == 0  # --replicates 1:1 as before
    grown = json.loads((out / "pool" / "manifest.json").read_text())["episodes"]
    assert len(grown) == 3 and all(grown[k]["sha256"] == v["sha256"] for k, v in manifest.items())
    assert all(p.stat().st_mtime_ns == t for p, t in stamps.items())
    from evgrasp.dataset.format import DatasetFile
    with DatasetFile(out / "pool_ds") as f:
        assert set(f.episodes) == set(grown)
    summary3 = json.loads((out / "scaling.json").read_text())
    assert summary3["sizes"] == [1, 2, 3] and summary3["families"][:2] == summary["families"]
    assert json.loads((out / "runs" / "n3" / "run.json").read_text())["n_train"] > n2


def test_scaling_study_test_sets_and_bad_sizes():
    from sim.envs.objects import FAMILIES
    sets = scaling.test_sets(3, 5)
    assert sets["families"] == [f"{f}_00" for f in list(FAMILIES)[:3]]
    assert sets["generated"] == [f"gen:{scaling.TEST_SEED0}-{scaling.TEST_SEED0 + 4}"]
    with pytest.raises(ValueError, match="--sizes"):
        scaling.main(["--sizes", "0,5"])
    assert scaling.parse_replicates("20:1, 91:2", [20, 91]) == {20: 1, 91: 2} and scaling.parse_replicates("", [5]) == {}
    assert [scaling.run_name(20), scaling.run_name(20, 2)] == ["n20", "n20_s2"]
    for bad in ("20", "30:1", "20:0", "20:x"):
        with pytest.raises(ValueError, match="--replicates takes SIZE:COUNT"):
            scaling.parse_replicates(bad, [20, 91])


def test_headline_interval_is_by_object_even_for_older_evaluations():
    """An evaluation written before evaluate gave ``object_ci95`` still has ``per_object``: the study's interval is
    the object bootstrap's. Two objects: a resample is two copies of one object a quarter of the time, so the
    interval runs from one object's score to the other's (and the margin's likewise)."""
    src = {"detector": {"n_images": 40, "accuracy": [0.65], "ci95": [[0.5, 0.78]]}, "best_baseline": "train_mean",
           "margin": 0.15, "baselines": {"train_mean": {"accuracy": [0.5], "ci95": [[0.35, 0.65]]}},
           "per_object": {"a": {"frames": 10, "detector": 0.2, "train_mean": 0.3},
                          "b": {"frames": 30, "detector": 0.8, "train_mean": 0.570}}}
    row = scaling._headline({"runs": [{"by_source": {"gt": src}}]})
    assert row["detector_ci95"] == [0.5, 0.78]  # the binomial one, kept
    assert row["detector_object_ci95"] == pytest.approx([0.2, 0.8])
    assert row["margin_ci95"] == pytest.approx([-0.1, 0.23])
    assert scaling._ci(row) == row["detector_object_ci95"]
    assert scaling._ci({**row, "detector_object_ci95": [float("nan")] * 2}) == [0.5, 0.78]


def test_set_values_reach_every_generation_and_must_match_a_finished_pool(tmp_path, monkeypatch):
    from evgrasp.reproduce import StageFailed
    calls = []

    def run(cmd, log):
        calls.append([str(c) for c in cmd])
        raise StageFailed("stop after the first stage")

    monkeypatch.setattr(scaling, "_run", run)
    out = tmp_path / "sc"
    assert scaling.main(["--out", str(out), "--sizes", "3", "--quick", "--set", "periods_per_step=1"]) == 1
    cmd = calls[0]
    assert cmd[cmd.index("--objects") + 1] == "gen:0-2"
    assert [cmd[i + 1] for i, c in enumerate(cmd) if c == "--set"] == ["motion_period_s=0.5", "periods_per_step=1"]
    # a finished pool (README.md written) generated with other --set values is not taken as done
    pool = out / "pool"
    pool.mkdir()
    (pool / "README.md").write_text("done")
    episodes = {"gen_000000-00": {"object": "gen_000000"}}
    (pool / "manifest.json").write_text(json.dumps({"run": {"rig_overrides": [["motion_period_s", 0.5]], "seed": 0},
                                                    "episodes": episodes}))
    assert scaling._generated(pool, ["gen:0"], ["motion_period_s=0.5"])
    assert not scaling._generated(pool, ["gen:0-1"], ["motion_period_s=0.5"])  # gen:1 still to record
    with pytest.raises(ValueError, match=r"generated with --set motion_period_s=0.5, not motion_period_s=0.5 "
                                         r"periods_per_step=1; give the same --set or another --out"):
        scaling._generated(pool, ["gen:0"], ["motion_period_s=0.5", "periods_per_step=1"])
    with pytest.raises(ValueError, match="generated with --seed 0, not 3; give the same --seed or another --out"):
        scaling._generated(pool, ["gen:0"], ["motion_period_s=0.5"], seed=3)
    (pool / "manifest.json").write_text(json.dumps({"episodes": episodes}))  # as generate.py verify --repair writes it
    with pytest.raises(ValueError, match="does not record its run"):
        scaling._generated(pool, ["gen:0"], ["motion_period_s=0.5"])


def test_size_steps_pair_each_size_with_the_next_smaller_by_object():
    # size 20 scores 0.5 / 0.7 on two objects; size 91 adds 0.10 on both; size 300's two runs add 0.0 and +0.04
    # to size 91: the object draw cancels in each paired difference, the run draw gives 0, +0.02 or +0.04
    def row(n, x, y, reps=()):
        per = {"a": {"frames": 100, "detector": x}, "b": {"frames": 300, "detector": y}}
        return {"n_objects": n, "per_object": per, **({"replicates": list(reps)} if reps else {})}

    rows = [row(20, 0.5, 0.7), row(91, 0.6, 0.8), row(300, 0.6, 0.8, [row(300, 0.64, 0.84)])]
    steps = scaling.size_steps(rows)
    assert [(d["from"], d["to"], d["runs"]) for d in steps] == [(20, 91, [1, 1]), (91, 300, [1, 2])]
    assert steps[0]["difference"] == pytest.approx([0.1, 0.1, 0.1])
    assert steps[1]["difference"] == pytest.approx([0.02, 0.0, 0.04])
    assert scaling._step(steps[1]) == "300 − 91 +2.0 [+0.0, +4.0] (1 / 2 runs)"
    assert scaling.size_steps([row(20, 0.5, 0.7), {"n_objects": 91}]) == []  # an older evaluation: no per_object
    # a test set grown between two sizes' evaluations: the pair is not compared, and the table says so
    grown = row(91, 0.6, 0.8)
    grown["per_object"]["c"] = {"frames": 50, "detector": 1.0}
    (step,) = scaling.size_steps([row(20, 0.5, 0.7), grown])
    assert step["difference"] is None and "different objects" in step["note"]
    assert scaling._step(step).startswith("91 − 20 not compared (the two evaluations test different objects")


def test_scaling_md_sets_each_size_against_the_next_smaller(tmp_path):
    def row(n, x, y):
        per = {"a": {"frames": 100, "detector": x}, "b": {"frames": 100, "detector": y}}
        return {"n_objects": n, "n_train_frames": 40 * n, "epochs": 1.0, "frames": 200, "detector": (x + y) / 2,
                "detector_ci95": [0.0, 1.0], "margin": 0.1, "per_object": per}

    rows = [row(20, 0.5, 0.7), row(91, 0.7, 0.9)]
    summary = {"sizes": [20, 91], "families": rows, "generated": rows,
               "steps": {t: scaling.size_steps(rows) for t in scaling.TESTS}}
    scaling.write_outputs(tmp_path, summary, "test")
    md = (tmp_path / "scaling.md").read_text()
    assert "families, each size against the next smaller, paired by object (runs of a size drawn within it): " \
           "91 − 20 +20.0 [+20.0, +20.0] points." in md
