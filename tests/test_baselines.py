"""Baselines of the detector (evgrasp.detect.baselines) and the stricter scoring of evgrasp.metrics, on
hand-worked tiny cases."""
import numpy as np
import pytest

from evgrasp import metrics
from evgrasp.dataset.format import DatasetFile, write_dataset, write_splits
from evgrasp.detect.baselines import (baseline_predictions, downsample, mean_centre_random_angle, mean_grasp,
                                      nearest_indices, top_label)
from evgrasp.detect.evaluate import good_per_object, score_source
from evgrasp.markers import corners_to_grasp, grasp_to_corners


def _rect(cx, cy, w, h, th):
    return grasp_to_corners(np.array([cx, cy, w, h, th], float))


def test_mean_centre_random_angle_on_a_square():
    # Two square labels (20 x 20 px, 0°) centred at (50, 50) and (70, 50): the baseline's square sits at (60, 50).
    # A square turned about a centre 10 px from each label's centre still overlaps one label by more than 25 %
    # (IoU of two 20 px squares 10 px apart, any turn: >= 0.26), so a frame is correct exactly when the drawn angle
    # is within 30° of 0° (mod 180°): a third of the draws.
    gts = [np.stack([_rect(50, 50, 20, 20, 0), _rect(70, 50, 20, 20, 0)])] * 300
    preds = mean_centre_random_angle(gts, np.random.default_rng(5))
    g = corners_to_grasp(np.concatenate(preds))
    np.testing.assert_allclose(g[:, :4], np.tile([60, 50, 20, 20], (300, 1)), atol=1e-9)
    theta = np.random.default_rng(5).uniform(0, 180, 300)  # the same draws, made here
    np.testing.assert_allclose(g[:, 4], theta, atol=1e-9)
    want = np.minimum(theta, 180 - theta) <= 30
    got = metrics.top1_correct(preds, gts)
    np.testing.assert_array_equal(got, want)
    assert 0.25 < want.mean() < 0.42
    assert mean_centre_random_angle([np.zeros((0, 4, 2))], np.random.default_rng(0))[0].shape == (0, 4, 2)


def test_mean_grasp_wraps_angles_at_180():
    g = corners_to_grasp(mean_grasp(np.stack([_rect(10, 20, 30, 8, 170), _rect(12, 22, 34, 10, 10)])))
    np.testing.assert_allclose(g, [11, 21, 32, 9, 0], atol=1e-9)
    assert corners_to_grasp(mean_grasp(np.stack([_rect(0, 0, 10, 4, 80), _rect(0, 0, 10, 4, 100)])))[4] \
        == pytest.approx(90)
    with pytest.raises(ValueError, match="no training grasps"):
        mean_grasp(np.zeros((0, 4, 2)))


def test_downsample_and_nearest_indices_by_brute_force():
    rng = np.random.default_rng(0)
    f = rng.integers(0, 256, (7, 18, 26, 3), dtype=np.uint8)
    d = downsample(f, 4)
    assert d.shape == (7, 4 * 6 * 3)
    assert d[2].reshape(4, 6, 3)[1, 3, 2] == pytest.approx(f[2, 4:8, 12:16, 2].astype(float).mean())
    tr, te = rng.normal(size=(40, 5)), rng.normal(size=(9, 5))
    want = [int(np.argmin(((tr - q) ** 2).sum(axis=1))) for q in te]
    assert nearest_indices(tr, te, chunk=4).tolist() == want
    assert top_label(np.full((4, 2), np.nan), np.stack([_rect(1, 2, 3, 4, 5)]))[0] == pytest.approx(
        _rect(1, 2, 3, 4, 5))
    assert top_label(np.full((4, 2), np.nan), np.zeros((0, 4, 2))).shape == (0, 4, 2)


@pytest.fixture()
def dup_dataset(tmp_path):
    """12 noise frames, each with its own grasp; test frames 8-11 copy training frames 1, 3, 5, 7."""
    rng = np.random.default_rng(3)
    n = 12
    frames = rng.integers(0, 256, (n, 32, 48, 3), dtype=np.uint8)
    g = np.stack([_rect(10 + 2 * i, 12 + i, 14, 6, 15 * i) for i in range(n)])
    src = {8: 1, 9: 3, 10: 5, 11: 7}
    for j, i in src.items():
        frames[j], g[j] = frames[i], g[i]
    bad = np.stack([_rect(10 + 2 * i, 12 + i, 14, 6, 15 * i + 90) for i in range(n)])  # turned 90°: rejected
    bad[0] = g[0]  # one "bad" grasp equal to the good one: accepted
    bad[1] = np.nan  # no bad grasp: left out
    multi = np.full((n, 1, 4, 2), np.nan)
    meta = {"t0_us": np.arange(n) * 20_000, "t1_us": np.arange(1, n + 1) * 20_000, "episode": np.zeros(n, np.int32),
            "object": (np.arange(n) % 2).astype(np.int32), "lighting": np.ones(n, np.uint8)}
    grasps = {}
    for s in ("gt", "tracked"):
        good = g.copy()
        if s == "tracked":
            good[11] = np.nan  # one unlabelled test frame
        grasps.update({f"{s}/good": good, f"{s}/bad": bad, f"{s}/multi": multi,
                       f"{s}/multi_good": np.zeros((n, 1), bool)})
    write_dataset(tmp_path, frames, meta, grasps, episodes=["e"], objects=["box_00", "box_01"])
    write_splits(tmp_path, {"seed": 0, "image_wise": {"k": 2, "folds": [list(range(8, 12)), list(range(8))]}})
    return tmp_path, np.arange(8), np.arange(8, 12)


