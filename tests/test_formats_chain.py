"""The annotation chain on a recording: the same outputs from every format, LEDs where they blink, and on a twin
episode the dataset build's tracked labels exactly."""
import json

import h5py
import numpy as np
import pytest

from evgrasp.events import concat_events, make_events
from evgrasp.formats import write_recording
from evgrasp.formats.aedat4 import available as dv_available
from evgrasp.formats.chain import Protocol, load_protocol, main, run_chain
from evgrasp.io import StepInfo
from evgrasp.tracking.synth import synthetic_leds

W, H = 240, 180
PERIODS = (3000, 3800, 4400, 5000)
GOOD = np.array([[100.0, 60.0], [100.0, 100.0], [140.0, 60.0], [140.0, 100.0]])  # LED order 1-4
BAD = np.array([[60.0, 120.0], [60.0, 150.0], [90.0, 120.0], [90.0, 150.0]])
STEPS = [("led_good", 0, 300_000, "good"), ("led_bad", 400_000, 700_000, "bad"),
         ("object_dark", 800_000, 1_000_000, None), ("object_bright", 1_100_000, 1_300_000, None)]


def static_rig_recording(lit=("good", "bad")):
    """A motionless four-LED rig: each LED step blinks its layout (those in ``lit``; the others are dark); the
    object-only steps hold noise only."""
    rng = np.random.default_rng(3)
    parts = []
    for name, t0, t1, leds in STEPS:
        if leds in lit:
            ev, _ = synthetic_leds(t1 - t0, GOOD if leds == "good" else BAD, PERIODS, rng=rng, noise_hz=1.0)
        else:
            n = int(5 * W * H * (t1 - t0) * 1e-6)
            ev = make_events(np.sort(rng.integers(0, t1 - t0, n)), rng.integers(0, W, n), rng.integers(0, H, n),
                             rng.integers(0, 2, n))
        ev["t"] += t0
        parts.append(ev)
    return concat_events(parts)


def steps_file(path, periods=PERIODS):
    doc = {"led_periods_us": list(periods), "motion_period_us": 100_000,
           "steps": [{"name": n, "t_start_us": a, "t_end_us": b} for n, a, b, _ in STEPS]}
    path.write_text(json.dumps(doc))
    return path


def arrays(path):
    with h5py.File(path, "r") as f:
        out = {}
        f.visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else None)
    return out


def test_chain_same_outputs_from_every_format(tmp_path):
    ev = static_rig_recording()
    steps = steps_file(tmp_path / "steps.json")
    exts = ["h5", "aedat", "aedat3", "npy"] + (["aedat4"] if dv_available() else [])
    results = {}
    for ext in exts:
        rec = write_recording(tmp_path / ext / f"rig.{ext}", ev, W, H)
        assert main([str(rec), "--steps", str(steps), "--out", str(tmp_path / f"out_{ext}")]) == 0
        results[ext] = {name: arrays(tmp_path / f"out_{ext}" / name)
                        for name in ("tracks.h5", "annotations.h5", "dataset/dataset.h5")}
    ref = results["h5"]
    for ext, res in results.items():
        for name, a in res.items():
            assert a.keys() == ref[name].keys()
            for k in a:
                assert np.array_equal(a[k], ref[name][k], equal_nan=a[k].dtype.kind == "f"), (ext, name, k)
    out = tmp_path / "out_h5"
    # the LEDs are tracked where they blink, and the single grasps are the layouts' rectangles
    tr = ref["tracks.h5"]
    for layout, centres in (("good", GOOD), ("bad", BAD)):
        xy = tr[f"led_{layout}/xy_labelled"][100:]  # after the filters have locked
        assert np.nanmax(np.abs(xy - centres)) < 1.0
    from evgrasp.annotate import parallelogram_to_rectangle

    ds = ref["dataset/dataset.h5"]
    n = sum(len(range(a, b - 20_000 + 1, 20_000)) for _, a, b, leds in STEPS if leds is None)
    assert ds["frames/merged"].shape == (n, H, W, 3) and ds["frames/lighting"].tolist() == [0] * 10 + [1] * 10
    for layout, centres in (("good", GOOD), ("bad", BAD)):
        np.testing.assert_allclose(ds[f"grasps/tracked/{layout}"], np.broadcast_to(
            parallelogram_to_rectangle(centres), (n, 4, 2)), atol=1.0)
    assert "grasps/gt/good" not in ds  # no ground truth, and the files say so
    with h5py.File(out / "dataset/dataset.h5", "r") as f:
        assert f.attrs["ground_truth"] == "none"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == n and summary["frames_with_good"] == n and "none" in summary["ground_truth"]
    splits = json.loads((out / "dataset/splits.json").read_text())
    assert sorted(sum(splits["image_wise"]["folds"], [])) == list(range(n))
    assert (out / "trails.png").stat().st_size > 0
    # a finished chain is kept unless asked
    assert main([str(tmp_path / "h5/rig.h5"), "--steps", str(steps), "--out", str(out)]) == 2


