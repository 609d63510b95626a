"""Detector data, training, inference and evaluation on tiny synthetic dataset folders."""
import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from evgrasp import metrics
from evgrasp.detect.data import (GraspFrames, augment, complete_mask, frame_to_tensor, positive_corners, read_frames,
                                 read_info, read_positives, split_indices)
from evgrasp.detect.evaluate import HEADLINE_GOOD, evaluate, label_blind_per_object
from evgrasp.detect.infer import GraspDetector, load_checkpoint
from evgrasp.detect.model import CPU, build_detector, load_vgg16_weights, register_backbone
from evgrasp.detect.priors import default_boxes
from evgrasp.detect.synthetic import SyntheticConfig, write_synthetic_dataset
from evgrasp.detect.train import TrainConfig, cpu_has_bf16, main as train_main, train
from evgrasp.markers import corners_to_grasp, grasp_to_corners

TINY = dataclasses.replace(CPU, input_hw=(64, 96), width_mult=0.125)


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("ds"),
                                   SyntheticConfig(n_objects=2, frames_per_episode=2, k_folds=2), seed=1)


@pytest.fixture(scope="module")
def overfit_run(tiny_dataset, tmp_path_factory):
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("run")
    tc = TrainConfig(epochs=40, batch_size=4, lr=0.02, augment=False, warmup_epochs=5, source="gt")
    hist = train(tiny_dataset, run, TINY, tc, split="object_wise", fold=0, seed=0, progress=False,
                 log=lambda s: None, plot_every=10**9)
    return run, hist


def test_layout_reader(tiny_dataset):
    info = read_info(tiny_dataset)
    assert (info.n_frames, info.height, info.width) == (8, 180, 240)
    assert set(info.lighting.tolist()) == {0, 1} and info.sources == ("tracked", "gt")
    splits = json.loads((tiny_dataset / "splits.json").read_text())
    for split in ("image_wise", "object_wise"):
        tr, te = split_indices(tiny_dataset, split, 1)
        assert sorted(np.concatenate([tr, te]).tolist()) == list(range(8))
        assert te.tolist() == sorted(splits[split]["folds"][1])
    tr, te = split_indices(tiny_dataset, "object_wise", 0)
    assert not set(info.object_id[tr]) & set(info.object_id[te])  # object-wise: no object on both sides
    with pytest.raises(ValueError):
        split_indices(tiny_dataset, "object_wise", 5)
    frames = read_frames(tiny_dataset, [5, 2, 3, 2])
    with h5py.File(tiny_dataset / "dataset.h5", "r") as f:
        assert all(np.array_equal(frames[i], f["frames/merged"][j]) for i, j in enumerate([5, 2, 3, 2]))


def test_positive_corners_takes_good_multi_and_single():
    rect = grasp_to_corners(np.array([10.0, 10, 4, 2, 0]))
    multi = np.stack([rect, rect + 1, np.full((4, 2), np.nan)])
    good = np.full((4, 2), np.nan)
    p = positive_corners(good, multi, np.array([True, False, True]))
    assert p.shape == (1, 4, 2) and np.allclose(p[0], rect)
    p2 = positive_corners(rect + 5, multi, np.array([True, True, False]))
    assert p2.shape == (3, 4, 2) and np.allclose(p2[2], rect + 5)


def test_complete_mask_drops_frames_that_lost_a_grasp(tiny_dataset, tmp_path):
    import shutil

    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset, ds)
    obj = read_info(ds).object_id
    with h5py.File(ds / "dataset.h5", "r+") as f:
        g = f["grasps/tracked"]
        good, multi = g["good"][()], g["multi"][()]
        good[1] = np.nan  # frame 1 lost its single grasp
        multi[2, np.flatnonzero(g["multi_good"][2])[0]] = np.nan  # frame 2 lost one good multi-grasp
        multi[3, np.flatnonzero(~g["multi_good"][3])[0]] = np.nan  # frame 3 lost only a bad one: still complete
        good[4] = np.nan
        multi[4] = np.nan  # frame 4 has no label at all
        g["good"][...], g["multi"][...] = good, multi
    expect = np.ones(len(obj), bool)
    expect[[1, 2, 4]] = False
    assert complete_mask(ds, np.arange(len(obj)), "tracked").tolist() == expect.tolist()
    assert complete_mask(ds, [4, 3, 1], "tracked").tolist() == [False, True, False]
    assert complete_mask(ds, np.arange(len(obj)), "gt").all()


def test_augment_moves_grasps_with_the_frame():
    # A filled rotated rectangle = the grasp itself: after augmentation it must still cover the
    # transformed grasp (pixels inside lit, pixels well outside dark), for any flip / rotation / zoom / shift.
    import cv2
    frame = np.zeros((180, 240, 3), np.uint8)
    g = np.array([120.0, 90, 60, 24, 30])
    c = grasp_to_corners(g)
    cv2.fillPoly(frame, [np.round(c[[0, 1, 3, 2]]).astype(np.int32)], (255, 255, 255))
    zooms = []
    for seed, max_scale in zip(range(12), [0.0] * 6 + [0.3] * 6):
        out, c2 = augment(frame, c[None], np.random.default_rng(seed), max_shift=0.05, max_scale=max_scale)
        g2 = corners_to_grasp(c2[0])
        zoom = g2[2] / g[2]
        if max_scale == 0:
            assert zoom == pytest.approx(1.0, abs=1e-9)  # rigid: opening and plate length kept
        assert 1 / 1.3 <= zoom <= 1.3 and g2[3] == pytest.approx(zoom * g[3])  # a similarity: both sides alike
        zooms.append(zoom)
        inner = grasp_to_corners(np.r_[g2[:2], g2[2] - 6, g2[3] - 6, g2[4]])
        outer = grasp_to_corners(np.r_[g2[:2], g2[2] + 8, g2[3] + 8, g2[4]])
        m_in, m_out = np.zeros((180, 240), np.uint8), np.zeros((180, 240), np.uint8)
        cv2.fillPoly(m_in, [np.round(inner[[0, 1, 3, 2]]).astype(np.int32)], 1)
        cv2.fillPoly(m_out, [np.round(outer[[0, 1, 3, 2]]).astype(np.int32)], 1)
        assert out[..., 0][m_in > 0].min() > 100
        assert out[..., 0][m_out == 0].max() < 100
    assert np.ptp(zooms[6:]) > 0.1  # max_scale does zoom
    assert np.array_equal(frame[0, 0], [0, 0, 0])  # input untouched


