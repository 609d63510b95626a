"""Tests for evgrasp.dataset on tiny synthetic episodes written in the episode layout (evgrasp.io)."""
import dataclasses
import json

import h5py
import numpy as np
import pytest

import evgrasp.dataset as ds
from evgrasp.annotate import parallelogram_to_rectangle
from evgrasp.camera import DAVIS240, project
from evgrasp.dataset import DatasetParams, GraspFrames, build, make_splits, sync_times
from evgrasp.encode import merged
from evgrasp.events import concat_events, make_events
from evgrasp.io import EpisodeWriter, StepInfo
from evgrasp.markers import DEFAULT_PERIODS_US, grasp_to_corners
from evgrasp.tracking.filters import TrackerParams
from evgrasp.tracking.sync import SyncParams
from evgrasp.tracking.synth import synthetic_leds

T_US = 200_000  # motion period of the synthetic arm
STEPS = (StepInfo("led_good", 0, 400_000, "bright", "good"), StepInfo("led_bad", 450_000, 850_000, "bright", "bad"),
         StepInfo("object_dark", 900_000, 1_300_000, "dark", None),
         StepInfo("object_bright", 1_350_000, 1_750_000, "bright", None))
DURATION_US = 1_750_000
FAST = DatasetParams(tracker=TrackerParams(n_particles=200), k_folds=3, sync=SyncParams(pick_sigma_ms=0.0))


def _pose(t_us, phase):
    """World-from-camera (..., 4, 4): the camera 0.35 m above the table, looking down, swaying with period T."""
    w = 2 * np.pi * np.asarray(t_us, dtype=np.float64) / T_US + phase
    yaw, tilt = 0.05 * np.sin(w + 1.0), 0.04 * np.cos(w)
    P = np.zeros(np.shape(w) + (4, 4))
    for idx in np.ndindex(np.shape(w)):
        cz, sz, cx, sx = np.cos(yaw[idx]), np.sin(yaw[idx]), np.cos(tilt[idx]), np.sin(tilt[idx])
        Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        P[idx][:3, :3] = Rz @ Rx @ np.diag([1.0, -1.0, -1.0])
        P[idx][:3, 3] = [0.005 * np.sin(w[idx]), 0.003 * np.cos(w[idx]), 0.35]
        P[idx][3, 3] = 1
    return P


def _world_rect(cx, cy, w, h, th):
    c = grasp_to_corners(np.array([cx, cy, w, h, th]))
    return np.column_stack([c, np.zeros(4)])


