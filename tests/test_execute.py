"""Grasps executed in MuJoCo physics (sim.envs.gripper), the pixel -> table -> object mapping
(evgrasp.detect.execute), and RUN DATASET EPISODES end to end through detect.execute and studies.antipodal."""
import dataclasses
import json

import numpy as np
import pytest
import trimesh

from evgrasp import metrics
from evgrasp.camera import DAVIS240, project
from evgrasp.detect.execute import main, plane_homography, read_episode
from evgrasp.io import EpisodeWriter
from evgrasp.studies.antipodal import pixels_to_object, table_homography
from sim.envs.gripper import GripperPhysics, GripperScene, convex_pieces, grasp_line, grip_height
from sim.envs.grasps import GraspParams
from sim.envs.objects import get_object
from sim.envs.objspec import finalize

BOX_M = (0.10, 0.05, 0.06)  # x 100 mm (wider than the 85 mm stroke), y 50 mm, z 60 mm


def rect(centre, theta, width, length=0.02):
    """(4, 2) rectangle in LED order: plate 1 at -width/2, plate 2 at +width/2 along (cos, sin) theta."""
    d = np.array([np.cos(theta), np.sin(theta)])
    e = np.array([-d[1], d[0]])
    c = np.asarray(centre, float)
    h = length / 2
    return np.array([c - width / 2 * d - h * e, c - width / 2 * d + h * e, c + width / 2 * d - h * e,
                     c + width / 2 * d + h * e])


@pytest.fixture(scope="module")
def box_scene():
    box = finalize("test_box", "box", trimesh.creation.box(extents=BOX_M), 500.0, (0.4, 0.2, 0.2, 1.0))
    return GripperScene(box)


def test_box_across_its_short_side_is_lifted(box_scene):
    # across y (50 mm) through the centre: the pads close on the two faces 50 mm apart and the box comes up
    o = box_scene.execute(rect((0.0, 0.0), np.pi / 2, BOX_M[1] + 0.016))
    ph = box_scene.physics
    assert o.success and o.failure == ""
    assert o.touching == (True, True)
    assert abs(o.rise_m - ph.lift_m) < 0.01
    assert abs(o.gap_m - BOX_M[1]) < 0.002
    # the fingertips at the closing line's height (half the box) less the finger depth
    assert o.tip_z_m == pytest.approx(BOX_M[2] / 2 - GraspParams().finger_depth_m, abs=1e-3)


def test_box_too_wide_or_beside_it_fails(box_scene):
    wide = box_scene.execute(rect((0.0, 0.0), 0.0, BOX_M[0] + 0.016))   # across the 100 mm side
    assert not wide.success and wide.failure == "landed"               # the open fingers land on the top
    assert wide.landed_m == pytest.approx(BOX_M[2] - wide.tip_z_m, abs=0.003)
    beside = box_scene.execute(rect((0.0, 0.12), 0.0, 0.05))           # 12 cm off the centre
    assert not beside.success and beside.failure == "missed"
    assert beside.rise_m < 0.005 and beside.gap_m < 0.002              # closed on nothing, box left on the table


def test_execution_is_deterministic(box_scene):
    r = rect((0.01, 0.0), np.pi / 2 + 0.2, 0.07)
    assert box_scene.execute(r) == box_scene.execute(r)


def test_grip_height_and_grasp_line():
    ph, pa = GripperPhysics(), GraspParams()
    assert grip_height(0.04, ph, pa) == pytest.approx(0.02 - pa.finger_depth_m)
    assert grip_height(0.0, ph, pa) == pa.min_height_m
    assert grip_height(0.2, ph, pa) == pytest.approx(0.2 + ph.clearance_m - ph.finger_length_m)  # palm clears top
    c, th, w, ln = grasp_line(rect((0.01, -0.02), 0.3, 0.05, 0.02))
    assert np.allclose(c, [0.01, -0.02]) and th == pytest.approx(0.3) and w == pytest.approx(0.05)
    assert ln == pytest.approx(0.02)


