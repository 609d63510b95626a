"""Physical check of detections: is the top-1 a good grasp by the twin's own criterion?

    python -m evgrasp.studies.antipodal RUN DATASET_DIR EPISODES_DIR [--every 20] [--json OUT.json]

The rectangle metric (Section VI-B) counts a prediction correct only near one of the labelled grasps, which are
a sample of the object's good grasps.  The twin can judge any rectangle: map it from pixels to the table plane
through the frame's homography (fitted to the ground-truth grasp corners, pixels <-> ``/scene/grasps_world``),
into the object frame through ``/gt/object_pose``, and close the plates on the mesh
(``sim.envs.grasps.is_antipodal``, the test that labels the good candidates, at any contact height).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from evgrasp import metrics
from evgrasp.cli import check_not_replacing, run_cli
from evgrasp.dataset.format import DatasetFile
from evgrasp.detect.data import read_frames, read_info, read_positives, split_indices
from evgrasp.detect.infer import GraspDetector, load_checkpoint, trained_bf16
from evgrasp.io import EpisodeFile, write_json_atomic
from sim.envs.grasps import is_antipodal
from sim.envs.objects import get_object

__all__ = ["table_homography", "pixels_to_object", "episode_object", "antipodal_accuracy"]


def table_homography(px_corners, table_xy) -> np.ndarray:
    """3x3 homography table xy (m) -> pixels from matching grasp corners (G, 4, 2) each; NaN rows skipped."""
    px = np.asarray(px_corners, np.float64).reshape(-1, 2)
    xy = np.asarray(table_xy, np.float64).reshape(-1, 2)
    ok = np.isfinite(px).all(1) & np.isfinite(xy).all(1)
    if ok.sum() < 4:
        raise ValueError(f"need at least 4 corner pairs to fit the table homography, got {int(ok.sum())}")
    h, _ = cv2.findHomography(xy[ok], px[ok])
    return h


def pixels_to_object(corners_px, h_table_to_px, object_pose) -> np.ndarray:
    """(..., 2) pixels -> object-frame table xy (m); object_pose = MuJoCo free joint (x, y, z, qw, qx, qy, qz)."""
    p = np.asarray(corners_px, np.float64)
    xy = cv2.perspectiveTransform(p.reshape(1, -1, 2), np.linalg.inv(h_table_to_px)).reshape(p.shape)
    x, y, _, qw, qx, qy, qz = np.asarray(object_pose, np.float64)
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    c, s = np.cos(yaw), np.sin(yaw)
    return (xy - [x, y]) @ np.array([[c, -s], [s, c]])  # R(yaw)^T applied to row vectors


def episode_object(f: EpisodeFile) -> tuple:
    """(name, library seed, user-mesh folder) of an open episode file's object, what ``get_object`` takes: the
    episode's own object, not the library's default-seed one."""
    name = f.attrs["object"]
    rig = f.config.get("rig", {})
    return name.decode() if isinstance(name, bytes) else str(name), int(rig.get("object_seed", 0)), rig.get("mesh_dir")


def antipodal_accuracy(run, dataset_dir, episodes_dir, split=None, fold=None, every: int = 20, log=print) -> dict:
    """Share of test-fold top-1s that are antipodal grasps, with the rectangle metric (gt, 25 %, 30 deg) on the
    same frames, per object; every ``every``-th test frame of each object."""
    if every < 1:
        raise ValueError(f"every must be at least 1 (every N-th test frame), got {every}")
    episodes_dir = Path(episodes_dir)
    if (episodes_dir / "episodes").is_dir():  # a generate.py output folder
        episodes_dir = episodes_dir / "episodes"
    net, ck = load_checkpoint(run)
    split = split or ck.get("split", "image_wise")
    fold = ck.get("fold", 0) if fold is None else fold
    det = GraspDetector(net, bf16=trained_bf16(ck))
    info = read_info(dataset_dir)
    _, test = split_indices(dataset_dir, split, fold)
    with DatasetFile(dataset_dir) as f:
        episodes = f.episodes
    cache = {}

    def scene(episode):
        """(grasp corners (G, 4, 2) world xy, object pose at the start, ObjectSpec) of an episode."""
        if episode not in cache:
            with EpisodeFile(episodes_dir / f"{episode}.h5") as f:
                cache[episode] = (f.scene("grasps_world")[..., :2], f.gt("object_pose")[0],
                                  get_object(*episode_object(f)))
        return cache[episode]

    per_object = {}
    for o in np.unique(info.object_id[test]):
        idx = np.sort(test[info.object_id[test] == o][::every])
        with DatasetFile(dataset_dir) as f:
            multi = f.grasps("gt", "multi", idx)
        gts = read_positives(dataset_dir, idx, "gt")
        frames = read_frames(dataset_dir, idx)
        good, rect = 0, 0
        for k, (i, frame) in enumerate(zip(idx, frames)):
            world, pose, obj = scene(episodes[info.episode_id[i]])
            g = len(world)
            top = det.predict(frame).corners[0]
            xy = pixels_to_object(top, table_homography(multi[k, :g], world), pose)
            good += is_antipodal(obj, xy)
            rect += metrics.is_correct(top, gts[k])
        per_object[info.objects[o]] = {"frames": int(len(idx)), "antipodal": good / len(idx),
                                      "rectangle": rect / len(idx)}
        log(f"{info.objects[o]:24s} {len(idx):4d} frames  antipodal {100 * good / len(idx):5.1f} %  "
            f"rectangle {100 * rect / len(idx):5.1f} %")
    n = sum(r["frames"] for r in per_object.values())
    total = {k: sum(r[k] * r["frames"] for r in per_object.values()) / n for k in ("antipodal", "rectangle")}
    log(f"all: {n} frames  antipodal {100 * total['antipodal']:.1f} %  rectangle {100 * total['rectangle']:.1f} %")
    return {"run": str(run), "split": split, "fold": fold, "every": every, "frames": n, **total,
            "per_object": per_object}


def main(argv=None):
    ap = argparse.ArgumentParser(description="Top-1 detections judged by the twin's grasp criterion.")
    ap.add_argument("run", help="run folder or checkpoint")
    ap.add_argument("dataset", help="assembled dataset folder")
    ap.add_argument("episodes", help="the episodes folder the dataset was built from")
    ap.add_argument("--split")
    ap.add_argument("--fold", type=int)
    ap.add_argument("--every", type=int, default=20, help="use every N-th test frame of each object")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--overwrite", action="store_true", help="replace an earlier run's --json")
    a = ap.parse_args(argv)
    check_not_replacing(a.json, a.overwrite)
    res = antipodal_accuracy(a.run, a.dataset, a.episodes, a.split, a.fold, a.every)
    if a.json:
        write_json_atomic(a.json, res, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