def test_nearest_neighbour_on_duplicated_frames_scores_everything(dup_dataset):
    d, train, test = dup_dataset
    preds = baseline_predictions(d, train, test, "gt", factor=4)
    assert set(preds) == {"mean_centre", "train_mean", "nearest_neighbour"}
    gts = [np.stack([_rect(10 + 2 * i, 12 + i, 14, 6, 15 * i)]) for i in (1, 3, 5, 7)]
    assert metrics.top1_accuracy(preds["nearest_neighbour"], gts) == 1.0
    for p, g in zip(preds["nearest_neighbour"], gts):
        np.testing.assert_allclose(p[0], g[0], atol=1e-4)
    # training mean: centre (17, 15.5), angle the circular mean of 0°, 15°, ..., 105° (doubled: 0°..210°)
    two = np.radians(2 * 15 * np.arange(8))
    th = np.degrees(np.arctan2(np.sin(two).mean(), np.cos(two).mean())) / 2 % 180
    np.testing.assert_allclose(corners_to_grasp(preds["train_mean"][0][0]), [17, 15.5, 14, 6, th], atol=1e-4)
    assert list(baseline_predictions(d, [], test, "gt")) == ["mean_centre"]


class _Det:
    def __init__(self, corners):
        self.corners, self.scores = corners, np.ones(len(corners))


def test_score_source_counts_unlabelled_frames_and_bad_grasps(dup_dataset):
    d, train, test = dup_dataset
    gts = [np.stack([_rect(10 + 2 * i, 12 + i, 14, 6, 15 * i)]) for i in (1, 3, 5, 7)]
    dets = [_Det(g) for g in gts]  # perfect on every frame
    gt = score_source(d, test, train, dets, "gt")
    assert gt["n_without_gt"] == 0 and gt["detector"]["accuracy"][0] == 1.0
    assert gt["detector"]["ci95"][0] == pytest.approx(list(metrics.binomial_ci(4, 4)))
    assert gt["best_baseline"] == "nearest_neighbour" and gt["margin"] == pytest.approx(0.0)
    assert gt["good_per_object"] == {"box_00": 1, "box_01": 1}
    assert gt["bad_accepted"]["n_images"] == 4 and gt["bad_accepted"]["n_correct"] == [0, 0, 0, 0]
    tr = score_source(d, test, train, dets, "tracked")
    # frame 11 has no tracked label: a miss, not dropped
    assert tr["n_without_gt"] == 1 and tr["detector"]["n_images"] == 4
    assert tr["detector"]["accuracy"][0] == 0.75 and tr["All"]["table1"]["accuracy"][0] == 0.75
    # by object: with two test objects a resample is both copies of one object a quarter of the time, so the
    # 95 % interval runs from the worse object's score to the better one's
    assert gt["object_ci95"]["n_objects"] == 2 and gt["object_ci95"]["detector"] == [1.0, 1.0]
    per = sorted(v["detector"] for v in tr["per_object"].values())
    assert per[0] < 1.0 == per[1] and tr["object_ci95"]["detector"] == pytest.approx(per)
    # bad grasps over all 12 frames: frame 0's equals its good grasp (accepted), frame 1 has none (left out),
    # the others are turned by 90° (rejected): 1 of 11
    with DatasetFile(d) as f:
        bad, pos = f.grasps("gt", "bad"), f.positives("gt")
    acc = metrics.acceptance_summary(list(bad), pos)
    assert acc["n_images"] == 11 and acc["n_correct"] == [1, 1, 1, 1]
    assert good_per_object([np.zeros((3, 4, 2)), np.zeros((1, 4, 2)), np.zeros((2, 4, 2))], ["a", "a", "b"]) == \
        {"a": 3, "b": 2}


def test_threshold_summary_is_stricter_at_stricter_thresholds():
    # prediction turned 20° from the label: accepted at 30°, rejected at 15°
    g = [np.stack([_rect(50, 50, 40, 10, 0)])]
    p = [np.stack([_rect(50, 50, 40, 10, 20)])]
    s = metrics.threshold_summary(p, g)
    assert s["thresholds"] == [[0.25, 30.0], [0.4, 30.0], [0.25, 15.0], [0.4, 15.0]]
    iou = metrics.rect_iou(p[0][0], g[0][0])
    assert s["n_correct"] == [int(iou > 0.25), int(iou > 0.40), 0, 0]