def test_multi_grasps_follow_the_annotation(tmp_path):
    ev = static_rig_recording()
    rec = write_recording(tmp_path / "rig.aedat", ev, W, H)
    corners = [[[110.0, 70.0], [110.0, 90.0], [130.0, 70.0], [130.0, 90.0]]]
    (tmp_path / "g.json").write_text(json.dumps({"t_us": 900_000, "corners": corners, "good": [True]}))
    assert main([str(rec), "--steps", str(steps_file(tmp_path / "s.json")), "--out", str(tmp_path / "o"),
                 "--grasps", str(tmp_path / "g.json")]) == 0
    with h5py.File(tmp_path / "o/dataset/dataset.h5", "r") as f:
        multi, good = f["grasps/tracked/multi"][()], f["grasps/tracked/multi_good"][()]
    # a static rig: every cycle's homography is near the identity, so the grasp stays where it was annotated
    assert multi.shape == (20, 1, 4, 2) and good.all()
    np.testing.assert_allclose(multi[:, 0], np.broadcast_to(corners[0], (20, 4, 2)), atol=1.0)


@pytest.mark.parametrize("lit, code, says", [
    (("good",), 0, "warning: no frame got the bad grasp: the LEDs of the LED-bad step were not tracked"),
    ((), 1, "error: no frame got a grasp label: the LEDs of the LED-good and LED-bad steps were not tracked"),
])
def test_untracked_leds_are_reported(tmp_path, capsys, lit, code, says):
    rec = write_recording(tmp_path / "rig.h5", static_rig_recording(lit), W, H)
    assert main([str(rec), "--steps", str(steps_file(tmp_path / "s.json")), "--out", str(tmp_path / "o")]) == code
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith(says)
    summary = json.loads((tmp_path / "o/summary.json").read_text())  # the outputs stay, to look at
    assert summary["frames_with_bad"] == 0 and (summary["frames_with_good"] > 0) == bool(lit)
    assert (tmp_path / "o/trails.png").stat().st_size > 0


def test_protocol_errors(tmp_path):
    steps = [StepInfo(n, a, b, "bright", leds) for n, a, b, leds in STEPS]
    with pytest.raises(ValueError, match="LED-good"):
        Protocol(PERIODS, 1e5, tuple(steps[1:]))
    with pytest.raises(ValueError, match="time order"):
        Protocol(PERIODS, 1e5, (steps[1], steps[0], *steps[2:]))
    with pytest.raises(ValueError, match="motion period"):
        Protocol(PERIODS, 0.0, tuple(steps))
    with pytest.raises(ValueError, match="distinct"):
        load_protocol(steps_file(tmp_path / "s.json"), periods_us=[3000, 3000, 4400, 5000])
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="not a steps file"):
        load_protocol(tmp_path / "bad.json")
    p = load_protocol(steps_file(tmp_path / "s.json"))
    assert [(s.leds, s.lighting) for s in p.steps] == [("good", "bright"), ("bad", "bright"), (None, "dark"),
                                                      (None, "bright")]


@pytest.mark.slow
def test_chain_on_a_twin_episode_gives_the_builds_labels(tmp_path):
    """A smoke-preset episode, exported to AEDAT 2.0: the chain's labels and frames are the dataset build's
    (tracked source), with the build's step boundaries picked exactly."""
    import subprocess
    import sys

    from evgrasp.dataset import DatasetParams, process_episode
    from evgrasp.formats.export import export_folder
    from evgrasp.tracking.sync import SyncParams

    subprocess.run([sys.executable, "generate.py", "--preset", "smoke", "--out", str(tmp_path / "gen"),
                    "--no-previews"], check=True)
    ep = sorted((tmp_path / "gen/episodes").glob("*.h5"))[0]
    params = DatasetParams(sync=SyncParams(pick_sigma_ms=0.0))
    ref = process_episode(ep, params, seed=0)
    rec = export_folder(tmp_path / "gen", "aedat2", progress=False)[0]
    run_chain(rec, load_protocol(rec.with_name(ep.stem + ".steps.json")), tmp_path / "chain", params, seed=0)
    got = arrays(tmp_path / "chain/dataset/dataset.h5")
    assert np.array_equal(got["frames/merged"], ref["frames/merged"])
    for k in ("good", "bad"):
        assert np.array_equal(got[f"grasps/tracked/{k}"], ref[f"grasps/tracked/{k}"], equal_nan=True)