def test_dataset_targets_are_reset_boxes(tiny_dataset):
    ds = GraspFrames(tiny_dataset, [0], TINY.input_hw, 19, "gt")
    x, boxes, labels = ds[0]
    assert x.shape == (3, 64, 96)
    g = corners_to_grasp(read_positives(tiny_dataset, [0], "gt")[0])
    np.testing.assert_allclose(boxes[:, 0].numpy() * 240, g[:, 0] - g[:, 2] / 2, atol=1e-3)
    np.testing.assert_allclose(boxes[:, 3].numpy() * 180, g[:, 1] + g[:, 3] / 2, atol=1e-3)
    assert labels.tolist() == (np.floor(g[:, 4] / (180 / 19)).astype(int) + 1).tolist()


def test_training_positives_at_a_label_density(tiny_dataset):
    """max_multi=1: a frame's targets are its object's best good multi-grasp and its marked grasp, read from the
    file's arrays here; the default keeps every good grasp."""
    with h5py.File(tiny_dataset / "dataset.h5", "r") as f:
        good, multi, mg = (f[f"grasps/gt/{n}"][()][0] for n in ("good", "multi", "multi_good"))
    assert mg.sum() > 1  # the density limit has something to drop
    first = multi[np.flatnonzero(mg)[0]]
    for limit, expect in ((1, np.stack([first, good])), (None, np.concatenate([multi[mg], good[None]]))):
        ds = GraspFrames(tiny_dataset, [0], TINY.input_hw, 19, "gt", max_multi=limit)
        np.testing.assert_array_equal(ds.corners[0], expect)
        assert len(ds[0][1]) == len(expect)
    with pytest.raises(ValueError, match="max_multi"):
        TrainConfig(max_multi=-1)


def test_frames_read_from_the_file_are_the_frames_held_in_memory(tiny_dataset, tmp_path, monkeypatch):
    """GraspFrames(frames="file") gives the items of frames="memory", augmented alike; "auto" reads from the file
    when the frames take more than half the available memory; a training run learns the same weights either way."""
    from evgrasp.detect import data
    idx = [5, 2, 7, 0]
    sets = {k: GraspFrames(tiny_dataset, idx, TINY.input_hw, 19, "gt", np.random.default_rng(3), frames=k)
            for k in ("memory", "file")}
    assert isinstance(sets["file"].frames, data.FileFrames) and isinstance(sets["memory"].frames, np.ndarray)
    assert sets["file"].frames.shape == sets["memory"].frames.shape == (4, 180, 240, 3)
    for i in range(len(idx)):
        a, b = sets["memory"][i], sets["file"][i]
        assert all(torch.equal(x, y) for x, y in zip(a, b))
    frame_bytes = 180 * 240 * 3
    monkeypatch.setattr(data, "memory_available_bytes", lambda: 2 * 4 * frame_bytes)
    assert isinstance(GraspFrames(tiny_dataset, idx, TINY.input_hw, frames="auto").frames, np.ndarray)
    monkeypatch.setattr(data, "memory_available_bytes", lambda: 2 * 4 * frame_bytes - 1)
    assert isinstance(GraspFrames(tiny_dataset, idx, TINY.input_hw, frames="auto").frames, data.FileFrames)
    with pytest.raises(ValueError, match="frames must be one of"):
        GraspFrames(tiny_dataset, idx, TINY.input_hw, frames="disk")
    torch.set_num_threads(1)
    tc = TrainConfig(epochs=2, batch_size=4, lr=0.01, source="gt")
    w = {}
    for k in ("memory", "file"):
        train(tiny_dataset, tmp_path / k, TINY, tc, split="image_wise", fold=0, seed=5, progress=False,
              log=lambda s: None, plot_every=10**9, frames=k)
        w[k] = torch.load(tmp_path / k / "last.pt", weights_only=False)["model"]
    assert all(torch.equal(w["memory"][n], w["file"][n]) for n in w["memory"])


def test_tiny_training_overfits(overfit_run, tiny_dataset):
    run, hist = overfit_run
    assert hist[-1]["loss"] < 0.5 * hist[0]["loss"]
    assert (run / "history.csv").exists() and (run / "loss.png").exists()
    tr, _ = split_indices(tiny_dataset, "object_wise", 0)
    det = GraspDetector.from_checkpoint(run)
    dets = det.predict_batch(read_frames(tiny_dataset, tr))
    ok = metrics.top1_correct([d.corners for d in dets], read_positives(tiny_dataset, tr, "gt"))
    assert ok.all()


