"""The recorder: LED switching instants, compositing against brute-force renders, blink edges in the events."""
import dataclasses

import numpy as np
import pytest

from evgrasp.emulator import DVSParams
from evgrasp.io import EpisodeFile
from evgrasp.record import SamplingParams, _Recorder, episode_seed, record_episode
from evgrasp.emulator import DVSEmulator


@pytest.fixture(scope="module")
def rig():
    from sim.envs import GraspRig, RigConfig

    # the clean world: compositing is exact there (the realistic light layer has tests of its own)
    cfg = dataclasses.replace(RigConfig.smoke(realism="clean"), motion_period_s=0.3, tilt_deg=3.0, yaw_deg=3.0,
                              gap_s=0.02, settle_s=0.2)
    return GraspRig(cfg, seed=5)


def test_recorder_switch_times_match_a_microsecond_scan(rig):
    p = DVSParams.twin_v02()
    got = _Recorder(rig, DVSEmulator(rig.camera.width, rig.camera.height, p), SamplingParams(), p.eps, 0.2).switches
    states = rig.led_state(np.arange(-1, rig.duration_us + 1))  # every microsecond of the episode
    brute = np.arange(0, rig.duration_us + 1)[np.any(states[1:] != states[:-1], axis=1)]
    np.testing.assert_array_equal(got, brute)


def test_composited_frames_equal_brute_force_renders(rig):
    p = DVSParams.twin_v02()
    rec = _Recorder(rig, DVSEmulator(rig.camera.width, rig.camera.height, p), SamplingParams(), p.eps, 0.2)
    rng = np.random.default_rng(0)
    for s in rig.steps[:2]:
        for t in rng.integers(s.t_start_us, s.t_end_us, 3):
            sample = rec.sample(int(t))
            for _ in range(3):
                state = rng.random(4) < 0.5
                brute = np.log(rig.intensity(int(t), state) + np.float32(p.eps))
                np.testing.assert_array_equal(rec.frame(sample[0], sample, state), brute)


@pytest.fixture(scope="module")
def static_rig():
    from sim.envs import GraspRig, RigConfig

    # A low object and a still camera: every LED stays at the same pixels and in view.
    cfg = dataclasses.replace(RigConfig.smoke(realism="clean"), object_name="torus_00", motion_period_s=0.1, gap_s=0.02,
                              settle_s=0.2, tilt_deg=0.0, yaw_deg=0.0)
    return GraspRig(cfg, seed=5)


