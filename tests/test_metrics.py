"""Rectangle metric: hand-computed overlaps, angle wrap-around, correctness rule, paper tables."""
import math

import numpy as np
import pytest

import evgrasp.metrics as M
from evgrasp.markers import grasp_to_corners


def box(x0, y0, x1, y1):
    """Axis-aligned rectangle in LED order: grasping edges 1-2 and 3-4 vertical, auxiliary edge 1->3 along +x."""
    return np.array([[x0, y0], [x0, y1], [x1, y0], [x1, y1]], dtype=float)


def raster_iou(a, b, n=600):
    """Brute-force IoU of two convex LED-order quads by sampling a fine grid (independent of shapely)."""
    pts = np.concatenate([a, b])
    lo, hi = pts.min(0), pts.max(0)
    xs = np.linspace(lo[0], hi[0], n)
    ys = np.linspace(lo[1], hi[1], n)
    X, Y = np.meshgrid(xs, ys)

    def inside(c):
        ring = c[[0, 1, 3, 2]]
        s = []
        for i in range(4):
            p, q = ring[i], ring[(i + 1) % 4]
            s.append((q[0] - p[0]) * (Y - p[1]) - (q[1] - p[1]) * (X - p[0]))
        s = np.stack(s)
        return np.all(s >= 0, axis=0) | np.all(s <= 0, axis=0)

    ia, ib = inside(a), inside(b)
    return (ia & ib).sum() / (ia | ib).sum()


def test_public_api_names_exist():
    for name in M.__all__:
        assert hasattr(M, name), name


def test_axis_aligned_known_overlap():
    # [0,4]x[0,2] and [2,6]x[1,3]: intersection 2x1 = 2, union 8 + 8 - 2 = 14.
    a, b = box(0, 0, 4, 2), box(2, 1, 6, 3)
    assert M.rect_iou(a, b) == pytest.approx(2 / 14, abs=1e-12)
    assert M.rect_iou(b, a) == pytest.approx(2 / 14, abs=1e-12)


def test_square_and_its_45deg_rotation_is_a_regular_octagon():
    # Side 2 centred at 0: the intersection is a regular octagon of apothem 1,
    # area 8 tan(22.5°) = 8(√2 - 1); union 8 - that; IoU = 1/√2.
    sq = grasp_to_corners(np.array([0.0, 0.0, 2.0, 2.0, 0.0]))
    rot = grasp_to_corners(np.array([0.0, 0.0, 2.0, 2.0, 45.0]))
    inter = 8 * (math.sqrt(2) - 1)
    assert M.rect_iou(sq, rot) == pytest.approx(inter / (8 - inter), abs=1e-12)
    assert M.rect_iou(sq, rot) == pytest.approx(1 / math.sqrt(2), abs=1e-12)


def test_identical_symmetric_and_disjoint():
    g = grasp_to_corners(np.array([50.0, 40.0, 30.0, 12.0, 33.0]))
    assert M.rect_iou(g, g) == pytest.approx(1.0, abs=1e-12)
    assert M.rect_iou(box(0, 0, 1, 1), box(2, 2, 3, 3)) == 0.0
    # Touching along an edge: zero-area intersection.
    assert M.rect_iou(box(0, 0, 1, 1), box(1, 0, 2, 1)) == 0.0


def test_random_pairs_match_raster_and_are_symmetric():
    rng = np.random.default_rng(0)
    for _ in range(5):
        ga = np.array([rng.uniform(0, 10), rng.uniform(0, 10), rng.uniform(2, 8), rng.uniform(2, 8), rng.uniform(0, 180)])
        gb = ga + np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-1, 1), rng.uniform(-1, 1),
                            rng.uniform(-60, 60)])
        a, b = grasp_to_corners(ga), grasp_to_corners(gb)
        iou = M.rect_iou(a, b)
        assert iou == pytest.approx(M.rect_iou(b, a), abs=1e-12)
        assert iou == pytest.approx(raster_iou(a, b), abs=0.01)


def test_iou_matrix_matches_pairwise():
    rects = np.stack([box(0, 0, 4, 2), box(2, 1, 6, 3), box(10, 10, 11, 11)])
    m = M.rect_iou_matrix(rects, rects[:2])
    assert m.shape == (3, 2)
    for i in range(3):
        for j in range(2):
            assert m[i, j] == pytest.approx(M.rect_iou(rects[i], rects[j]), abs=1e-12)
    assert M.rect_iou_matrix(np.zeros((0, 4, 2)), rects).shape == (0, 3)