def write_episode(path, name, seed):
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi)
    K = DAVIS240.K
    good = _world_rect(0.0, 0.0, 0.04, 0.03, rng.uniform(0, 180))
    bad = _world_rect(0.015, -0.01, 0.05, 0.02, rng.uniform(0, 180))
    extra = _world_rect(-0.01, 0.01, 0.03, 0.02, rng.uniform(0, 180))
    grasps_world = np.stack([good, extra, bad])
    layouts = {"good": good, "bad": bad}
    chunks = []
    for s in STEPS:
        dur = s.t_end_us - s.t_start_us
        if s.leds:
            def centres(tt, s=s):
                P = _pose(np.atleast_1d(tt) + s.t_start_us, phase)
                return np.stack([project(layouts[s.leds], p, K)[0] for p in P])
            ev, _ = synthetic_leds(dur, centres, DEFAULT_PERIODS_US, radius_px=1.5, noise_hz=0.5, rng=rng)
        else:  # the object's outline: events along the projected footprint
            tt = np.sort(rng.integers(0, dur, 20 * dur // 1000))
            P = _pose(tt + s.t_start_us, phase)
            u = rng.uniform(0, 4, tt.size)
            side = np.floor(u).astype(int)
            poly = _world_rect(0.0, 0.0, 0.03, 0.02, 30.0)[[0, 1, 3, 2, 0]]
            pts = poly[side] + (u - side)[:, None] * (poly[side + 1] - poly[side])
            uv = np.stack([project(p, q, K)[0] for p, q in zip(pts, P)])
            ev = make_events(tt, np.clip(np.round(uv[:, 0]), 0, 239), np.clip(np.round(uv[:, 1]), 0, 179),
                             rng.integers(0, 2, tt.size))
        ev = ev.copy()
        ev["t"] += s.t_start_us
        chunks.append(ev)
    t_gt = np.arange(0, DURATION_US, 1000, dtype=np.int64)
    pose = _pose(t_gt, phase)
    led_px = np.full((t_gt.size, 4, 2), np.nan)
    for s in STEPS:
        if s.leds:
            m = (t_gt >= s.t_start_us) & (t_gt < s.t_end_us)
            led_px[m] = np.stack([project(layouts[s.leds], p, K)[0] for p in pose[m]])
    grasps_px = np.stack([project(grasps_world, p, K)[0] for p in pose])
    attrs = {"config": {"rig": {"motion_period_s": T_US / 1e6}}, "object": name, "episode_id": path.stem, "seed": seed}
    with EpisodeWriter(path, width=240, height=180, K=K, attrs=attrs) as w:
        w.add_events(concat_events(chunks))
        w.set_steps(STEPS)
        w.set_group("gt", {"t_us": t_gt, "cam_pose": pose, "led_px": led_px, "led_visible": np.isfinite(led_px[..., 0]),
                           "grasps_px": grasps_px})
        w.set_group("scene", {"led_world/good": good, "led_world/bad": bad,
                              "led_period_us": np.asarray(DEFAULT_PERIODS_US, dtype=np.int64),
                              "grasps_world": grasps_world, "grasps_good": np.array([True, True, False])})
        w.close(DURATION_US)
    return {"pose_phase": phase, "good": good, "bad": bad, "grasps_world": grasps_world}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    eps = root / "episodes"
    eps.mkdir()
    truth = {}
    for i, name in enumerate(("box_a", "mug_b", "cyl_c")):
        truth[f"{name}-00"] = write_episode(eps / f"{name}-00.h5", name, seed=i)
    out = root / "out"
    build(eps, out, FAST, seed=0, progress=False)
    return root, eps, out, truth


def test_all_names_exist():
    for name in ds.__all__:
        assert hasattr(ds, name), name


def test_sync_times_hand_worked():
    # steps ending at 400, 850, 1300, 1750 ms; T = 200 ms.  Eq. (1): n = ceil((1750 - end)/200) = 7, 5, 3, 0;
    # aligned windows end at 350, 750, 1150, 1750 ms.  An object-step time t (step 3) maps to the LED step 0
    # by t - (7 - 0)·200 ms, wrapped into [150, 350) ms.
    from evgrasp.tracking.sync import aligned_windows
    n, win = aligned_windows([400_000, 850_000, 1_300_000, 1_750_000], 200_000)
    np.testing.assert_array_equal(n, [7, 5, 3, 0])
    t = np.array([1_550_000, 1_400_500, 1_749_999, 1_350_000])
    got = sync_times(t, n, win, 0, 3, 200_000)
    np.testing.assert_array_equal(got, [150_000, 200_500, 349_999, 150_000])
    assert np.all((got >= 150_000) & (got < 350_000)) and np.all(np.mod(t - got, 200_000) == 0)
    # the bad-LED step (index 1), aligned period [550, 750) ms, seen from object_dark (index 2)
    np.testing.assert_array_equal(sync_times([900_000, 1_299_000], n, win, 1, 2, 200_000), [700_000, 699_000])


def test_frames_and_labels_consistent(built):
    root, eps, out, truth = built
    K = DAVIS240.K
    with h5py.File(out / "dataset.h5", "r") as f:
        assert f.attrs["format_version"] == ds.FORMAT_VERSION
        assert json.loads(f.attrs["params"])["k_folds"] == 3
        episodes = [e.decode() if isinstance(e, bytes) else e for e in f["episodes"][()]]
        objects = [o.decode() if isinstance(o, bytes) else o for o in f["objects"][()]]
        N = f["frames/t0_us"].shape[0]
        assert N == 3 * 2 * 20  # 3 episodes x 2 object-only steps x 400 ms / 20 ms
        assert f["frames/merged"].shape == (N, 180, 240, 3) and f["frames/merged"].chunks == (1, 180, 240, 3)
        t0, t1 = f["frames/t0_us"][()], f["frames/t1_us"][()]
        np.testing.assert_array_equal(t1 - t0, 20_000)
        light = f["frames/lighting"][()]
        np.testing.assert_array_equal(light, np.where(t0 >= 1_350_000, 1, 0))
        ep_idx, obj_idx = f["frames/episode"][()], f["frames/object"][()]
        for e, eid in enumerate(episodes):
            sel = ep_idx == e
            assert objects[obj_idx[sel][0]] == eid.split("-")[0] and np.all(obj_idx[sel] == obj_idx[sel][0])
            tr = truth[eid]
            starts = np.concatenate([np.arange(s.t_start_us, s.t_end_us - 20_000 + 1, 20_000) for s in STEPS[2:]])
            np.testing.assert_array_equal(t0[sel], starts)
            # ground-truth labels at the window centre, computed independently here
            tc = starts + 10_000
            P = _pose(tc, tr["pose_phase"])
            for layout in ("good", "bad"):
                want = np.stack([parallelogram_to_rectangle(project(tr[layout], p, K)[0]) for p in P])
                np.testing.assert_allclose(f[f"grasps/gt/{layout}"][sel], want, atol=1e-3)
            want_multi = np.stack([parallelogram_to_rectangle(project(tr["grasps_world"], p, K)[0]) for p in P])
            np.testing.assert_allclose(f["grasps/gt/multi"][sel][:, :3], want_multi, atol=1e-3)
            np.testing.assert_array_equal(f["grasps/gt/multi_good"][sel][:, :3], [[True, True, False]] * sel.sum())
            # tracked labels: close to the ground truth on these clean synthetic streams
            for name in ("good", "bad", "multi"):
                err = np.linalg.norm(f[f"grasps/tracked/{name}"][sel] - f[f"grasps/gt/{name}"][sel], axis=-1)
                assert np.isfinite(err).mean() > 0.9 and np.nanmedian(err) < 2.0, (eid, name)
        # a frame equals the encoding of its window, recomputed from the episode's events of its step
        from evgrasp.io import EpisodeFile
        j = int(np.flatnonzero(ep_idx == 1)[7])
        with EpisodeFile(eps / f"{episodes[1]}.h5") as ep:
            ev = ep.events(STEPS[2].t_start_us, STEPS[2].t_end_us)
        np.testing.assert_array_equal(f["frames/merged"][j], merged(ev, int(t0[j]), int(t1[j]), 240, 180))


def _check_splits(sp, objects):
    n = len(objects)
    for name in ("image_wise", "object_wise"):
        folds = sp[name]["folds"]
        allidx = np.concatenate([np.asarray(x, dtype=int) for x in folds])
        assert sorted(allidx.tolist()) == list(range(n)), name  # disjoint and covering
    for fold in sp["object_wise"]["folds"]:
        test = np.zeros(n, bool)
        test[fold] = True
        assert not set(np.asarray(objects)[test]) & set(np.asarray(objects)[~test])


def test_splits_disjoint_covering_objects_apart(built):
    root, eps, out, truth = built
    sp = json.loads((out / "splits.json").read_text())
    assert sp["seed"] == 0 and sp["image_wise"]["k"] == 3 and sp["object_wise"]["k"] == 3
    with h5py.File(out / "dataset.h5", "r") as f:
        objects = f["frames/object"][()]
        names = [o.decode() if isinstance(o, bytes) else o for o in f["objects"][()]]
    _check_splits(sp, objects)
    # object_wise names its held-out objects, those of its folds' frames
    for fold, held in zip(sp["object_wise"]["folds"], sp["object_wise"]["objects"]):
        assert held == sorted({names[o] for o in objects[fold]})
    rng = np.random.default_rng(0)
    objs = rng.integers(0, 11, 500)
    s1 = make_splits(objs, k=5, seed=3)
    _check_splits(s1, objs)
    assert s1 == make_splits(objs, k=5, seed=3) and s1 != make_splits(objs, k=5, seed=4)
    sizes = [len(x) for x in s1["image_wise"]["folds"]]
    assert max(sizes) - min(sizes) <= 1
    assert make_splits(np.array(["a", "b"] * 5), k=5, seed=0)["object_wise"]["k"] == 2
    named = make_splits(objs, k=5, seed=3, object_names=[f"obj{i}" for i in range(11)])["object_wise"]
    assert named["folds"] == s1["object_wise"]["folds"]  # names change the listing, not the folds
    assert named["objects"] == [sorted(f"obj{o}" for o in g) for g in s1["object_wise"]["objects"]]


def test_resume_and_overwrite(built, monkeypatch):
    root, eps, out, truth = built
    cache = sorted((out / "cache").glob("*.h5"))
    assert len(cache) == 3
    mtimes = [c.stat().st_mtime_ns for c in cache]
    calls = []
    import evgrasp.dataset.builder as builder
    real = builder.process_episode
    monkeypatch.setattr(builder, "process_episode", lambda *a, **k: calls.append(a) or real(*a, **k))
    build(eps, out, FAST, seed=0, progress=False)  # everything cached: nothing recomputed
    assert calls == [] and [c.stat().st_mtime_ns for c in cache] == mtimes
    cache[1].unlink()  # an interrupted build: one episode missing
    build(eps, out, FAST, seed=0, progress=False)
    assert len(calls) == 1 and calls[0][0].stem == cache[1].stem
    with pytest.raises(ValueError, match="overwrite"):
        build(eps, out, FAST, seed=1, progress=False)
    assert not list((out / "cache").glob("*.tmp")) and not (out / "dataset.h5.tmp").exists()


def test_a_changed_episode_is_not_taken_from_the_cache(built, tmp_path):
    """Episodes regenerated in place (other bytes, same name): the cache of the old file is refused."""
    import shutil
    root, eps, out, truth = built
    eps2, out2 = tmp_path / "eps", tmp_path / "out"
    shutil.copytree(eps, eps2)
    shutil.copytree(out, out2)
    build(eps2, out2, FAST, seed=0, progress=False)  # same bytes: taken from the cache
    files = sorted(eps2.glob("*.h5"))
    shutil.copyfile(files[0], files[1])  # another episode's bytes under episode 1's name
    with pytest.raises(ValueError, match="episode file.*overwrite"):
        build(eps2, out2, FAST, seed=0, progress=False)


def test_overwrite_rebuilds(built, tmp_path):
    root, eps, out, truth = built
    import shutil
    out2 = tmp_path / "copy"
    shutil.copytree(out, out2)
    p = dataclasses.replace(FAST, window_ms=40.0, stride_ms=40.0)
    build(eps, out2, p, seed=0, overwrite=True, progress=False)
    with h5py.File(out2 / "dataset.h5", "r") as f:
        assert f["frames/t0_us"].shape[0] == 3 * 2 * 10
        assert json.loads(f.attrs["params"])["window_ms"] == 40.0


def test_torch_dataset(built):
    root, eps, out, truth = built
    with h5py.File(out / "dataset.h5", "r") as f:
        N = f["frames/t0_us"].shape[0]
        light = f["frames/lighting"][()]
        multi = f["grasps/gt/multi"][()]
        good = f["grasps/gt/good"][()]
    tr = GraspFrames(out, "object_wise", fold=1, subset="train")
    te = GraspFrames(out, "object_wise", fold=1, subset="test")
    assert len(tr) + len(te) == N and not set(tr.indices) & set(te.indices)
    img, tgt = te[3]
    assert img.shape == (3, 180, 240) and img.dtype.is_floating_point and 0 <= img.min() and img.max() <= 1
    j = tgt["index"]
    # the positives: the two good multi-grasps, then the single good grasp
    np.testing.assert_allclose(tgt["corners"].numpy(), np.concatenate([multi[j, :2], good[j][None]]), atol=1e-6)
    dark = GraspFrames(out, "image_wise", fold=0, subset="test", source="tracked", lighting="dark")
    assert len(dark) and np.all(light[dark.indices] == 0)
    with pytest.raises(ValueError, match="fold"):
        GraspFrames(out, "object_wise", fold=7)


def test_validate_and_figures(built, tmp_path):
    root, eps, out, truth = built
    res = ds.annotation_errors(out)
    assert res["n_frames"] == 120 and res["cycles"]["single_good"]["median_px"] < 2.0
    files = ds.write_figures(out, tmp_path / "fig", n_objects=2)
    assert [p.name for p in files] == ["annotations_good.png", "annotations_bad.png", "annotations_multi.png",
                                       "encodings_strip.png"]
    assert all(p.stat().st_size > 1000 for p in files)


@pytest.mark.slow
def test_annotation_error_on_generated_episodes(tmp_path):
    """On the default preset's three episodes (box_00, bottle_00, cylinder_00, seed 0, made here) in the clean world:
    tracked labels within the bounds of docs/validation_annotation.md (the realistic world's figures are on that page
    too; its LED light moves the labels by a few pixels)."""
    from evgrasp.generation import RunConfig, generate

    generate(RunConfig(rig_overrides=(("realism", "clean"),)), tmp_path / "run")
    build(tmp_path / "run" / "episodes", tmp_path / "ds", DatasetParams(), seed=0, progress=False)
    c = ds.annotation_errors(tmp_path / "ds")["cycles"]
    assert c["single_bad_visible"]["n"] > 10_000  # cycles with all four LEDs in view
    for key in ("single_good_visible", "single_bad_visible"):
        if c[key]["n"]:
            assert c[key]["median_px"] < 1.0 and c[key]["within_2px"] >= 0.85, (key, c[key])
    for key in ("single_good", "single_bad", "multi_quad"):  # single good: layouts the object hides 40-50 % of the time
        assert c[key]["median_px"] < 2.0 and c[key]["within_2px"] >= 0.55, (key, c[key])


def _arrays(rng, N=300, G=3):
    """A dataset in memory: frames small enough that N crosses the 256-frame read block."""
    merged = rng.integers(0, 256, (N, 4, 6, 3), dtype=np.uint8)
    frames = {"t0_us": np.arange(N, dtype=np.int64) * 20_000, "t1_us": np.arange(1, N + 1, dtype=np.int64) * 20_000,
              "episode": (np.arange(N) >= N // 2).astype(np.int32), "object": (np.arange(N) % 2).astype(np.int32),
              "lighting": (np.arange(N) % 3 == 0).astype(np.uint8)}
    grasps = {}
    for src, g in (("tracked", G - 1), ("gt", G)):  # fewer tracked multi-grasps: padded to G
        multi = rng.normal(50, 10, (N, g, 4, 2)).astype(np.float32)
        multi[0, 0, 1] = np.nan
        grasps.update({f"{src}/good": rng.normal(50, 10, (N, 4, 2)).astype(np.float32),
                       f"{src}/bad": rng.normal(50, 10, (N, 4, 2)).astype(np.float32),
                       f"{src}/multi": multi, f"{src}/multi_good": rng.random((N, g)) < 0.5})
    return merged, frames, grasps


def test_dataset_file_round_trip(tmp_path):
    from evgrasp.dataset.format import DatasetFile, read_splits, write_dataset, write_splits
    merged, frames, grasps = _arrays(np.random.default_rng(0))
    path = write_dataset(tmp_path, merged, frames, grasps, episodes=["a-00", "b-00"], objects=["a", "b"],
                         attrs={"seed": 7})
    assert path == tmp_path / "dataset.h5" and not (tmp_path / "dataset.h5.tmp").exists()
    write_splits(tmp_path, {"seed": 7, "image_wise": {"k": 2, "folds": [[0, 2], [1]]}})
    assert read_splits(tmp_path) == {"seed": 7, "image_wise": {"k": 2, "folds": [[0, 2], [1]]}}
    with DatasetFile(tmp_path) as f:
        assert (f.n_frames, f.height, f.width) == (300, 4, 6)
        assert f.episodes == ("a-00", "b-00") and f.objects == ("a", "b") and f.sources == ("tracked", "gt")
        assert f.attrs["format_version"] == ds.FORMAT_VERSION and f.attrs["seed"] == 7
        for k, v in frames.items():
            np.testing.assert_array_equal(f.frame_field(k), v)
        for k, v in grasps.items():
            src, name = k.split("/")
            got = f.grasps(src, name)
            np.testing.assert_array_equal(got[:, :v.shape[1]] if name.startswith("multi") else got, v)
        # the tracked multi-grasps are padded to the gt's 3: NaN corners, not good
        assert np.isnan(f.grasps("tracked", "multi")[:, 2]).all() and not f.grasps("tracked", "multi_good")[:, 2].any()
        idx = [299, 3, 255, 256, 3]
        np.testing.assert_array_equal(f.frames(idx), merged[idx])
        np.testing.assert_array_equal(f.frame(257), merged[257])
        pos = f.positives("gt", [0, 5])
        g = grasps
        for got, j in zip(pos, [0, 5]):
            want = [m for m, ok in zip(g["gt/multi"][j], g["gt/multi_good"][j]) if ok and np.isfinite(m).all()]
            np.testing.assert_allclose(got, np.stack(want + [g["gt/good"][j]]))


def test_frames_from_a_cache_are_copied_compressed_and_give_the_same_file(tmp_path, monkeypatch):
    """Assembly copies a cache's compressed frame chunks as they are: the file is byte for byte the one written
    from the decompressed array (HDF5 compressing each chunk itself), and so is one from a cache of another
    chunking (written before caches had one chunk per frame), which takes the block copy."""
    from evgrasp.dataset.format import CacheFile, DatasetWriter, _FRAME_CHUNKS, write_cache
    merged, frames, grasps = _arrays(np.random.default_rng(3))
    merged[::7] = 0  # chunks of different compressed sizes
    write_cache(tmp_path / "c.h5", {"frames/merged": merged}, {})
    with h5py.File(tmp_path / "old.h5", "w") as f:
        f.create_dataset("frames/merged", data=merged, chunks=(64,) + merged.shape[1:], **_FRAME_CHUNKS)

    def write(name, src):
        kw = dict(n_frames=len(merged), height=merged.shape[1], width=merged.shape[2], max_grasps=3,
                  episodes=["a-00", "b-00"], objects=["a", "b"], attrs={})
        (tmp_path / name).mkdir()
        with DatasetWriter(tmp_path / name, **kw) as w:
            w.put(0, src, frames, grasps)
            return w.close().read_bytes()

    plain = write("plain", merged)
    with CacheFile(tmp_path / "c.h5") as c:
        src = c.dataset("frames/merged")
        assert src.chunks == (1,) + merged.shape[1:]
        with monkeypatch.context() as m:  # not one frame decompressed
            m.setattr(h5py.Dataset, "__getitem__", lambda *a: pytest.fail("the cache's frames were decompressed"))
            raw = write("raw", src)
        assert raw == plain
    with CacheFile(tmp_path / "old.h5") as c:
        assert write("blocks", c.dataset("frames/merged")) == plain
    with h5py.File(tmp_path / "raw" / "dataset.h5") as f, h5py.File(tmp_path / "c.h5") as c:
        np.testing.assert_array_equal(f["frames/merged"][()], merged)
        assert f["frames/merged"].id.read_direct_chunk((8, 0, 0, 0)) == c["frames/merged"].id.read_direct_chunk(
            (8, 0, 0, 0))


def test_positive_corners_hand_worked():
    from evgrasp.dataset.format import positive_corners
    A, B, C, D = (grasp_to_corners(np.array([10.0 * i, 5, 4, 2, 0])) for i in range(1, 5))
    C = C.copy()
    C[2] = np.nan  # a multi-grasp that lost a corner
    multi = np.stack([B, C, D])
    # good multi-grasps first (B; C has a NaN corner; D is bad), then the single good grasp A
    p = positive_corners(A, multi, np.array([True, True, False]))
    assert p.shape == (2, 4, 2) and np.array_equal(p[0], B) and np.array_equal(p[1], A)
    p = positive_corners(np.full((4, 2), np.nan), multi, np.array([False, False, True]))  # no single good grasp
    assert p.shape == (1, 4, 2) and np.array_equal(p[0], D)
    assert positive_corners(np.full((4, 2), np.nan), multi, np.zeros(3, bool)).shape == (0, 4, 2)
    # a label density: the first K good slots, counted whether or not the frame kept their corners
    all_good = np.ones(3, bool)
    p = positive_corners(A, multi, all_good, max_multi=2)  # slots B, C (C lost a corner), then A; D left out
    assert p.shape == (2, 4, 2) and np.array_equal(p[0], B) and np.array_equal(p[1], A)
    p = positive_corners(A, multi, np.array([False, True, True]), max_multi=1)  # C is the first good slot
    assert p.shape == (1, 4, 2) and np.array_equal(p[0], A)
    assert positive_corners(A, multi, all_good, max_multi=0).shape == (1, 4, 2)
    assert positive_corners(A, multi, all_good, max_multi=3).shape == positive_corners(A, multi, all_good).shape
    # the detector's readers use this very definition
    from evgrasp.detect import data
    assert data.positive_corners is positive_corners


def _run_cli(*args):
    import subprocess
    import sys
    from pathlib import Path
    return subprocess.run([sys.executable, "-m", "evgrasp.dataset", *map(str, args)], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[1], timeout=300)


def test_format_version_mismatch_is_a_one_line_error(tmp_path):
    from evgrasp.dataset.format import DatasetFile, write_dataset
    merged, frames, grasps = _arrays(np.random.default_rng(1), N=4)
    write_dataset(tmp_path, merged, frames, grasps, episodes=["a-00", "b-00"], objects=["a", "b"])
    with h5py.File(tmp_path / "dataset.h5", "r+") as f:
        f.attrs["format_version"] = ds.FORMAT_VERSION + 1
    with pytest.raises(ValueError, match=f"format version {ds.FORMAT_VERSION + 1}.*reads version "
                                         f"{ds.FORMAT_VERSION}.*--overwrite"):
        DatasetFile(tmp_path)
    r = _run_cli("figures", tmp_path, "--out", tmp_path / "fig")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "format version" in r.stderr
    assert not (tmp_path / "fig").exists()


def test_a_file_that_is_not_hdf5_is_a_one_line_error(tmp_path):
    (tmp_path / "dataset.h5").write_text("not a dataset")
    r = _run_cli("validate", tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "is not a readable HDF5 dataset" in r.stderr, r.stderr


def test_validate_on_an_empty_folder_is_an_error(tmp_path):
    r = _run_cli("validate", tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "holds no dataset" in r.stderr and not r.stdout


def test_build_refuses_a_truncated_episode(built, tmp_path):
    import shutil
    root, eps, out, truth = built
    eps2 = tmp_path / "episodes"
    shutil.copytree(eps, eps2)
    bad = sorted(eps2.glob("*.h5"))[1]
    with open(bad, "r+b") as f:
        f.truncate(bad.stat().st_size * 2 // 3)
    r = _run_cli("build", eps2, tmp_path / "ds")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert str(bad) in r.stderr and "generate.py verify" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "ds").exists()  # nothing built, not even the caches of the good episodes


def test_build_checks_episodes_against_the_manifest(built, tmp_path):
    import shutil

    from evgrasp.io import file_sha256
    root, eps, out, truth = built
    run = tmp_path / "run"
    shutil.copytree(eps, run / "episodes")
    files = sorted((run / "episodes").glob("*.h5"))
    manifest = {"episodes": {p.stem: {"file": f"episodes/{p.name}", "sha256": file_sha256(p)} for p in files}}
    (run / "manifest.json").write_text(json.dumps(manifest))
    with open(files[2], "r+b") as f:  # one bit flipped in the middle of the event data: still opens
        f.seek(files[2].stat().st_size // 2)
        b = f.read(1)
        f.seek(-1, 1)
        f.write(bytes([b[0] ^ 0x10]))
    r = _run_cli("build", run, tmp_path / "ds")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert str(files[2]) in r.stderr and "SHA-256" in r.stderr and "generate.py verify" in r.stderr
    assert not (tmp_path / "ds").exists()
    assert ds.check_episodes(files[:2]) == {p: manifest["episodes"][p.stem]["sha256"] for p in files[:2]}
    with pytest.raises(ValueError, match="SHA-256"):
        ds.check_episodes(files)


def test_figures_go_to_the_dataset_folder_by_default(built, tmp_path):
    import shutil
    root, eps, out, truth = built
    d = tmp_path / "d"
    shutil.copytree(out, d, ignore=shutil.ignore_patterns("cache"))
    files = ds.write_figures(d, n_objects=1)
    assert {p.parent for p in files} == {d / "figures"} and len(files) == 4


def test_readers_import_neither_sim_nor_the_builder_and_h5py_stays_in_the_format_modules():
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    code = ("import sys, evgrasp.detect.data, evgrasp.detect.train, evgrasp.detect.evaluate, evgrasp.detect.synthetic, "
            "evgrasp.detect.infer, evgrasp.dataset.format; "
            "print([m for m in sys.modules if m.split('.')[0] == 'sim' "
            "or m in ('evgrasp.dataset.builder', 'evgrasp.dataset.chain')])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr
    allowed = {"evgrasp/io.py", "evgrasp/dataset/format.py"}
    users = {str(p.relative_to(root)) for p in (root / "evgrasp").rglob("*.py")
             if "import h5py" in p.read_text() and not str(p.relative_to(root)).startswith("evgrasp/formats/")}
    assert users <= allowed, users - allowed


def test_build_with_two_workers_writes_the_same_bytes(built, tmp_path):
    from evgrasp.io import file_sha256
    root, eps, out, truth = built  # built with one worker
    build(eps, tmp_path / "two", FAST, seed=0, progress=False, workers=2)
    for name in ("dataset.h5", "splits.json"):
        assert file_sha256(tmp_path / "two" / name) == file_sha256(out / name), name
    with pytest.raises(ValueError, match="workers"):
        build(eps, tmp_path / "zero", FAST, seed=0, progress=False, workers=0)


def test_a_tracked_only_dataset_round_trips(tmp_path):
    # a recording's dataset (evgrasp.formats.chain): tracked labels only, no ground truth
    from evgrasp.dataset.format import DatasetFile, write_dataset
    merged, frames, grasps = _arrays(np.random.default_rng(1), N=20)
    tracked = {k: v for k, v in grasps.items() if k.startswith("tracked/")}
    write_dataset(tmp_path, merged, frames, tracked, episodes=["a-00", "b-00"], objects=["a", "b"],
                  sources=("tracked",))
    with h5py.File(tmp_path / "dataset.h5", "r") as h:
        assert list(h["grasps"]) == ["tracked"]
    with DatasetFile(tmp_path) as f:
        assert f.sources == ("tracked",)
        for k, v in tracked.items():
            np.testing.assert_array_equal(f.grasps("tracked", k.split("/")[1]), v)
        assert len(f.positives("tracked")) == 20
        with pytest.raises(ValueError, match="has no 'gt' labels \\(it has tracked\\)") as e:
            f.grasps("gt", "good")
        assert "\n" not in str(e.value)
    for bad in ((), ("tracked", "truth")):
        with pytest.raises(ValueError, match="subset of"):
            write_dataset(tmp_path / "x", merged, frames, tracked, episodes=["a"], objects=["a"], sources=bad)


def test_channels_attribute_only_off_the_default(tmp_path):
    from evgrasp.dataset.format import DatasetFile, write_dataset
    from evgrasp.encode import MERGED
    merged, frames, grasps = _arrays(np.random.default_rng(2), N=10)
    write_dataset(tmp_path / "default", merged, frames, grasps, episodes=["a", "b"], objects=["a", "b"])
    write_dataset(tmp_path / "two", merged[..., :2], frames, grasps, episodes=["a", "b"], objects=["a", "b"],
                  channels=("sae", "lif"))
    with DatasetFile(tmp_path / "default") as f:
        assert "channels" not in f.attrs and f.channels == MERGED
    with DatasetFile(tmp_path / "two") as f:
        assert f.channels == ("sae", "lif") and f.frame(0).shape == (4, 6, 2)
    from evgrasp.detect.data import read_info
    assert read_info(tmp_path / "two").channels == ("sae", "lif")
    with pytest.raises(ValueError, match="3 channels but 2 channel names"):
        write_dataset(tmp_path / "x", merged, frames, grasps, episodes=["a", "b"], objects=["a", "b"],
                      channels=("sae", "lif"))


def test_params_json_omits_channels_at_their_default():
    # the JSON is stored in every dataset and matched against the build caches: the default must not change it
    from evgrasp.encode import MERGED
    d = json.loads(DatasetParams().to_json())
    assert set(d) == {f.name for f in dataclasses.fields(DatasetParams)} - {"channels"}
    assert DatasetParams(channels=list(MERGED)).to_json() == DatasetParams().to_json()
    other = DatasetParams(channels=("sae", "frequency"))
    assert json.loads(other.to_json())["channels"] == ["sae", "frequency"]
    assert {k: v for k, v in json.loads(other.to_json()).items() if k != "channels"} == d
    with pytest.raises(ValueError, match="registered encodings"):
        DatasetParams(channels=("frequency", "nonesuch"))


def test_track_method_is_any_of_the_trackers():
    from evgrasp.tracking.filters import METHODS
    for m in METHODS:
        assert DatasetParams(track_method=m).track_method == m
    with pytest.raises(ValueError) as e:
        DatasetParams(track_method="kalman")
    msg = str(e.value)
    assert "\n" not in msg and "'kalman'" in msg and all(m in msg for m in METHODS)


def test_build_with_other_channels(built, tmp_path):
    # frames of two channels, in the asked order: the default build's channels, picked and reordered
    from evgrasp.dataset.format import DatasetFile
    root, eps, out, truth = built
    one = tmp_path / "episodes"
    one.mkdir()
    (one / "box_a-00.h5").write_bytes((eps / "box_a-00.h5").read_bytes())
    build(one, tmp_path / "ds", dataclasses.replace(FAST, channels=("sae", "frequency")), seed=0, progress=False)
    with DatasetFile(tmp_path / "ds") as f, DatasetFile(out) as ref:
        assert f.channels == ("sae", "frequency") and ref.channels == ("frequency", "sae", "lif")
        mine = np.flatnonzero(ref.frame_field("episode") == ref.episodes.index("box_a-00"))
        assert f.n_frames == len(mine) > 0
        np.testing.assert_array_equal(f.frames(np.arange(f.n_frames)), ref.frames(mine)[..., [1, 0]])
        np.testing.assert_array_equal(f.grasps("tracked", "good"), ref.grasps("tracked", "good", mine))
        assert "channels" in json.loads(f.attrs["params"])


def _phase_gap_us(s0, s1, u0, u1, period):
    """Brute-force phase gap between windows [s0, s1] and [u0, u1] of one periodic motion: the smallest distance
    between [s0, s1] and any copy [u0 + m·T, u1 + m·T] shifted by whole periods."""
    m = np.arange(-200, 201)[:, None]
    a0, a1 = u0[None, :] + m * period, u1[None, :] + m * period
    d = np.maximum(0, np.maximum(a0 - s1, s0 - a1))
    return d.min(axis=0)


def test_blocked_split_leaves_no_test_frame_near_a_training_frame_in_phase(built):
    from evgrasp.dataset.splits import GUARD_US
    from evgrasp.detect.data import split_indices
    root, eps, out, truth = built
    sp = json.loads((out / "splits.json").read_text())
    bl = sp["image_wise_blocked"]
    assert bl["k"] == 3 and bl["guard_us"] == GUARD_US
    with h5py.File(out / "dataset.h5", "r") as f:
        t0, t1, ep = f["frames/t0_us"][()], f["frames/t1_us"][()], f["frames/episode"][()]
    seen = np.zeros(len(t0), int)
    for fold in range(3):
        train, test = split_indices(out, "image_wise_blocked", fold)
        assert len(test) >= 3 * 6 and len(train) > len(test)  # every period of every episode holds test frames
        assert not set(train) & set(test) and not set(train) & set(bl["guard"][fold])
        seen[test] += 1
        for e in np.unique(ep):
            te, tr = test[ep[test] == e], train[ep[train] == e]
            for j in te:
                assert _phase_gap_us(t0[j], t1[j], t0[tr], t1[tr], T_US).min() >= GUARD_US
        # a frame outside the test fold and its guard is in training: nothing else is dropped
        assert len(train) + len(test) + len(bl["guard"][fold]) == len(t0)
    assert seen.max() == 1  # test folds disjoint
    # the paper's splits are unchanged by the new ones: the same folds as make_splits of the objects alone
    with h5py.File(out / "dataset.h5", "r") as f:
        objects = f["frames/object"][()]
        names = [o.decode() if isinstance(o, bytes) else o for o in f["objects"][()]]
    plain = make_splits(objects, k=3, seed=0, object_names=names)
    assert sp["image_wise"] == plain["image_wise"] and sp["object_wise"] == plain["object_wise"]


def test_blocked_split_hand_worked():
    # T = 100 ms, 10 ms windows tiling two periods, k = 2: blocks of 50 ms turned by the seeded offset.
    t0 = np.arange(0, 200_000, 10_000)
    sp = make_splits(np.zeros(20), k=2, seed=0, t0_us=t0, t1_us=t0 + 10_000, period_us=100_000,
                     guard_us=10_000)["image_wise_blocked"]
    lo = sp["block_phase"][0][0] * 100_000
    for fold in range(2):
        b0 = lo + 50_000 * fold
        inside = [int(j) for j in range(20) if (t0[j] - b0) % 100_000 + 10_000 <= 50_000]
        assert sp["folds"][fold] == inside
        # guard: not inside, and within 10 ms of the block (straddling it, or ending/starting less than 10 ms away)
        gap = _phase_gap_us(np.array([b0]), np.array([b0 + 50_000]), t0, t0 + 10_000, 100_000)
        assert sp["guard"][fold] == [int(j) for j in range(20) if j not in inside and gap[j] < 10_000]
    with pytest.raises(ValueError, match="motion period"):
        make_splits(np.zeros(3), t0_us=np.zeros(3), t1_us=np.ones(3), period_us=0)


def test_family_wise_split_holds_out_whole_families():
    from evgrasp.dataset.splits import object_family
    assert object_family("box_03") == "box" and object_family("cylinder_00", ("cylinder",)) == "cylinder"
    assert object_family("my_mug") == "my_mug" and object_family("mug_01", ("box",)) == "mug_01"
    # family names with an underscore, as the library has them
    assert object_family("glue_gun_03") == "glue_gun" and object_family("l_shape_00") == "l_shape"
    from sim.envs.objects import FAMILIES, OBJECT_NAMES
    assert {object_family(n) for n in OBJECT_NAMES} == set(FAMILIES)
    names = np.array([f"{fam}_{i:02d}" for fam in ("box", "cylinder", "cup", "bowl") for i in range(3)] * 4)
    fams = [object_family(n, ("box", "cylinder", "cup", "bowl")) for n in names]
    sp = make_splits(names, k=3, seed=1, families=fams)["family_wise"]
    assert sp["k"] == 3 and sorted(sum(sp["families"], [])) == ["bowl", "box", "cup", "cylinder"]
    allidx = sorted(sum(sp["folds"], []))
    assert allidx == list(range(len(names)))
    for fold, fam in zip(sp["folds"], sp["families"]):
        assert {fams[j] for j in fold} == set(fam)
        assert not {fams[j] for j in set(range(len(names))) - set(fold)} & set(fam)


def test_split_all_is_every_frame(built):
    from evgrasp.detect.data import split_indices
    root, eps, out, truth = built
    train, test = split_indices(out, "all")
    with h5py.File(out / "dataset.h5", "r") as f:
        n = f["frames/t0_us"].shape[0]
    assert len(train) == 0 and test.tolist() == list(range(n))
    sp = json.loads((out / "splits.json").read_text())
    # names outside the twin's families are their own family
    assert sorted(sum(sp["family_wise"]["families"], [])) == ["box_a", "cyl_c", "mug_b"]
    with pytest.raises(ValueError, match="one fold"):
        split_indices(out, "all", 1)