def test_ideal_sensor_fires_at_the_exact_blink_edges(static_rig, tmp_path):
    st = record_episode(static_rig, tmp_path / "e.h5", seed=1, dvs=DVSParams.ideal())
    assert st["events"] > 0
    with EpisodeFile(tmp_path / "e.h5") as f:
        assert f.attrs["object"] == static_rig.config.object_name and f.steps[0].name == "led_good"
        from importlib import metadata
        libs = f.attrs["library_versions"]  # what the bytes depend on, read back independently
        assert libs["manifold3d"] == metadata.version("manifold3d") and libs["mujoco"] == metadata.version("mujoco")
        s = f.step("led_good")
        ev = f.events(s.t_start_us + 1, s.t_end_us - 1)  # the LEDs are placed and removed at the bounds
        k_mid = (s.t_start_us + s.t_end_us) // 2000
        assert f.gt("led_visible")[k_mid].all()
        for k in range(4):
            period, phase = int(f.scene("led_period_us")[k]), int(f.scene("led_phase_us")[k])
            x, y = np.round(f.gt("led_px")[k_mid, k]).astype(int)
            px = ev[(ev["x"] == x) & (ev["y"] == y)]
            on, off = px[px["p"] == 1], px[px["p"] == 0]
            # ON at phase + n P, OFF at phase + n P + P/2 (evgrasp.markers.led_on), to the microsecond.
            d_on = np.abs((on["t"] - phase + period // 2) % period - period // 2)
            d_off = np.abs((off["t"] - phase) % period - period // 2)
            assert len(on) and len(off) and d_on.max() <= 1 and d_off.max() <= 1
            edges = np.unique(np.round((on["t"] - phase) / period))
            assert len(edges) >= (s.t_end_us - s.t_start_us) // period - 1


def test_episode_seed_is_identity_based():
    assert episode_seed(0, "box_00", 0) == episode_seed(0, "box_00", 0) != episode_seed(0, "box_00", 1)
    assert episode_seed(0, "box_00", 0) != episode_seed(1, "box_00", 0)


@pytest.mark.parametrize("dvs", [DVSParams.ideal(), DVSParams.twin_v02().replace(shot_rate_hz=0.0)])
def test_sparse_led_updates_equal_dense_composites(rig, dvs):
    """LED pixels get the same samples either way (identical events); the rest follow the same line."""
    from evgrasp.record import stream_events

    s = next(s for s in rig.steps if s.leds == "good")
    t0, t1 = s.t_start_us + 50_000, s.t_start_us + 90_000
    ev = {}
    for sparse in (True, False):
        st = {}
        ev[sparse] = np.concatenate([e for _, e in stream_events(
            rig, seed=3, dvs=dvs, sampling=SamplingParams(sparse_leds=sparse), t0_us=t0, t1_us=t1, stats=st)])
        ev[sparse] = ev[sparse][np.lexsort((ev[sparse]["t"], ev[sparse]["x"], ev[sparse]["y"]))]
    a, b = ev[True], ev[False]
    led = np.zeros((rig.camera.height, rig.camera.width), bool)
    for t in range(t0, t1 + 1, 2000):
        led |= rig.layers(t).led_id >= 0
    on_a, on_b = led[a["y"], a["x"]], led[b["y"], b["x"]]
    assert on_b.sum() > 100  # the blinks
    if dvs.cutoff_hz == 0:
        assert a.tobytes() == b.tobytes() or (len(a) == len(b) and np.abs(a["t"] - b["t"]).max() <= 1)
    else:  # the low-pass cutoff of the rest follows the render interval's ends, not each piece's
        assert abs(len(a) - len(b)) <= 0.02 * len(b)
        assert abs(int(on_a.sum()) - int(on_b.sum())) <= 0.02 * on_b.sum()


def test_bench_phenomena_table_takes_medians_and_prices_rows_against_real():
    """--phenomena --repeats: each row's median over the rounds, its range, the ratio to clean's median, and
    1 / median - 1 / real's median CPU s per sim s (hand-worked: real 0.5 -> 2 CPU s per sim s)."""
    from evgrasp.bench.record import phenomena_table

    t = phenomena_table({"clean": [1.0, 0.8, 1.2], "real": [0.5, 0.4, 0.6], "real, plain": [0.8, 0.25, 0.9]},
                        {"clean": 10.0, "real": 20.0, "real, plain": 15.0}).splitlines()
    assert t[1].split()[1:] == ["1.000", "0.800-1.200", "1.00", "10", "-1.000"]
    assert t[2].split()[1:] == ["0.500", "0.400-0.600", "0.50", "20", "+0.000"]
    assert t[3].split()[2:] == ["0.800", "0.250-0.900", "0.80", "15", "-0.750"]  # 1 / 0.8 - 2


def test_bench_phenomena_rows_each_switch_off_one_group():
    """python -m evgrasp.bench.record --phenomena: besides clean and real, every row is real with exactly
    the fields it names changed (or another pixel), and each changed group differs from real's."""
    import dataclasses

    from evgrasp.bench.record import phenomena
    from evgrasp.emulator import DVSParams
    from sim.envs import RigConfig

    real = RigConfig(realism="real")
    rows = phenomena()
    assert [r[0] for r in rows[:2]] == ["clean", "real"] and len({r[0] for r in rows}) == len(rows)
    for label, over, dvs in rows[1:]:
        cfg = RigConfig(**{"realism": "real", **over})
        changed = {f.name for f in dataclasses.fields(cfg) if getattr(cfg, f.name) != getattr(real, f.name)}
        assert changed == set(over), label
        assert dvs is None or dvs != DVSParams.davis240(), label
    assert sum(not over and dvs is None for _, over, dvs in rows[1:]) == 1  # only "real" itself


def test_recorder_kernels_match_numpy():
    """The recorder's one-pass helpers against numpy: the refinement count (float32 comparison, as numpy
    compares a float32 array with a float bound) and the light layer's per-LED pixel bits."""
    from evgrasp.record import _count_over, _light_bits

    rng = np.random.default_rng(4)
    a, b = rng.normal(0, 0.2, (2, 500)).astype(np.float32)
    la, lb = rng.integers(-1, 4, (2, 500)).astype(np.int8)
    bound = 0.1 * 0.15  # max_log_change x c_min
    mask = (la < 0) & (lb < 0)
    assert _count_over(a, b, la, lb, np.float32(bound)) == (np.count_nonzero((np.abs(b - a) > bound) & mask),
                                                           np.count_nonzero(mask))
    light = np.where(rng.random((4, 500)) < 0.3, rng.random((4, 500)), 0.0).astype(np.float32)
    bits = _light_bits(light)
    for k in range(4):
        np.testing.assert_array_equal((bits >> k) & 1 == 1, light[k] > 0)
    assert not np.any(bits >> 4)


def test_sampling_bench_measures_against_hand_counts():
    """evgrasp.bench.sampling's measures on hand-made streams: one event moved to the next window counts twice
    in the windowed counts and not at all over the span; an extra event shows in the event total."""
    from evgrasp.bench.sampling import compare, count_maps, relative_l1
    from evgrasp.events import make_events

    W, H = 4, 3
    ref = make_events([5, 15, 25, 32], [0, 1, 1, 3], [0, 0, 2, 2], [1, 0, 1, 1])
    maps = count_maps(ref, 0, 40, 10, W, H)
    assert maps.shape == (4, W * H) and maps.sum() == 4
    assert maps[0, 0] == 1 and maps[1, 1] == 1 and maps[2, 2 * W + 1] == 1 and maps[3, 2 * W + 3] == 1
    assert count_maps(ref, 10, 40, 30, W, H).sum() == 3  # the event at t=5 lies before the span
    moved = make_events([5, 15, 25, 35 + 1], [0, 1, 1, 3], [0, 0, 2, 2], [1, 0, 1, 1])  # still the last window
    late = make_events([5, 15, 25 + 10, 32], [0, 1, 1, 3], [0, 0, 2, 2], [1, 0, 1, 1])  # third event one window on
    m = compare(late, ref, 0, 40, W, H, window_us=10)
    assert m["events"] == 0.0 and m["counts_l1"] == pytest.approx(2 / 4) and m["span_l1"] == 0.0
    assert compare(moved, ref, 0, 40, W, H, window_us=10)["counts_l1"] == 0.0
    extra = np.concatenate([ref, make_events([7], [2], [1], [0])])
    m = compare(np.sort(extra, order="t"), ref, 0, 40, W, H, window_us=10)
    assert m["events"] == pytest.approx(0.25) and m["counts_l1"] == pytest.approx(0.25)
    assert m["span_l1"] == pytest.approx(0.25) and m["frames_mad"].shape == (3,) and m["frames_mad"].max() > 0
    assert np.all(compare(ref, ref, 0, 40, W, H, window_us=10)["frames_mad"] == 0)
    assert relative_l1(np.zeros(3), np.zeros(3)) == 0.0 and relative_l1([1, 3], [2, 2]) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="no whole window"):
        count_maps(ref, 0, 5, 10, W, H)