@pytest.mark.parametrize("bad", [
    np.array([[0, 0], [0, np.nan], [1, 0], [1, 1]], dtype=float),      # NaN corner
    np.array([[0, 0], [0, 0], [0, 0], [0, 0]], dtype=float),           # a point
    np.array([[0, 0], [1, 1], [2, 2], [3, 3]], dtype=float),           # collinear
    np.array([[0, 0], [0, 1], [1, 1], [1, 0]], dtype=float),           # corners in polygon order: a bow-tie
])
def test_degenerate_input_gives_zero(bad):
    good = box(0, 0, 1, 1)
    assert M.rect_iou(bad, good) == 0.0
    assert M.rect_iou(good, bad) == 0.0
    assert M.rect_iou(bad, bad) == 0.0


def test_rect_iou_rejects_wrong_shapes():
    with pytest.raises(ValueError):
        M.rect_iou(np.zeros((3, 2)), box(0, 0, 1, 1))
    with pytest.raises(ValueError):
        M.rect_iou(np.zeros((2, 4, 2)), box(0, 0, 1, 1))


@pytest.mark.parametrize("a,b,d", [(0, 179, 1), (179, 0, 1), (10, 190, 0), (-5, 5, 10), (0, 90, 90),
                                   (170, 10, 20), (45, 135, 90), (0, 360, 0), (89.5, -89.5, 1)])
def test_angle_diff_wraps_at_180(a, b, d):
    assert M.angle_diff(a, b) == pytest.approx(d, abs=1e-12)


def test_angle_diff_vectorised():
    out = M.angle_diff(np.array([[0.0], [179.0]]), np.array([1.0, 178.0, 90.0]))
    np.testing.assert_allclose(out, [[1, 2, 90], [2, 1, 89]], atol=1e-12)


def test_grasp_angle_follows_marker_convention():
    for th in (0.0, 30.0, 95.0, 179.0):
        assert M.grasp_angle(grasp_to_corners(np.array([5.0, 5.0, 4.0, 2.0, th]))) == pytest.approx(th, abs=1e-9)
    # Axis-aligned box whose auxiliary edge 1->3 runs along +x.
    assert M.grasp_angle(box(0, 0, 4, 2)) == pytest.approx(0.0, abs=1e-12)
    assert M.grasp_angle(np.stack([box(0, 0, 4, 2)] * 3)).shape == (3,)


def test_is_correct_cases():
    gt = box(0, 0, 4, 1)
    assert M.is_correct(gt, [gt])
    # Shift by 2: intersection 2, union 6 -> IoU 1/3, strictly-greater rule.
    shifted = box(2, 0, 6, 1)
    assert M.is_correct(shifted, [gt], jaccard=0.25)
    assert not M.is_correct(shifted, [gt], jaccard=1 / 3)
    assert M.is_correct(shifted, [gt], jaccard=1 / 3 - 1e-9)
    # Shift by 3: IoU 1/7 < 25%.
    assert not M.is_correct(box(3, 0, 7, 1), [gt])
    # Same polygon, angle 90° away (a square relabelled): IoU 1 but wrong angle.
    sq0 = grasp_to_corners(np.array([0.0, 0.0, 2.0, 2.0, 0.0]))
    sq90 = grasp_to_corners(np.array([0.0, 0.0, 2.0, 2.0, 90.0]))
    assert M.rect_iou(sq0, sq90) == pytest.approx(1.0)
    assert not M.is_correct(sq0, [sq90])
    # Across the wrap: 2° vs 178° is 4° apart.
    a = grasp_to_corners(np.array([0.0, 0.0, 6.0, 2.0, 2.0]))
    b = grasp_to_corners(np.array([0.0, 0.0, 6.0, 2.0, 178.0]))
    assert M.is_correct(a, [b], angle_deg=5)
    assert not M.is_correct(a, [b], angle_deg=3)


def test_is_correct_needs_both_conditions_on_the_same_gt():
    pred = grasp_to_corners(np.array([0.0, 0.0, 6.0, 2.0, 0.0]))
    overlap_wrong_angle = grasp_to_corners(np.array([0.0, 0.0, 6.0, 2.0, 40.0]))   # IoU > 25%, 40° off
    right_angle_far = grasp_to_corners(np.array([100.0, 0.0, 6.0, 2.0, 0.0]))     # 0° off, no overlap
    assert M.rect_iou(pred, overlap_wrong_angle) > 0.25
    assert not M.is_correct(pred, [overlap_wrong_angle, right_angle_far])
    assert M.is_correct(pred, [overlap_wrong_angle, right_angle_far, pred])
    assert not M.is_correct(pred, np.zeros((0, 4, 2)))