def test_bf16_inference_finds_the_same_grasps(overfit_run, tiny_dataset):
    run, _ = overfit_run
    tr, _ = split_indices(tiny_dataset, "object_wise", 0)
    frames, gts = read_frames(tiny_dataset, tr), read_positives(tiny_dataset, tr, "gt")
    fp32 = GraspDetector.from_checkpoint(run)
    assert not fp32.bf16  # trained in fp32: runs in fp32
    bf16 = GraspDetector.from_checkpoint(run, bf16=True).predict_batch(frames)
    assert metrics.top1_correct([d.corners for d in bf16], gts).all()
    for a, b in zip(bf16, fp32.predict_batch(frames)):  # bfloat16 keeps 8 mantissa bits: the same grasp to ~1 px
        assert np.abs(a.grasps[0, :4] - b.grasps[0, :4]).max() < 2.0


def test_bf16_training_is_recorded_in_the_checkpoint(tiny_dataset, tmp_path):
    torch.set_num_threads(1)
    tc = TrainConfig(epochs=3, batch_size=4, lr=0.01, augment=False, source="gt", bf16=True)
    hist = train(tiny_dataset, tmp_path, TINY, tc, split="object_wise", fold=0, seed=0, progress=False,
                 log=lambda s: None, plot_every=10**9)
    assert all(np.isfinite(h["loss"]) for h in hist)
    assert GraspDetector.from_checkpoint(tmp_path).bf16  # inference runs the way the network was trained


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_training_is_seeded(tiny_dataset, tmp_path, precision):
    """Same seed, same thread count, two fresh processes: the same weights in float32, bit for bit.  In bfloat16 the
    same to its rounding: oneDNN's bf16 kernels do not promise bit-identical sums between processes (their results
    depend on buffer alignment; a full-suite run saw them differ, and now and then give a NaN loss, whose step the
    training skips), while a run from another seed lies far outside that tolerance."""
    import subprocess
    import sys
    code = ("import sys, dataclasses, torch; torch.set_num_threads(1)\n"
            "from evgrasp.detect.model import CPU\n"
            "from evgrasp.detect.train import TrainConfig, train\n"
            "tiny = dataclasses.replace(CPU, input_hw=(64, 96), width_mult=0.125)\n"
            "tc = TrainConfig(epochs=2, batch_size=4, lr=0.01, source='gt', bf16=sys.argv[3] == 'bf16')\n"
            "train(sys.argv[1], sys.argv[2], tiny, tc, split='image_wise', fold=0, seed=int(sys.argv[4]),\n"
            "      progress=False, log=lambda s: None, plot_every=10**9)\n")
    root = Path(__file__).resolve().parents[1]
    runs = {"a": 5, "b": 5} if precision == "fp32" else {"a": 5, "b": 5, "other": 6}
    for r, seed in runs.items():
        p = subprocess.run([sys.executable, "-c", code, str(tiny_dataset), str(tmp_path / r), precision, str(seed)],
                           cwd=root, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
    ck = {r: torch.load(tmp_path / r / "last.pt", weights_only=False) for r in runs}
    w = {r: c["model"] for r, c in ck.items()}
    skips = {r: [h["skipped_steps"] for h in c["history"]] for r, c in ck.items()}

    def close(x, y):  # a few bf16 roundings (2**-8 relative each) of the tensor's scale
        return float((x.float() - y.float()).abs().max()) <= 0.05 * float(x.float().abs().max())

    a, b = w["a"], w["b"]
    # bf16: the tensors that training has moved by more than a few steps' worth (scale >= 0.01); biases ahead of
    # a BatchNorm (no gradient) and BatchNorm shifts after a dozen steps are rounding noise or one skipped step
    trained = [k for k in a if a[k].is_floating_point() and float(a[k].abs().max()) >= 0.01]
    for k in a:
        if precision == "fp32" or not a[k].is_floating_point():
            assert torch.equal(a[k], b[k]), k
        else:
            assert torch.isfinite(a[k]).all() and torch.isfinite(b[k]).all(), k
            # the same trajectory, unless a NaN step was skipped in one run and not in the other
            assert k not in trained or skips["a"] != skips["b"] or close(a[k], b[k]), (k, skips)
    if precision == "bf16":
        assert len(trained) > 10 and not all(close(a[k], w["other"][k]) for k in trained)


def test_non_finite_gradients_skip_the_step(tiny_dataset, tmp_path, monkeypatch):
    """A step whose gradient is not finite (a NaN loss here) leaves the weights as they were and is counted."""
    from evgrasp.detect import train as train_module

    tiny = dataclasses.replace(CPU, input_hw=(64, 96), width_mult=0.125)
    tc = TrainConfig(epochs=1, batch_size=4, lr=0.01, source="gt")
    real_loss = train_module.MultiBoxLoss

    class NanLoss(real_loss):
        def forward(self, *a):
            loss, lc, lr_ = super().forward(*a)
            return loss * float("nan"), lc, lr_

    monkeypatch.setattr(train_module, "MultiBoxLoss", NanLoss)
    hist = train(tiny_dataset, tmp_path / "r", tiny, tc, split="image_wise", fold=0, seed=0, progress=False,
                 log=lambda s: None, plot_every=10**9)
    after = torch.load(tmp_path / "r" / "last.pt", weights_only=False)["model"]
    steps = -(-len(split_indices(tiny_dataset, "image_wise", 0)[0]) // tc.batch_size)
    assert hist[0]["skipped_steps"] == steps and hist[0]["frames"] == 0 and np.isnan(hist[0]["loss"])
    torch.manual_seed(0)  # the run builds its network from its seed: compare with that initialisation
    init = build_detector(tiny).state_dict()
    for k, v in init.items():
        if k.endswith("weight"):
            assert torch.equal(after[k], v), k


def test_predict_output_is_sorted_rotated_boxes(overfit_run, tiny_dataset):
    run, _ = overfit_run
    det = GraspDetector.from_checkpoint(run / "last.pt")
    d = det.predict(read_frames(tiny_dataset, [0])[0])
    assert len(d) >= 1 and np.all(np.diff(d.scores) <= 0)
    assert np.allclose(d.corners, grasp_to_corners(d.grasps))
    width = 180 / 19
    assert np.allclose(d.grasps[:, 4], (d.labels - 0.5) * width)
    with pytest.raises(ValueError):
        det.predict(np.zeros((180, 240)))
    with pytest.raises(ValueError):
        load_checkpoint(tiny_dataset)


def test_predict_from_events_matches_merged_frame(overfit_run):
    encode = pytest.importorskip("evgrasp.encode")
    from evgrasp.events import make_events
    run, _ = overfit_run
    rng = np.random.default_rng(0)
    n = 3000
    ev = make_events(np.sort(rng.integers(0, 20000, n)), rng.integers(100, 140, n), rng.integers(70, 110, n),
                     rng.integers(0, 2, n))
    det = GraspDetector.from_checkpoint(run)
    a = det.predict(ev, t0_us=0, t1_us=20000, width=240, height=180)
    b = det.predict(encode.merged(ev, 0, 20000, 240, 180))
    assert np.allclose(a.grasps, b.grasps) and np.allclose(a.scores, b.scores)
    with pytest.raises(ValueError):
        det.predict(ev)


def test_resume_continues_identically(tiny_dataset, tmp_path):
    torch.set_num_threads(1)
    tc = TrainConfig(epochs=2, batch_size=2, lr=0.01, augment=True, warmup_epochs=1)
    kw = dict(split="image_wise", fold=0, seed=3, progress=False, log=lambda s: None, plot_every=10**9)
    train(tiny_dataset, tmp_path / "a", TINY, tc, **kw)
    train(tiny_dataset, tmp_path / "b", TINY, dataclasses.replace(tc, epochs=1), **kw)
    ck = torch.load(tmp_path / "b" / "last.pt", weights_only=False)
    assert ck["epoch"] == 1
    # resume: same schedule as run "a" (2 epochs), picking up at epoch 1
    hist = train(tiny_dataset, tmp_path / "b", TINY, tc, resume=True, **kw)
    assert len(hist) == 2
    a = torch.load(tmp_path / "a" / "last.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "b" / "last.pt", weights_only=False)["model"]
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-6), k
    assert not list((tmp_path / "b").glob("*.tmp"))
    assert json.loads((tmp_path / "b" / "finished.json").read_text())["epochs_done"] == 2


def test_resume_of_a_spent_time_budget_trains_no_more(tiny_dataset, tmp_path):
    torch.set_num_threads(1)
    tc = TrainConfig(epochs=5, batch_size=2, lr=0.01, max_minutes=1e-6)  # spent after the first step
    kw = dict(split="image_wise", fold=0, seed=3, progress=False, log=lambda s: None, plot_every=10**9)
    hist = train(tiny_dataset, tmp_path / "r", TINY, tc, **kw)
    assert len(hist) == 1 and hist[0]["frames"] == 2  # stopped mid-epoch, after one batch
    before = (tmp_path / "r" / "last.pt").read_bytes()
    (tmp_path / "r" / "finished.json").unlink()  # as if interrupted before the end
    assert len(train(tiny_dataset, tmp_path / "r", TINY, tc, resume=True, **kw)) == 1
    assert (tmp_path / "r" / "last.pt").read_bytes() == before and (tmp_path / "r" / "finished.json").exists()


def test_a_run_folder_is_never_replaced_unasked(tiny_dataset, tmp_path):
    """A folder holding a run is refused without --resume (its files untouched), started afresh with overwrite
    (the stale finished.json gone until the new run ends); bad arguments create no folder."""
    torch.set_num_threads(1)
    tc = TrainConfig(epochs=1, batch_size=2, lr=0.01, max_minutes=1e-6)
    kw = dict(split="image_wise", fold=0, seed=3, progress=False, log=lambda s: None, plot_every=10**9)
    run = tmp_path / "r"
    run.mkdir()
    (run / "last.pt").write_bytes(b"hours of training")
    (run / "finished.json").write_text("{}")
    with pytest.raises(FileExistsError, match="holds a run already .last.pt, finished.json.; pass --resume"):
        train(tiny_dataset, run, TINY, tc, **kw)
    assert (run / "last.pt").read_bytes() == b"hours of training" and sorted(p.name for p in run.iterdir()) == [
        "finished.json", "last.pt"]
    train(tiny_dataset, run, TINY, tc, overwrite=True, **kw)
    assert torch.load(run / "last.pt", weights_only=False)["epoch"] == 1
    assert json.loads((run / "finished.json").read_text())["epochs_done"] == 1
    for bad in (dict(fold=99), dict(max_train_frames=-5), dict(vgg_weights=tmp_path / "none.pth")):
        with pytest.raises((ValueError, FileNotFoundError)):
            train(tiny_dataset, tmp_path / "new", TINY, tc, **{**kw, **bad})
        assert not (tmp_path / "new").exists(), bad
    with pytest.raises(ValueError, match="TrainConfig.lr must be a finite number"):
        TrainConfig(lr=float("nan"))


def test_train_cli_and_evaluate_tables(tiny_dataset, overfit_run, tmp_path):
    torch.set_num_threads(1)
    run, _ = overfit_run
    train_main([str(tiny_dataset), "--out", str(tmp_path / "runs" / "img"), "--epochs", "1", "--no-progress",
                "--batch-size", "4", "--split", "image_wise", "--max-multi", "2"])
    # the cpu preset trains in bfloat16 exactly where the CPU has it natively; --fp32 and --bf16 choose
    run_json = json.loads((tmp_path / "runs" / "img" / "run.json").read_text())
    assert run_json["train"]["bf16"] == cpu_has_bf16() and run_json["train"]["max_multi"] == 2
    with pytest.raises(SystemExit):
        train_main([str(tiny_dataset), "--out", str(tmp_path / "x"), "--bf16", "--fp32"])
    import shutil
    shutil.copytree(run, tmp_path / "runs" / "obj")
    res = evaluate(tmp_path / "runs", tiny_dataset, tmp_path / "eval", source="gt")
    assert {r["split"] for r in res["runs"]} == {"image_wise", "object_wise"}
    md = (tmp_path / "eval" / "tables.md").read_text()
    assert "Table I" in md and "Table II" in md and "image-wise 25%" in md
    assert (tmp_path / "eval" / "fig15_object_wise.png").exists()
    # Independent recomputation of one cell: object-wise, dark frames, (25 %, 30 deg) against gt.
    r = next(r for r in res["runs"] if r["split"] == "object_wise")
    _, te = split_indices(tiny_dataset, "object_wise", 0)
    info = read_info(tiny_dataset)
    dark = te[info.lighting[te] == 0]
    det = GraspDetector.from_checkpoint(run)
    dets = [det.predict(f) for f in read_frames(tiny_dataset, dark)]
    # the headline at its label density (the first HEADLINE_GOOD good multi-grasp slots and the marked grasp),
    # and the same detections against every label
    with h5py.File(tiny_dataset / "dataset.h5", "r") as f:
        good, multi, mg = (f[f"grasps/gt/{n}"][()][dark] for n in ("good", "multi", "multi_good"))
    for key, limit in (("by_source", HEADLINE_GOOD), ("by_source_all_labels", mg.shape[1])):
        gts = []
        for g, m, flag in zip(good, multi, mg):
            keep = [m[k] for k in np.flatnonzero(flag)[:limit] if np.isfinite(m[k]).all()]
            gts.append(np.array(keep + ([g] if np.isfinite(g).all() else [])).reshape(-1, 4, 2))
        exp = np.mean([metrics.is_correct(d.corners[0], g) for d, g in zip(dets, gts)])
        assert r[key]["gt"]["Dark"]["table1"]["accuracy"][0] == pytest.approx(exp)
    assert r["good_per_object"] == HEADLINE_GOOD and "gt, all labels" in md
    assert json.loads((tmp_path / "eval" / "results.json").read_text())["tables"]["Dark"]["object-wise"]
    # baselines on the same frames, and the detector's margin over the best of them
    src = r["by_source"]["gt"]
    assert set(src["baselines"]) == {"mean_centre", "train_mean", "nearest_neighbour"}
    best = max(b["accuracy"][0] for b in src["baselines"].values())
    assert src["margin"] == pytest.approx(src["detector"]["accuracy"][0] - best)
    assert src["detector"]["accuracy"][0] == pytest.approx(r["by_source"]["gt"]["All"]["table1"]["accuracy"][0])
    assert "nearest_neighbour" in md and "bad accepted (40%, 15°)" in md
    # the miss modes partition the frames, their hits are the headline's, their unlabelled frames n_without_gt
    modes = src["miss_modes"]
    assert sum(modes[m] for m in metrics.MISS_MODES) == pytest.approx(1.0)
    assert modes["hit"] == pytest.approx(src["detector"]["accuracy"][0])
    assert modes["unlabelled"] * modes["n_images"] == pytest.approx(src["n_without_gt"])
    assert "| shifted, wrong angle | elsewhere |" in md
    # the label-blind reference at the headline's density, the labels' alone (not against every label)
    lb = src["label_blind"]
    assert "label_blind" not in r["by_source_all_labels"]["gt"] and "Label-blind reference" in md
    assert lb["per_object"] == pytest.approx({o: v["label_blind"] for o, v in label_blind_per_object(
        tiny_dataset, "object_wise", 0, "gt", HEADLINE_GOOD).items()})
    # --split all: every frame of the dataset, only the baseline that needs no training frames
    from evgrasp.detect.evaluate import main as evaluate_main
    evaluate_main([str(run), str(tiny_dataset), "--split", "all", "--out", str(tmp_path / "eval_all")])
    ra = json.loads((tmp_path / "eval_all" / "results.json").read_text())["runs"][0]
    assert ra["split"] == "all" and ra["n_frames"] == info.n_frames
    assert list(ra["by_source"]["gt"]["baselines"]) == ["mean_centre"]
    # a second evaluation into the same folder keeps the first one's results unless --overwrite asks
    done = tmp_path / "eval_all" / "results.json"
    before = done.read_bytes()
    done.write_text(json.dumps({"runs": [], "marker": 1}))
    with pytest.raises(FileExistsError, match="--overwrite"):
        evaluate_main([str(run), str(tiny_dataset), "--split", "all", "--out", str(tmp_path / "eval_all")])
    assert json.loads(done.read_text()) == {"runs": [], "marker": 1}
    evaluate_main([str(run), str(tiny_dataset), "--split", "all", "--out", str(tmp_path / "eval_all"), "--overwrite"])
    assert done.read_bytes() == before  # the same evaluation again: the same bytes


def test_label_blind_reference_against_the_files_arrays(tiny_dataset):
    """label_blind_per_object at one good multi-grasp per frame: per object, the mean over its test frames of the
    share of the frame's good grasps (good multi-grasp slots and the marked grasp, from the file) that the
    rectangle metric accepts against the scored ones (the first good slot and the marked grasp)."""
    _, te = split_indices(tiny_dataset, "object_wise", 0)
    info = read_info(tiny_dataset)
    with h5py.File(tiny_dataset / "dataset.h5", "r") as f:
        good, multi, mg = (f[f"grasps/gt/{n}"][()][te] for n in ("good", "multi", "multi_good"))
    shares = []
    for g, m, flag in zip(good, multi, mg):
        every = [m[k] for k in np.flatnonzero(flag) if np.isfinite(m[k]).all()] + [g]
        shares.append(np.mean([metrics.is_correct(c, np.stack([every[0], g])) for c in every]))
    assert 0 < min(shares) and min(shares) < 1  # the density drops labels the draw can land on
    per = label_blind_per_object(tiny_dataset, "object_wise", 0, "gt", 1)
    for o in np.unique(info.object_id[te]):
        assert per[info.objects[o]]["label_blind"] == pytest.approx(np.mean(np.array(shares)[info.object_id[te] == o]))


def test_train_config_errors():
    with pytest.raises(ValueError):
        TrainConfig(epochs=0)
    with pytest.raises(ValueError):
        TrainConfig(source="manual")
    with pytest.raises(ValueError):
        TrainConfig(lr=-1)
    with pytest.raises(ValueError):
        TrainConfig(warmup_budget_fraction=1.0)


def test_time_limited_warm_up_ends_at_its_share_of_the_budget():
    """A 10,000-step warm-up in a run whose budget ends after 1,000 steps: by steps alone it would never finish
    (the whole run a ramp); the time share ends it at 5 % of the budget, and the cosine then reaches 1 % of lr."""
    from evgrasp.detect.train import _lr_at
    lr, warm, total = 0.01, 10_000, 100_000
    assert _lr_at(0, total, warm, lr) == pytest.approx(lr / warm)  # no budget: the step ramp as before
    assert _lr_at(4_999, total, warm, lr) == pytest.approx(lr / 2)
    assert _lr_at(10, total, warm, lr, time_fraction=0.025) == pytest.approx(lr / 2)  # half way by time
    assert _lr_at(50, total, warm, lr, time_fraction=0.05) == pytest.approx(lr)  # warm-up over at 5 %
    # half way through the decay by time: 0.01 + 0.99 * (1 + cos(pi / 2)) / 2 of lr
    assert _lr_at(500, total, warm, lr, time_fraction=0.525) == pytest.approx(lr * (0.01 + 0.99 * 0.5))
    assert _lr_at(999, total, warm, lr, time_fraction=1.0) == pytest.approx(lr * 0.01)
    # the steps still end the warm-up first when they are further along than the time
    assert _lr_at(warm, total, warm, lr, time_fraction=0.01) == pytest.approx(lr)


# ----------------------------------------------------------------------------- a second backbone

@register_backbone("test_strided")
class StridedBackbone(torch.nn.Module):
    """Three stride-2 convolutions: source maps at 1/4 and 1/8 of the input (VGG16's: 1/8 and 1/16)."""

    def __init__(self, config):
        super().__init__()
        nn = torch.nn
        self.a = nn.Sequential(nn.Conv2d(config.in_channels, 8, 3, stride=2, padding=1), nn.BatchNorm2d(8), nn.ReLU(),
                               nn.Conv2d(8, 8, 3, stride=2, padding=1), nn.BatchNorm2d(8), nn.ReLU())
        self.b = nn.Sequential(nn.Conv2d(8, 12, 3, stride=2, padding=1), nn.ReLU())
        self.out_channels = (8, 12)

    def forward(self, x):
        a = self.a(x)
        return [a, self.b(a)]


def test_second_backbone_builds_with_priors_of_its_own_maps():
    cfg = dataclasses.replace(TINY, backbone="test_strided", input_hw=(65, 99))
    net = build_detector(cfg).eval()
    with torch.no_grad():
        real = [tuple(s.shape[-2:]) for s in net.sources(torch.zeros(1, 3, *cfg.input_hw))]
        loc, conf = net(torch.zeros(2, 3, *cfg.input_hw))
    half = lambda hw: tuple(-(-s // 2) for s in hw)  # a 3x3 stride-2 convolution, padding 1
    assert real[:2] == [half(half((65, 99))), half(half(half((65, 99))))] == [(17, 25), (9, 13)]
    assert list(net.feature_hw) == real
    assert torch.equal(net.priors, default_boxes(real, cfg.scales, cfg.aspect_ratios))
    assert loc.shape == (2, len(net.priors), 4) and conf.shape == (2, len(net.priors), cfg.num_classes)
    with pytest.raises(ValueError, match="vgg16"):
        load_vgg16_weights(net, {})


def test_second_backbone_trains_and_loads(tiny_dataset, tmp_path):
    torch.set_num_threads(1)
    cfg = dataclasses.replace(TINY, backbone="test_strided")
    tc = TrainConfig(epochs=2, batch_size=2, lr=0.01, max_minutes=1e-6)  # one step
    hist = train(tiny_dataset, tmp_path / "r", cfg, tc, split="image_wise", fold=0, seed=0, progress=False,
                 log=lambda s: None, plot_every=10**9)
    assert len(hist) == 1 and hist[0]["frames"] == 2 and np.isfinite(hist[0]["loss"])
    net, ck = load_checkpoint(tmp_path / "r")
    assert ck["config"]["backbone"] == "test_strided" and net.config == cfg
    torch.manual_seed(0)  # train() seeds torch with its seed just before building the network
    initial = build_detector(cfg).state_dict()
    changed = [k for k, v in net.state_dict().items() if v.is_floating_point() and not torch.equal(v, initial[k])]
    assert any(k.startswith("backbone.") for k in changed) and any(k.startswith("extras.") for k in changed)
    det = GraspDetector(net)  # BatchNorm folded into the backbone's own Sequential
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in det.net.modules())
    frame = read_frames(tiny_dataset, [0])[0]
    x = frame_to_tensor(frame, cfg.input_hw)
    with torch.no_grad():
        for a, b in zip(net(x), det.net(x)):
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)
    assert len(det.predict(frame)) >= 1


def test_training_checks_the_datasets_channels(tiny_dataset, tmp_path):
    cfg = dataclasses.replace(TINY, in_channels=2)
    with pytest.raises(ValueError, match="3-channel"):
        train(tiny_dataset, tmp_path / "r", cfg, TrainConfig(epochs=1, batch_size=2), progress=False,
              log=lambda s: None)
    det = GraspDetector(build_detector(cfg))
    with pytest.raises(ValueError, match="in_channels"):
        det.predict(np.zeros((180, 240, 3), np.uint8))


def test_evaluate_on_a_dataset_without_ground_truth(tiny_dataset, overfit_run, tmp_path):
    # a recording's dataset (evgrasp.formats.chain) has tracked labels only
    import subprocess
    import sys

    from evgrasp.dataset.format import DatasetFile, read_splits, write_dataset, write_splits
    run, _ = overfit_run
    with DatasetFile(tiny_dataset) as f:
        fields = {k: f.frame_field(k) for k in ("t0_us", "t1_us", "lighting", "episode", "object")}
        grasps = {f"tracked/{n}": f.grasps("gt", n) for n in ("good", "bad", "multi", "multi_good")}
        write_dataset(tmp_path / "rec", f.frames(np.arange(f.n_frames)), fields, grasps, episodes=f.episodes,
                      objects=f.objects, sources=("tracked",))
    write_splits(tmp_path / "rec", read_splits(tiny_dataset))
    cmd = [sys.executable, "-m", "evgrasp.detect.evaluate", str(run), str(tmp_path / "rec"), "--out", str(tmp_path / "e")]
    r = subprocess.run(cmd + ["--source", "gt"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "has no 'gt' annotations" in r.stderr, r.stderr
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "against the `tracked` annotations" in r.stdout
    # with both sources the tables default to the exact labels
    r = subprocess.run(cmd[:4] + [str(tiny_dataset), "--out", str(tmp_path / "e_both")], capture_output=True, text=True)
    assert r.returncode == 0 and "against the `gt` annotations" in r.stdout, r.stderr
    # the same numbers as the full dataset's gt tables: the labels are the same
    full = evaluate(run, tiny_dataset, tmp_path / "e_full", source="gt")["runs"][0]["by_source"]["gt"]
    rec = json.loads((tmp_path / "e" / "results.json").read_text())["runs"][0]["by_source"]
    assert list(rec) == ["tracked"] and rec["tracked"]["All"] == full["All"]


def test_per_object_top1_against_a_hand_worked_case(tiny_dataset, overfit_run, tmp_path):
    from evgrasp.detect.evaluate import per_object_top1
    g = grasp_to_corners(np.array([[100.0, 90, 40, 20, 30]]))  # (1, 4, 2)
    far = grasp_to_corners(np.array([[20.0, 20, 40, 20, 30]]))
    tilted = grasp_to_corners(np.array([[100.0, 90, 40, 20, 80]]))  # 50° off: a miss at 30°
    gts = [g, g, g, g, np.zeros((0, 4, 2))]
    preds = [g, far, tilted, g, g]  # the last frame has no label: a miss
    out = per_object_top1(["a", "a", "b", "b", "b"], {"det": metrics.top1_hits(preds, gts)[:, 0]})
    assert out == {"a": {"frames": 2, "det": 0.5}, "b": {"frames": 3, "det": 1 / 3}}
    # on a real evaluation the per-object scores average, frame-weighted, to the headline
    run, _ = overfit_run
    src = evaluate(run, tiny_dataset, tmp_path / "e", source="gt")["runs"][0]["by_source"]["gt"]
    po = src["per_object"]
    n = sum(r["frames"] for r in po.values())
    assert n == src["detector"]["n_images"]
    for name in ("detector", *src["baselines"]):
        acc = (src["detector"] if name == "detector" else src["baselines"][name])["accuracy"][0]
        assert sum(r[name] * r["frames"] for r in po.values()) / n == pytest.approx(acc)
    # the object-bootstrap intervals of the headline and of the margin over the best baseline, in the table too
    oc = src["object_ci95"]
    np.testing.assert_equal(oc, metrics.object_intervals(po, margin_over=src["best_baseline"]))
    assert oc["n_objects"] == len(po)
    if len(po) > 1:
        assert oc["detector"][0] <= src["detector"]["accuracy"][0] <= oc["detector"][1]
        assert oc["margin"][0] <= src["margin"] <= oc["margin"][1]
    assert "| (25%, 30°) by object |" in (tmp_path / "e" / "tables.md").read_text()


def test_sources_without_a_label_are_not_scored(tiny_dataset, overfit_run, tmp_path):
    """Object-only episodes (the detector preset) give tracked arrays without a label: evaluate scores gt alone,
    says so, and refuses --source tracked with a one-line reason."""
    from evgrasp.dataset.format import DatasetFile, read_splits, write_dataset, write_splits
    from evgrasp.detect.data import labelled_sources
    run, _ = overfit_run
    with DatasetFile(tiny_dataset) as f:
        fields = {k: f.frame_field(k) for k in ("t0_us", "t1_us", "lighting", "episode", "object")}
        grasps = {f"gt/{n}": f.grasps("gt", n) for n in ("good", "bad", "multi", "multi_good")}
        # as the build writes them: every corner NaN, the multi-grasps' good flags those of the object's grasps
        grasps.update({f"tracked/{n}": np.full_like(v, np.nan) if v.dtype.kind == "f" else v.copy()
                       for n, v in ((n, f.grasps("gt", n)) for n in ("good", "bad", "multi", "multi_good"))})
        assert grasps["tracked/multi_good"].any()
        write_dataset(tmp_path / "obj", f.frames(np.arange(f.n_frames)), fields, grasps, episodes=f.episodes,
                      objects=f.objects, sources=("tracked", "gt"))
    write_splits(tmp_path / "obj", read_splits(tiny_dataset))
    assert labelled_sources(tmp_path / "obj") == ("gt",) and labelled_sources(tiny_dataset) == ("tracked", "gt")
    res = evaluate(run, tmp_path / "obj", tmp_path / "e")
    assert list(res["runs"][0]["by_source"]) == ["gt"] and list(res["runs"][0]["by_source_all_labels"]) == ["gt"]
    full = evaluate(run, tiny_dataset, tmp_path / "e_full", source="gt")["runs"][0]["by_source"]["gt"]
    assert res["runs"][0]["by_source"]["gt"]["All"] == full["All"]
    assert "The `tracked` annotations hold no label" in (tmp_path / "e" / "tables.md").read_text()
    with pytest.raises(ValueError, match="without a single label"):
        evaluate(run, tmp_path / "obj", tmp_path / "e2", source="tracked")


def test_training_on_every_frame_of_the_first_objects(tiny_dataset, tmp_path):
    """split "all" learns from every frame; max_train_objects keeps the frames of the first N objects only."""
    from evgrasp.detect.data import training_frames
    info = read_info(tiny_dataset)
    assert training_frames(tiny_dataset, "all").tolist() == list(range(info.n_frames))
    first = np.flatnonzero(info.object_id == 0)
    assert training_frames(tiny_dataset, "all", 0, 1).tolist() == first.tolist() and 0 < len(first) < info.n_frames
    tr, _ = split_indices(tiny_dataset, "image_wise", 1)
    assert training_frames(tiny_dataset, "image_wise", 1, 1).tolist() == [i for i in tr if info.object_id[i] == 0]
    with pytest.raises(ValueError, match="max_objects"):
        training_frames(tiny_dataset, "all", 0, -1)
    tc = TrainConfig(epochs=1, batch_size=4, augment=False, source="gt")
    train(tiny_dataset, tmp_path / "r", TINY, tc, split="all", seed=0, progress=False, log=lambda s: None,
          max_train_objects=1)
    run = json.loads((tmp_path / "r" / "run.json").read_text())
    assert (run["n_train"], run["n_test"], run["max_train_objects"]) == (len(first), 0, 1)


def test_external_scoring_takes_the_baselines_from_the_runs_own_training_frames(tiny_dataset, tmp_path):
    """Scored on a dataset it never saw (--split all), a run's train_mean and nearest-neighbour baselines come from
    the frames it learnt from, in its own dataset: checked against a brute-force lookup."""
    from evgrasp.detect.baselines import downsample, mean_grasp, top_label
    from evgrasp.detect.evaluate import evaluate_run
    tc = TrainConfig(epochs=1, batch_size=4, augment=False, source="gt")
    train(tiny_dataset, tmp_path / "r", TINY, tc, split="all", seed=0, progress=False, log=lambda s: None,
          max_train_objects=1)
    other = write_synthetic_dataset(tmp_path / "other", SyntheticConfig(n_objects=2, frames_per_episode=2,
                                                                        k_folds=2), seed=7)
    r = evaluate_run(tmp_path / "r", other, split="all", good_per_object=0)
    assert r["baselines_trained_on"] == str(tiny_dataset)
    idx, frames, _ = r.pop("_cache")
    train_idx = np.flatnonzero(read_info(tiny_dataset).object_id == 0)
    tr_frames = read_frames(tiny_dataset, train_idx)
    d = ((downsample(frames)[:, None].astype(np.float64) - downsample(tr_frames)[None]) ** 2).sum(-1)
    near = train_idx[np.argmin(d, axis=1)]
    with h5py.File(tiny_dataset / "dataset.h5", "r") as f:
        good = f["grasps/gt/good"][()]
    pos = read_positives(tiny_dataset, near, "gt")
    gts = read_positives(other, idx, "gt")
    exp_nn = np.mean([metrics.is_correct(top_label(good[j], p)[0], g) for j, p, g in zip(near, pos, gts)])
    mean = mean_grasp(np.concatenate(read_positives(tiny_dataset, train_idx, "gt")))
    exp_mean = np.mean([metrics.is_correct(mean, g) for g in gts])
    b = r["by_source"]["gt"]["baselines"]
    assert b["nearest_neighbour"]["accuracy"][0] == pytest.approx(exp_nn)
    assert b["train_mean"]["accuracy"][0] == pytest.approx(exp_mean)
    # a run whose dataset is gone: the baseline that needs no training frames only
    ck = torch.load(tmp_path / "r" / "last.pt", weights_only=False)
    ck["dataset"] = str(tmp_path / "nowhere")
    (tmp_path / "gone").mkdir()
    torch.save(ck, tmp_path / "gone" / "last.pt")
    assert list(evaluate_run(tmp_path / "gone", other, split="all")["by_source"]["gt"]["baselines"]) == ["mean_centre"]
