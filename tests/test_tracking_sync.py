import numpy as np
import pytest

from evgrasp.camera import DAVIS240
from evgrasp.tracking.sync import (SyncParams, aligned_windows, map_trajectory, misalignment, phase_error_us,
                                   pick_boundaries, step_offset_us)

T = 500_000  # motion period, µs
# Four steps of 2 periods with 200 ms gaps: [0, 1.0), [1.2, 2.2), [2.4, 3.4), [3.6, 4.6) s.
STEPS = [dict(t_start_us=i * 1_200_000, t_end_us=i * 1_200_000 + 2 * T) for i in range(4)]
ENDS = np.array([s["t_end_us"] for s in STEPS])


def test_eq1_hand_worked():
    n, win = aligned_windows(ENDS, T)
    # n_i = smallest n with 4.6 s - n*0.5 s <= end_i: 4.6-1.0=3.6 -> n=8 (0.6 s), 2.4 -> 5 (2.1 s), 1.2 -> 3 (3.1 s), 0.
    assert n.tolist() == [8, 5, 3, 0]
    assert win.tolist() == [[100_000, 600_000], [1_600_000, 2_100_000], [2_600_000, 3_100_000],
                            [4_100_000, 4_600_000]]
    for s, (a, b) in zip(STEPS, win):  # each aligned period lies inside its step
        assert s["t_start_us"] <= a < b <= s["t_end_us"]


def test_mapping_on_analytic_periodic_motion():
    def pos(t):  # periodic image trajectory of one marker, (C, 2) px
        ph = 2 * np.pi * np.asarray(t, float) / T
        return np.stack([100 + 20 * np.sin(ph), 80 + 10 * np.cos(2 * ph)], axis=-1)

    n, win = aligned_windows(ENDS, T)
    t_led = np.arange(STEPS[0]["t_start_us"], STEPS[0]["t_end_us"], 1000)
    for dst in (2, 3):
        t_map, xy = map_trajectory(t_led, pos(t_led), win[0], step_offset_us(n, 0, dst, T))
        assert len(t_map) == 500
        assert np.all((t_map >= win[dst][0]) & (t_map < win[dst][1]))
        assert np.allclose(xy, pos(t_map), atol=1e-9)


def test_period_error_gives_analytic_time_misalignment():
    true_T = T + 300  # the arm is 0.3 ms slower than the nominal period
    n, _ = aligned_windows(ENDS, T)
    off = step_offset_us(n, 0, 3, T)
    # (n0 - n3) = 8 periods: the nominal shift misses 8 * 300 us = -2.4 ms of phase.
    assert phase_error_us(off, true_T) == pytest.approx(-8 * 300)
    assert phase_error_us(off, T) == 0


def test_picked_boundaries():
    rng = np.random.default_rng(0)
    picked = pick_boundaries(STEPS, 20.0, rng)
    assert picked.shape == (4, 2) and picked.dtype == np.int64
    err = picked - np.array([[s["t_start_us"], s["t_end_us"]] for s in STEPS])
    assert 0 < np.abs(err).max() < 100_000
    assert np.array_equal(pick_boundaries(STEPS, 0.0, 1), np.array([[s["t_start_us"], s["t_end_us"]] for s in STEPS]))
    assert np.array_equal(pick_boundaries(STEPS, 20.0, 5), pick_boundaries(STEPS, 20.0, 5))
    with pytest.raises(ValueError):
        SyncParams(pick_sigma_ms=-1)
    with pytest.raises(ValueError):
        aligned_windows(ENDS, 0)


def test_misalignment_on_ground_truth_poses():
    # Camera circling above the origin with period T; fixed world points on the table.
    gt_t = np.arange(0, 4_600_000, 1000)
    ph = 2 * np.pi * gt_t / T
    poses = np.tile(np.eye(4), (len(gt_t), 1, 1))
    poses[:, :3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down
    poses[:, 0, 3] = 0.02 * np.cos(ph)
    poses[:, 1, 3] = 0.02 * np.sin(ph)
    poses[:, 2, 3] = 0.5
    pts = np.array([[0.03, 0.02, 0.0], [-0.03, 0.02, 0.0], [0.03, -0.02, 0.0], [-0.03, -0.02, 0.0]])
    t_src = np.arange(0, 500_000, 1000)  # + 8 T stays inside the ground truth
    exact = misalignment(t_src, t_src + 8 * T, gt_t, poses, DAVIS240.K, pts)
    assert exact["px_max"] < 1e-9 and exact["ms_best"] == 0.0
    late = misalignment(t_src, t_src + 8 * T - 5000, gt_t, poses, DAVIS240.K, pts)
    # 5 ms of a 2 cm circle at 0.5 m: speed 2*pi*0.02/0.5 s = 0.251 m/s -> 1.26 mm -> f/z * 1.26 mm px.
    want_px = DAVIS240.focal_px / 0.5 * 2 * np.pi * 0.02 / 0.5 * 0.005
    assert late["px_median"] == pytest.approx(want_px, rel=0.01)
    assert late["ms_best"] == -5.0 and late["px_median_at_best"] < 1e-9