def test_miss_modes_hand_worked():
    """Each mode from a case worked by hand against gt = [0, 4] x [0, 1] (grasp angle 0°)."""
    gt = box(0, 0, 4, 1)
    turned = grasp_to_corners(np.array([2.0, 0.5, 1.0, 4.0, 90.0]))  # the same area as gt's, the angle 90° off
    cases = {
        "hit": box(1, 0, 5, 1),                  # IoU 3/5
        "wrong angle": turned,                   # IoU 1 (the same polygon), 90° off
        "shifted": box(3, 0, 7, 1),              # IoU 1/7, 0° off
        "shifted, wrong angle": grasp_to_corners(np.array([5.6, 0.5, 1.0, 4.0, 90.0])),  # IoU 0.4/7.6, 90° off
        "elsewhere": box(10, 0, 14, 1),          # no overlap
    }
    assert M.rect_iou(cases["shifted, wrong angle"], gt) == pytest.approx(0.4 / 7.6)
    preds = [c[None] for c in cases.values()] + [np.zeros((0, 4, 2)), box(0, 0, 4, 1)[None]]
    gts = [[gt]] * (len(cases) + 1) + [np.zeros((0, 4, 2))]
    modes = M.miss_modes(preds, gts)
    assert [M.MISS_MODES[k] for k in modes] == list(cases) + ["no prediction", "unlabelled"]
    # hits agree with top1_correct, and the precedence holds with several ground truths: a shifted label and
    # a wrongly angled one make "wrong angle"; adding gt itself makes a hit.
    np.testing.assert_array_equal(modes == 0, M.top1_correct(preds, gts))
    assert M.MISS_MODES[M.miss_modes([gt[None]], [[box(3, 0, 7, 1), turned]])[0]] == "wrong angle"
    assert M.miss_modes([gt[None]], [[box(3, 0, 7, 1), turned, gt]])[0] == 0
    s = M.miss_summary(modes)
    assert s["n_images"] == 7 and s["hit"] == pytest.approx(1 / 7) and sum(s[m] for m in M.MISS_MODES) == pytest.approx(1)


def test_top1_uses_highest_score():
    gt = box(0, 0, 4, 1)
    good, bad = gt.copy(), box(10, 10, 14, 11)
    preds = [np.stack([bad, good])]
    assert M.top1_accuracy(preds, [[gt]]) == 0.0                       # unsorted: first is top-1
    assert M.top1_accuracy(preds, [[gt]], [np.array([0.9, 0.1])]) == 0.0
    assert M.top1_accuracy(preds, [[gt]], [np.array([0.1, 0.9])]) == 1.0
    # An image with no prediction is wrong.
    ok = M.top1_correct([good[None], np.zeros((0, 4, 2))], [[gt], [gt]])
    np.testing.assert_array_equal(ok, [True, False])
    with pytest.raises(ValueError):
        M.top1_accuracy(preds, [[gt], [gt]])


def test_paper_tables_hand_worked_grid():
    gt = box(0, 0, 4, 1)
    sq0 = grasp_to_corners(np.array([0.0, 0.0, 2.0, 2.0, 0.0]))
    sq18 = grasp_to_corners(np.array([0.0, 0.0, 2.0, 2.0, 18.0]))
    preds = [box(2, 0, 6, 1)[None],    # IoU 1/3, angle 0
             sq18[None],               # IoU >= 1/√2 (a square and its rotation), angle 18°
             np.zeros((0, 4, 2)),      # nothing predicted
             gt[None]]                 # exact
    gts = [[gt], [sq0], [gt], [gt]]
    t = M.paper_tables(preds, gts)
    assert t["n_images"] == 4
    assert t["table1"]["jaccard"] == [0.25, 0.30, 0.35, 0.40] and t["table1"]["angle_deg"] == 30.0
    np.testing.assert_allclose(t["table1"]["accuracy"], [3 / 4, 3 / 4, 2 / 4, 2 / 4])
    assert t["table2"]["angle_deg"] == [15.0, 20.0, 25.0, 30.0] and t["table2"]["jaccard"] == 0.25
    np.testing.assert_allclose(t["table2"]["accuracy"], [2 / 4, 3 / 4, 3 / 4, 3 / 4])
    md = M.tables_markdown({"Light": {"image-wise": t}})
    assert "Table I" in md and "Table II" in md
    assert "| Light | 75.0 | 75.0 | 50.0 | 50.0 | - | - | - | - |" in md
    assert "| Light | 50.0 | 75.0 | 75.0 | 75.0 | - | - | - | - |" in md