def test_convex_pieces_cover_an_l_shape():
    # an L of two 60 x 20 x 20 mm arms: two convex pieces whose volumes add up to the L's
    a = trimesh.creation.box(extents=(0.06, 0.02, 0.02))
    a.apply_translation((0.03, 0.01, 0.01))
    b = trimesh.creation.box(extents=(0.02, 0.06, 0.02))
    b.apply_translation((0.01, 0.03, 0.01))
    ell = trimesh.boolean.union([a, b], engine="manifold")
    pieces = convex_pieces(ell)
    vol = sum(trimesh.Trimesh(v, f).convex_hull.volume for v, f in pieces)
    assert len(pieces) == 2
    assert vol == pytest.approx(ell.volume, rel=1e-6)
    assert ell.convex_hull.volume > 1.3 * ell.volume  # one hull would fill the corner
    assert len(convex_pieces(trimesh.creation.box(extents=BOX_M))) == 1


def test_pixels_map_back_to_the_object_frame():
    # a camera 0.4 m above the table, tilted 20 deg about x, looking down (OpenCV axes: z forward)
    tilt = np.radians(20.0)
    R_down = np.diag([1.0, -1.0, -1.0])  # camera z along world -z
    Rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    P = np.eye(4)
    P[:3, :3] = Rx @ R_down
    P[:3, 3] = (0.02, -0.12, 0.40)
    K = DAVIS240.K
    pos, yaw = np.array([0.03, -0.01, 0.0]), 0.7
    pose = np.r_[pos, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    obj_xy = rect((0.01, 0.005), 0.4, 0.06)
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.c_[obj_xy @ np.array([[c, -s], [s, c]]).T + pos[:2], np.zeros(4)]
    px, depth = project(world, P, K)
    assert (depth > 0).all()
    H = plane_homography(P, K)
    assert np.allclose(pixels_to_object(px, H, pose), obj_xy, atol=1e-9)
    # the same as the homography fitted to projected table points (antipodal's way)
    grid = np.c_[np.random.default_rng(0).uniform(-0.1, 0.1, (12, 2)), np.zeros(12)]
    Hfit = table_homography(project(grid, P, K)[0], grid[:, :2])
    assert np.allclose(H / H[2, 2], Hfit / Hfit[2, 2], rtol=1e-4, atol=1e-3)  # the fit: float32 inside OpenCV


def _write_episode(path, obj_name, labels_xy, good, reason, pos=(0.0, 0.0, 0.0), yaw=0.0, cam_pose=np.eye(4),
                   duration_us=2000):
    """A minimal episode file holding what the executor reads: the object, its pose, the grasp labels, a fixed
    camera pose at 1 kHz; returns the labels in world xy (G, 4, 2)."""
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.concatenate([np.asarray(labels_xy) @ np.array([[c, -s], [s, c]]).T + np.asarray(pos)[:2],
                            np.zeros((len(labels_xy), 4, 1))], axis=-1)
    pose = np.r_[pos, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    t = np.arange(0, duration_us, 1000)
    path.parent.mkdir(parents=True, exist_ok=True)
    with EpisodeWriter(path, width=240, height=180, K=DAVIS240.K,
                       attrs={"object": obj_name, "config": {"rig": {"object_seed": 0, "mesh_dir": None}}}) as w:
        w.set_group("gt", {"t_us": t, "object_pose": np.stack([pose] * len(t)),
                           "cam_pose": np.stack([cam_pose] * len(t))})
        w.set_group("scene", {"grasps_world": world, "grasps_good": np.asarray(good),
                              "grasps_reason": np.asarray(reason)})
        w.close(duration_us)
    return world[..., :2]


def test_read_episode_returns_object_frame_labels(tmp_path):
    labels = np.stack([rect((0.0, 0.0), 0.2, 0.05), rect((0.02, 0.01), 1.0, 0.04)])
    _write_episode(tmp_path / "e.h5", "box_00", labels, [True, False], ["antipodal", "too_wide"],
                   pos=(0.05, -0.02, 0.0), yaw=0.9)
    e = read_episode(tmp_path / "e.h5")
    assert e.object_name == "box_00" and e.reason == ("antipodal", "too_wide")
    assert np.allclose(e.labels_xy, labels, atol=1e-12)


def test_calibration_cli_on_a_tiny_case(tmp_path, capsys):
    box = get_object("box_00")
    ex, ey = box.extents_m[:2]
    short, long_ = (np.pi / 2, 0.0) if ey < ex else (0.0, np.pi / 2)
    labels = np.stack([rect((0.0, 0.0), short, min(ex, ey) + 0.016), rect((0.01, 0.0), short, min(ex, ey) + 0.016),
                       rect((0.0, 0.0), long_, max(ex, ey) + 0.016), rect((0.0, 0.15), 0.0, 0.05)])
    d = tmp_path / "episodes"
    _write_episode(d / "box_00-00.h5", "box_00", labels, [True, True, False, False],
                   ["antipodal", "antipodal", "too_wide", "off_object"])
    out = tmp_path / "calib.json"
    assert main(["--labels", str(d), "--json", str(out), "--figure", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").stat().st_size > 0
    res = json.loads(out.read_text())
    assert res["rates"]["good"]["success"] == 2 and res["rates"]["bad"]["success"] == 0
    assert res["rates"]["good"]["ci95"] == pytest.approx(list(metrics.binomial_ci(2, 2)))
    assert res["rates"]["bad: off_object"]["n"] == 1 and res["rates"]["bad: too_wide"]["n"] == 1
    assert "| good | 2 | 2 |" in capsys.readouterr().out


def test_cli_refuses_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="RUN DATASET_DIR EPISODES_DIR"):
        main([str(tmp_path)])
    with pytest.raises(ValueError, match="no episode files"):
        main(["--labels", str(tmp_path)])


def test_physics_parameters_are_checked():
    with pytest.raises(ValueError, match="grip_force_n"):
        GripperPhysics(grip_force_n=0.0)
    with pytest.raises(ValueError, match="contact_timeconst_s"):
        GripperPhysics(contact_timeconst_s=0.001)


def test_cli_answers_a_user_error_in_one_line(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "-m", "evgrasp.detect.execute", "--labels", str(tmp_path / "none")], cwd=root,
                       capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(root)})
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: no episode files")


@pytest.mark.slow
def test_two_workers_give_the_same_outcomes(tmp_path):
    from evgrasp.detect.execute import execute_rectangles
    labels = np.stack([rect((0.0, 0.0), np.pi / 2, 0.07), rect((0.0, 0.0), 0.0, 0.12), rect((0.0, 0.2), 0.0, 0.05)])
    for name in ("box_00", "cylinder_00"):
        _write_episode(tmp_path / f"{name}-00.h5", name, labels, [True, False, False],
                       ["antipodal", "too_wide", "off_object"])
    jobs = [(read_episode(tmp_path / f"{n}-00.h5"), labels) for n in ("box_00", "cylinder_00")]
    strip = lambda runs: [[{k: v for k, v in o.items() if k != "cpu_s"} for o in r] for r in runs]  # noqa: E731
    assert strip(execute_rectangles(jobs, workers=2)) == strip(execute_rectangles(jobs, workers=1))


def test_outcomes_by_object_and_the_weakest_objects():
    from evgrasp.detect.execute import by_object, detections_markdown, weakest_objects
    ok, land, miss = {"success": True}, {"success": False, "failure": "landed"}, {"success": False, "failure": "missed"}
    per = by_object([ok, land, ok, miss, land, ok], ["b", "a", "b", "a", "a", "c"])
    assert list(per) == ["a", "b", "c"]
    assert (per["a"]["n"], per["a"]["success"], per["a"]["failures"]) == (3, 0, {"landed": 2, "missed": 1})
    assert (per["b"]["n"], per["b"]["success"], per["b"]["rate"]) == (2, 2, 1.0) and per["b"]["failures"] == {}
    assert per["c"]["ci95"] == list(metrics.binomial_ci(1, 1))
    bare = by_object([{"success": False}, {"success": True}], ["a", "a"])  # verdicts without a failure kind
    assert (bare["a"]["success"], bare["a"]["failures"]) == (1, {})
    with pytest.raises(ValueError, match="one name per outcome"):
        by_object([ok], ["a", "b"])
    run = {"executed": {"detector": {"by_object": per}}}
    assert weakest_objects(run, 2) == "a 0/3 (landed 2, missed 1), b 2/2"  # ties broken by name
    r = metrics.binomial_ci(2, 6)
    row = {"n": 6, "success": 2, "rate": 2 / 6, "ci95": list(r)}
    res = {"runs": [{"split_name": "family-wise", "checkpoint": "/x/fold_2/last.pt", "n_frames": 6,
                     "executed": {"detector": row | {"by_object": per}}, "rectangle": row, "antipodal": row,
                     "labelled_good": row, "ratio_to_labelled": 1.0}]}
    assert detections_markdown(res).splitlines()[-1] == \
        "- family-wise, fold_2: lifted least often: a 0/3 (landed 2, missed 1), b 2/2, c 1/1"
    res["runs"][0]["rectangle_vs_executed"] = {"both": 1, "first_only": 3, "second_only": 1, "neither": 1}
    assert detections_markdown(res).splitlines()[-1].endswith(
        "; the rectangle metric accepts 3 top-1s the gripper fails and rejects 1 it lifts")


def test_agreement_of_two_verdicts():
    from evgrasp.detect.execute import agreement
    assert agreement([True, True, False, False, True], [True, False, True, False, True]) == \
        {"both": 2, "first_only": 1, "second_only": 1, "neither": 1}
    with pytest.raises(ValueError, match="one verdict per frame"):
        agreement([True], [True, False])


# --- end to end: RUN DATASET EPISODES through detect.execute and studies.antipodal ------------------------------

P_CAM = np.eye(4)  # a camera 0.4 m above the table, looking straight down (OpenCV axes: z forward)
P_CAM[:3, :3] = np.diag([1.0, -1.0, -1.0])
P_CAM[:3, 3] = (0.0, 0.0, 0.40)


@pytest.fixture(scope="module")
def detection_case(tmp_path_factory):
    """Two objects, one episode each (the object moved and turned on the table), 4 frames each; each frame's top-1
    is made up (a monkeypatched detector, ``fake_top1``). The labels: two short-side grasps (good), the long side
    (too wide) and a grasp off the object."""
    import torch

    from evgrasp.dataset.format import write_dataset, write_splits
    from evgrasp.dataset.splits import make_splits
    from evgrasp.detect.model import CPU, build_detector

    root = tmp_path_factory.mktemp("e2e")
    objects = ("box_00", "box_01")
    frames, meta, multi, names = [], {k: [] for k in ("t0_us", "t1_us", "episode", "object", "lighting")}, [], []
    for o, name in enumerate(objects):
        ex, ey = get_object(name).extents_m[:2]
        short, long_ = (np.pi / 2, 0.0) if ey < ex else (0.0, np.pi / 2)
        labels = np.stack([rect((0.0, 0.0), short, min(ex, ey) + 0.016), rect((0.01, 0.0), short, min(ex, ey) + 0.016),
                           rect((0.0, 0.0), long_, max(ex, ey) + 0.016), rect((0.0, 0.15), 0.0, 0.05)])
        world = _write_episode(root / "episodes" / f"{name}-00.h5", name, labels, [True, True, False, False],
                               ["antipodal", "antipodal", "too_wide", "off_object"], pos=(0.03 * o, -0.01, 0.0),
                               yaw=0.5 + o, cam_pose=P_CAM, duration_us=100_000)
        px = project(np.c_[world.reshape(-1, 2), np.zeros(16)], P_CAM, DAVIS240.K)[0].reshape(4, 4, 2)
        for k in range(4):
            f = np.zeros((180, 240, 3), np.uint8)
            f[0, 0, 0] = 10 * o + k  # which frame it is, for fake_top1
            frames.append(f)
            multi.append(px)
            names.append(name)
            for key, v in (("t0_us", 20_000 * k), ("t1_us", 20_000 * (k + 1)), ("episode", o), ("object", o),
                           ("lighting", k % 2)):
                meta[key].append(v)
    multi = np.stack(multi).astype(np.float32)
    grasps = {}
    for s in ("gt", "tracked"):
        grasps.update({f"{s}/good": multi[:, 0], f"{s}/bad": multi[:, 2], f"{s}/multi": multi,
                       f"{s}/multi_good": np.tile([True, True, False, False], (len(multi), 1))})
    ds = root / "dataset"
    write_dataset(ds, np.stack(frames), {k: np.asarray(v) for k, v in meta.items()}, grasps,
                  episodes=[f"{n}-00" for n in objects], objects=list(objects))
    splits = make_splits(np.asarray(names), k=2, seed=0)
    write_splits(ds, splits)
    fold = next(i for i, f in enumerate(splits["object_wise"]["folds"]) if 0 in f)  # the fold testing box_00
    cfg = dataclasses.replace(CPU, input_hw=(64, 96), width_mult=0.125)
    (root / "run").mkdir()
    torch.save({"model": build_detector(cfg).state_dict(), "config": cfg.to_dict(), "split": "object_wise",
                "fold": fold, "train": {}}, root / "run" / "last.pt")
    # the made-up top-1 of box_00's four frames: good label 0, good label 1, the too-wide long side, off the object
    return root, fold, {k: multi[k, k] for k in range(4)}


@pytest.fixture
def fake_top1(monkeypatch, detection_case):
    from evgrasp.detect.infer import Detections, GraspDetector

    top = detection_case[2]

    def predict_batch(self, frames):
        out = []
        for f in frames:
            c = np.asarray(top[int(f[0, 0, 0]) % 10], np.float64)[None]
            out.append(Detections(np.zeros((1, 5)), c, np.ones(1), np.ones(1, np.int64)))
        return out

    monkeypatch.setattr(GraspDetector, "predict_batch", predict_batch)


def test_execute_detections_end_to_end(detection_case, fake_top1, tmp_path):
    root, fold, _ = detection_case
    out = tmp_path / "ex.json"
    assert main([str(root / "run"), str(root / "dataset"), str(root / "episodes"), "--every", "1", "--fold",
                 str(fold), "--json", str(out)]) == 0
    r = json.loads(out.read_text())["runs"][0]
    assert r["n_frames"] == 4 and r["split"] == "object_wise"
    det = r["executed"]["detector"]
    # the two good labels are lifted, the too-wide and the off-object rectangles are not
    assert det["n"] == 4 and det["success"] == 2 and det["by_object"]["box_00"]["n"] == 4
    assert r["rectangle"]["success"] == 2 and r["antipodal"]["success"] == 2
    assert r["labelled_good"]["n"] == 2 and r["labelled_good"]["success"] == 2  # box_00's two good labels
    assert r["ratio_to_labelled"] == pytest.approx(0.5)
    assert {"mean_centre", "train_mean", "nearest_neighbour"} <= set(r["executed"])
    assert all(v["n"] == 4 for v in r["executed"].values())


def test_antipodal_study_end_to_end(detection_case, fake_top1, tmp_path):
    from evgrasp.studies.antipodal import main as antipodal_main

    root, fold, _ = detection_case
    out = tmp_path / "a.json"
    assert antipodal_main([str(root / "run"), str(root / "dataset"), str(root / "episodes"), "--every", "1",
                           "--fold", str(fold), "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["frames"] == 4 and r["per_object"]["box_00"]["frames"] == 4
    assert r["antipodal"] == pytest.approx(0.5) and r["rectangle"] == pytest.approx(0.5)