def test_object_bootstrap_quantiles_match_the_enumerated_resamples():
    """Four objects: all 4**4 resamples enumerated give the exact bootstrap distribution of the weighted mean;
    the Monte-Carlo interval lies between its 2 % and 3 % (97 % and 98 %) quantiles."""
    import itertools
    s, w = np.array([0.1, 0.4, 0.7, 0.95]), np.array([100, 300, 200, 400])
    exact = np.sort([(s[list(p)] * w[list(p)]).sum() / w[list(p)].sum()
                     for p in itertools.product(range(4), repeat=4)])
    q = lambda f: exact[int(np.ceil(f * len(exact))) - 1]  # noqa: E731 (the smallest value with CDF >= f)
    mean, lo, hi = M.object_bootstrap(s, w, n_boot=40_000)
    assert mean == pytest.approx((s * w).sum() / w.sum())
    assert q(0.02) <= lo <= q(0.03) and q(0.97) <= hi <= q(0.98)
    with pytest.raises(ValueError, match="at least two objects"):
        M.object_bootstrap(s[:1], w[:1])


def test_object_intervals_share_the_draws_and_give_the_margin():
    po = {"a": {"frames": 10, "detector": 0.9, "nn": 0.6}, "b": {"frames": 30, "detector": 0.5, "nn": 0.2},
          "c": {"frames": 20, "detector": 0.7, "nn": 0.4}}
    oc = M.object_intervals(po, margin_over="nn", n_boot=2000)
    assert oc["n_objects"] == 3
    assert oc["margin"] == pytest.approx([0.3, 0.3])  # the same difference on every object: no spread
    lo, hi = oc["detector"]  # the same resamples as the baseline's, shifted by the constant 0.3
    assert (lo - 0.3, hi - 0.3) == pytest.approx(tuple(oc["nn"]))
    assert 0.5 <= lo < hi <= 0.9
    one = M.object_intervals({"a": po["a"]}, margin_over="nn")
    assert one["n_objects"] == 1 and np.isnan(one["detector"]).all() and np.isnan(one["margin"]).all()
    with pytest.raises(ValueError, match="no per-object scores of 'x'"):
        M.object_intervals(po, margin_over="x")


def test_pct_interval_hand_worked():
    assert M.pct_interval((0.1234, 0.5)) == "[12.3, 50.0]"
    assert M.pct_interval((-0.02, 0.031), "+") == "[-2.0, +3.1]"
    assert M.pct_interval(None) == "-" and M.pct_interval((float("nan"), float("nan")), "+") == "-"


def test_label_blind_hits_is_the_mean_top1_of_each_candidate():
    """Hand-worked: of three true good grasps, one is the scored label, one crosses it at 90 deg, one lies 40 px
    away: a draw among them is accepted a third of the time at every threshold; frames without candidates or
    without labels are misses.  Then against the brute force: each candidate scored as a top-1 on its own."""
    lab = grasp_to_corners(np.array([50.0, 40.0, 30.0, 12.0, 20.0]))
    cross = grasp_to_corners(np.array([50.0, 40.0, 30.0, 12.0, 110.0]))
    far = grasp_to_corners(np.array([90.0, 40.0, 30.0, 12.0, 20.0]))
    cands = [np.stack([lab, cross, far]), np.zeros((0, 4, 2)), np.stack([lab])]
    gts = [lab[None], lab[None], np.zeros((0, 4, 2))]
    np.testing.assert_allclose(M.label_blind_hits(cands, gts), [[1 / 3] * 4, [0] * 4, [0] * 4])
    rng = np.random.default_rng(4)
    cands = [grasp_to_corners(np.column_stack([rng.uniform(30, 70, (n, 2)), rng.uniform(10, 40, (n, 2)),
                                               rng.uniform(0, 180, n)])) for n in (1, 5, 9)]
    gts = [c[:2] for c in cands]
    brute = [np.mean([M.top1_hits([c[None]], [g])[0] for c in cs], axis=0) for cs, g in zip(cands, gts)]
    np.testing.assert_allclose(M.label_blind_hits(cands, gts), brute)
    with pytest.raises(ValueError, match="one entry per image"):
        M.label_blind_hits(cands, gts[:2])
