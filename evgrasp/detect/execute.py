"""Grasps executed in the twin: does the gripper pick the object up?

    python -m evgrasp.detect.execute RUN DATASET_DIR EPISODES_DIR [--split S] [--fold F] [--every 20]
        [--shake] [--workers W] [--json OUT.json]
    python -m evgrasp.detect.execute --labels EPISODES_DIR [--shake] [--workers W] [--json OUT.json] [--figure OUT.png]

A detected rectangle (pixels) is mapped to the table plane through the frame's camera pose
(``/gt/cam_pose`` at the window's centre, K; :func:`plane_homography`), into the object frame through
``/gt/object_pose`` (:func:`evgrasp.studies.antipodal.pixels_to_object`), and executed with the parallel
gripper of :mod:`sim.envs.gripper` (approach from above, close with the grip force, lift, hold, optionally
shake).  ``--labels`` calibrates the executor: every labelled grasp of each episode (``/scene/grasps_world``,
good and bad by reason), success rates with 95 % Wilson intervals.  With RUN, the top-1 of every ``every``-th
test frame of each object is executed, beside the rectangle metric and the antipodal check on the same frames,
the baselines of :mod:`evgrasp.detect.baselines` executed the same way, and the labelled good grasps of the
same episodes (the ratio the detector is measured by).  Parameters and sources: docs/execute.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from evgrasp import metrics
from evgrasp.cli import check_not_replacing, run_cli
from evgrasp.distributed import run_tasks
from evgrasp.io import EpisodeFile, write_json_atomic
from evgrasp.timebase import nearest_index
from evgrasp.studies.antipodal import episode_object, pixels_to_object
from sim.envs.grasps import BAD_REASONS, is_antipodal
from sim.envs.gripper import GripperPhysics, GripperScene
from sim.envs.objects import get_object

__all__ = ["plane_homography", "EpisodeGrasps", "read_episode", "execute_rectangles", "rate", "calibrate",
           "execute_detections", "calibration_markdown", "calibration_figure", "detections_markdown", "by_object",
           "agreement", "weakest_objects"]


def plane_homography(world_from_cam, K, z_m: float = 0.0) -> np.ndarray:
    """3x3 homography table xy (m, the plane z = ``z_m``) -> pixels for one camera pose (4, 4), OpenCV axes:
    the pinhole of evgrasp.camera.project restricted to the plane, H = K [r1' r2' (z r3' - R't)]."""
    P = np.asarray(world_from_cam, np.float64)
    Rt = P[:3, :3].T
    t = -Rt @ P[:3, 3]
    return np.asarray(K, np.float64) @ np.column_stack([Rt[:, 0], Rt[:, 1], z_m * Rt[:, 2] + t])


@dataclasses.dataclass(frozen=True, eq=False)
class EpisodeGrasps:
    """What executing grasps needs from one episode file: the object (name, library seed, user-mesh folder), its
    pose at the first instant (7,), the labelled rectangles in the object frame (G, 4, 2) m, good (G,), reasons,
    and the camera track."""
    episode: str
    object_name: str
    object_seed: int
    mesh_dir: str | None
    pose: np.ndarray
    labels_xy: np.ndarray
    good: np.ndarray
    reason: tuple
    t_us: np.ndarray
    cam_pose: np.ndarray
    K: np.ndarray

    def spec(self, mesh_dir=None):
        """The episode's ObjectSpec (``mesh_dir`` overrides the recorded user-mesh folder)."""
        return get_object(self.object_name, self.object_seed, mesh_dir or self.mesh_dir)


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def read_episode(path) -> EpisodeGrasps:
    """An episode file -> :class:`EpisodeGrasps` (ValueError when it has no ground truth)."""
    with EpisodeFile(path) as f:
        try:
            world = f.scene("grasps_world")
            pose = f.gt("object_pose")[0]
            out = dict(good=f.scene("grasps_good").astype(bool),
                       reason=tuple(_text(r) for r in f.scene("grasps_reason")),
                       t_us=f.gt("t_us"), cam_pose=f.gt("cam_pose"), K=f.K)
        except KeyError as e:
            raise ValueError(f"episode {path} has no ground truth ({e}); pass twin episodes from generate.py") from None
        name, object_seed, mesh_dir = episode_object(f)
    # the rectangles are on the table plane: an identity homography takes them as table xy
    labels = pixels_to_object(world[..., :2], np.eye(3), pose)
    return EpisodeGrasps(Path(path).stem, name, object_seed, mesh_dir, pose, labels, **out)



def _episode_files(episodes_dir) -> list:
    p = Path(episodes_dir)
    if (p / "episodes").is_dir():
        p = p / "episodes"
    files = sorted(p.glob("*.h5"))
    if not files:
        raise ValueError(f"no episode files (*.h5) in {episodes_dir}; pass a folder written by generate.py")
    return files


def _execute_task(task, progress):
    """Worker: ((object name, seed, mesh_dir), physics, rectangles (K, 4, 2) object frame, NaN rows = no grasp)
    -> list of outcome dicts (JSON), with the CPU seconds of each executed grasp."""
    (name, seed, mesh_dir), physics, rects = task
    scene = GripperScene(get_object(name, seed, mesh_dir), physics)
    out = []
    for r in rects:
        if not np.isfinite(r).all():
            out.append({"success": False, "failure": "no_grasp", "cpu_s": 0.0})
        else:
            c = time.process_time()
            o = scene.execute(r).to_json()
            o["cpu_s"] = time.process_time() - c
            out.append(o)
        progress(1)
    return out


def execute_rectangles(jobs, physics: GripperPhysics = GripperPhysics(), workers: int = 1, mesh_dir=None,
                       desc: str = "grasps") -> list:
    """jobs: [(EpisodeGrasps, (K_i, 4, 2) object-frame rectangles)] -> [[outcome dict per rectangle]] in job order
    (the same for any number of workers: each job is one deterministic simulation per rectangle).
    mesh_dir: overrides the user-mesh folder the episodes recorded."""
    results = {}
    def key(e):
        folder = mesh_dir or e.mesh_dir
        return e.object_name, e.object_seed, None if folder is None else str(folder)

    tasks = [(i, (key(e), physics, np.asarray(r, np.float64))) for i, (e, r) in enumerate(jobs)]
    total = sum(len(t[1][2]) for t in tasks)
    with tqdm(total=total, desc=desc, unit="grasp", leave=False) as bar:
        run_tasks(_indexed, tasks, workers=workers, bar=bar, on_result=lambda r: results.__setitem__(*r))
    return [results[i] for i in range(len(tasks))]


def _indexed(task, progress):
    i, t = task
    return i, _execute_task(t, progress)


def rate(outcomes) -> dict:
    """{n, success, rate, ci95} of a list of outcome dicts (Wilson 95 %, evgrasp.metrics.binomial_ci)."""
    n = len(outcomes)
    k = sum(bool(o["success"]) for o in outcomes)
    return {"n": n, "success": k, "rate": k / n if n else float("nan"),
            "ci95": list(metrics.binomial_ci(k, n)) if n else [float("nan")] * 2}


def _failures(outcomes) -> dict:
    """{failure kind: count} of the failed outcomes that name one (a bare verdict, {"success": b}, names none)."""
    out = {}
    for o in outcomes:
        if not o["success"] and "failure" in o:
            out[o["failure"]] = out.get(o["failure"], 0) + 1
    return out


def by_object(outcomes, objects) -> dict:
    """{object: rate(its outcomes) with its failures} of outcome dicts and their objects' names (same length)."""
    if len(outcomes) != len(objects):
        raise ValueError(f"{len(outcomes)} outcomes for {len(objects)} object names; pass one name per outcome")
    groups: dict = {}
    for o, name in zip(outcomes, objects):
        groups.setdefault(str(name), []).append(o)
    return {name: rate(v) | {"failures": _failures(v)} for name, v in sorted(groups.items())}


def agreement(a, b) -> dict:
    """How two per-frame verdicts (bools, same frames) agree: {"both", "first_only", "second_only", "neither"}."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"verdicts of {a.shape} and {b.shape} frames; pass one verdict per frame to both")
    return {"both": int((a & b).sum()), "first_only": int((a & ~b).sum()), "second_only": int((~a & b).sum()),
            "neither": int((~a & ~b).sum())}


def weakest_objects(res: dict, n: int = 3) -> str:
    """The ``n`` test objects whose detector top-1 is lifted least often in one run of execute_detections:
    "name k/n (failures), ..."."""
    per = res["executed"]["detector"].get("by_object", {})
    worst = sorted(per.items(), key=lambda kv: (kv[1]["rate"], kv[0]))[:n]
    return ", ".join(f"{name} {r['success']}/{r['n']}"
                     + (" (" + ", ".join(f"{f} {c}" for f, c in sorted(r["failures"].items())) + ")"
                        if r["failures"] else "") for name, r in worst)


def calibrate(episodes_dir, physics: GripperPhysics = GripperPhysics(), workers: int = 1, mesh_dir=None) -> dict:
    """Every labelled grasp of every episode in ``episodes_dir``, executed: success rates of the good ones, of the
    bad ones and of each bad reason, per object, the failure modes and the CPU time per grasp."""
    eps = [read_episode(f) for f in _episode_files(episodes_dir)]
    outs = execute_rectangles([(e, e.labels_xy) for e in eps], physics, workers, mesh_dir, "labels")
    rows, per_object = [], {}
    for e, o in zip(eps, outs):
        for g, r, oc in zip(e.good, e.reason, o):
            rows.append({"episode": e.episode, "object": e.object_name, "good": bool(g), "reason": r, **oc})
        per_object[e.episode] = {"object": e.object_name,
                                 "good": rate([x for x, g in zip(o, e.good) if g]),
                                 "bad": rate([x for x, g in zip(o, e.good) if not g])}
    groups = {"good": [r for r in rows if r["good"]], "bad": [r for r in rows if not r["good"]]}
    for reason in BAD_REASONS:
        groups[f"bad: {reason}"] = [r for r in rows if not r["good"] and r["reason"] == reason]
    cpu = np.array([r["cpu_s"] for r in rows if "rise_m" in r])
    return {"episodes": str(episodes_dir), "physics": dataclasses.asdict(physics), "n_episodes": len(eps),
            "rates": {k: rate(v) | {"failures": _failures(v)} for k, v in groups.items() if v},
            "per_episode": per_object, "cpu_s_per_grasp": {"mean": float(cpu.mean()) if len(cpu) else float("nan"),
                                                           "max": float(cpu.max()) if len(cpu) else float("nan")},
            "grasps": rows}


def _pct(r: dict) -> str:
    if not r["n"]:
        return "-"
    lo, hi = r["ci95"]
    return f"{100 * r['rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def calibration_markdown(res: dict) -> str:
    """The calibration table (labels, grasps, lifted, success % [95 % interval], failure modes)."""
    lines = ["| labelled grasps | grasps | lifted | success % [95 % CI] | failures |", "|---|---|---|---|---|"]
    for k, r in res["rates"].items():
        fail = ", ".join(f"{m} {c}" for m, c in sorted(r["failures"].items())) or "-"
        lines.append(f"| {k} | {r['n']} | {r['success']} | {_pct(r)} | {fail} |")
    lines += ["", "| episode | object | good: success % [95 % CI] | bad: success % [95 % CI] |", "|---|---|---|---|"]
    for ep, v in res["per_episode"].items():
        lines.append(f"| {ep} | {v['object']} | {_pct(v['good'])} ({v['good']['success']}/{v['good']['n']}) | "
                     f"{_pct(v['bad'])} ({v['bad']['success']}/{v['bad']['n']}) |")
    c = res["cpu_s_per_grasp"]
    lines += ["", f"CPU time per executed grasp: {1e3 * c['mean']:.0f} ms mean, {1e3 * c['max']:.0f} ms max "
              f"({res['n_episodes']} episodes)."]
    return "\n".join(lines)


def calibration_figure(res: dict, path) -> None:
    """Bar chart of the calibration's success rates (labels groups, 95 % intervals) -> PNG at ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(res["rates"])
    r = np.array([res["rates"][k]["rate"] for k in names]) * 100
    ci = np.array([res["rates"][k]["ci95"] for k in names]) * 100
    fig, ax = plt.subplots(figsize=(5.2, 2.6))
    ax.bar(range(len(names)), r, color=["tab:green" if k == "good" else "tab:red" for k in names],
           yerr=np.clip([r - ci[:, 0], ci[:, 1] - r], 0, None), capsize=3)
    ax.set_xticks(range(len(names)), [f"{k.replace(': ', chr(10))}\n(n={res['rates'][k]['n']})" for k in names],
                  fontsize=7)
    ax.set_ylabel("lifted and held, %")
    ax.set_ylim(0, 100)
    ax.set_title(f"Labelled grasps executed ({res['n_episodes']} episodes)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _sample(test, object_id, every: int) -> np.ndarray:
    """Every ``every``-th test frame of each object, sorted."""
    return np.sort(np.concatenate([test[object_id[test] == o][::every] for o in np.unique(object_id[test])]))


def execute_detections(run, dataset_dir, episodes_dir, split=None, fold=None, every: int = 20,
                       physics: GripperPhysics = GripperPhysics(), workers: int = 1, seed: int = 0,
                       mesh_dir=None, log=print) -> dict:
    """For each run under ``run`` (evgrasp.detect.evaluate.find_runs): the executed success of the top-1 on every
    ``every``-th test frame of each object, with the rectangle metric (gt, 25 %, 30 deg) and the antipodal check
    on the same frames, the baselines executed, and the labelled good grasps of the test episodes."""
    from evgrasp.dataset.format import DatasetFile
    from .baselines import baseline_predictions
    from .data import read_frames, read_info, read_positives
    from .evaluate import SPLIT_NAMES, find_runs, predict_frames, test_and_training_frames
    from .infer import GraspDetector, load_checkpoint, trained_bf16

    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    info = read_info(dataset_dir)
    if "gt" not in info.sources:
        raise ValueError(f"{dataset_dir} has no ground truth (gt) labels: executing grasps needs twin episodes")
    with DatasetFile(dataset_dir) as f:
        episodes = f.episodes
        t_mid = (f.frame_field("t0_us") + f.frame_field("t1_us")) // 2
    root = Path(episodes_dir)
    root = root / "episodes" if (root / "episodes").is_dir() else root
    cache = {}

    def episode(i) -> EpisodeGrasps:
        if i not in cache:
            path = root / f"{episodes[i]}.h5"
            if not path.exists():
                raise ValueError(f"episode {episodes[i]} of {dataset_dir} is not in {episodes_dir}; pass the "
                                 "episodes folder the dataset was built from")
            cache[i] = read_episode(path)
        return cache[i]

    out = {"runs": []}
    for ck_path in find_runs(run):
        net, ck = load_checkpoint(ck_path)
        sp = split or ck.get("split", "image_wise")
        fo = ck.get("fold", 0) if fold is None else fold
        fo = 0 if sp == "all" else fo
        train_idx, test, train_dir = test_and_training_frames(ck, dataset_dir, sp, fo)
        idx = _sample(test, info.object_id, every)
        gts = read_positives(dataset_dir, idx, "gt")
        dets = predict_frames(GraspDetector(net, bf16=trained_bf16(ck)), read_frames(dataset_dir, idx))
        preds = {"detector": [d.corners[:1] for d in dets]}
        preds.update(baseline_predictions(dataset_dir, train_idx, idx, "gt", seed, test_gts=gts, train_dir=train_dir))
        # each frame's rectangles -> object frame through the frame's camera pose; NaN: no prediction
        mapped = {name: np.full((len(idx), 4, 2), np.nan) for name in preds}
        for k, i in enumerate(idx):
            eg = episode(int(info.episode_id[i]))
            H = plane_homography(eg.cam_pose[nearest_index(eg.t_us, t_mid[i])], eg.K)
            for name, p in preds.items():
                if len(p[k]):
                    mapped[name][k] = pixels_to_object(p[k][0], H, eg.pose)
        names = list(preds)
        eps = sorted(set(int(e) for e in info.episode_id[idx]))
        rows = [np.flatnonzero(info.episode_id[idx] == e) for e in eps]
        # per episode: its frames' rectangles, then its labelled good grasps (the reference)
        jobs = [(episode(e), np.concatenate([np.stack([mapped[n][ks] for n in names], 1).reshape(-1, 4, 2),
                                             episode(e).labels_xy[episode(e).good]])) for e, ks in zip(eps, rows)]
        outs = execute_rectangles(jobs, physics, workers, mesh_dir, Path(ck_path).parent.name)
        executed = {name: [None] * len(idx) for name in names}
        labelled, labelled_objects = [], []
        for e, ks, o in zip(eps, rows, outs):
            for j, k in enumerate(ks):
                for q, name in enumerate(names):
                    executed[name][k] = o[j * len(names) + q]
            labelled += o[len(ks) * len(names):]
            labelled_objects += [episode(e).object_name] * (len(o) - len(ks) * len(names))
        top = preds["detector"]
        rect_ok = [len(t) > 0 and metrics.is_correct(t[0], g) for t, g in zip(top, gts)]
        specs = {e: episode(e).spec(mesh_dir) for e in eps}
        anti_ok = [len(t) > 0 and is_antipodal(specs[int(info.episode_id[i])], mapped["detector"][k])
                   for k, (i, t) in enumerate(zip(idx, top))]
        objects = [episode(int(info.episode_id[i])).object_name for i in idx]
        res = {"checkpoint": str(ck_path), "dataset": str(Path(dataset_dir).resolve()), "split": sp,
               "split_name": SPLIT_NAMES.get(sp, sp), "fold": fo,
               "every": every, "n_frames": int(len(idx)), "n_test_frames": int(len(test)),
               "baselines_trained_on": str(train_dir or dataset_dir) if len(train_idx) else None,
               "executed": {name: rate(v) | {"failures": _failures(v), "by_object": by_object(v, objects)}
                            for name, v in executed.items()},
               "rectangle": rate([{"success": b} for b in rect_ok])
               | {"by_object": by_object([{"success": b} for b in rect_ok], objects)},
               "antipodal": rate([{"success": b} for b in anti_ok]),
               # per frame: the rectangle metric's verdict against the gripper's (first: rectangle)
               "rectangle_vs_executed": agreement(rect_ok, [o["success"] for o in executed["detector"]]),
               "labelled_good": rate(labelled) | {"failures": _failures(labelled),
                                                  "by_object": by_object(labelled, labelled_objects)}}
        ref = res["labelled_good"]["rate"]
        res["ratio_to_labelled"] = res["executed"]["detector"]["rate"] / ref if ref > 0 else float("nan")
        out["runs"].append(res)
        log(f"{res['split_name']}: executed top-1 {100 * res['executed']['detector']['rate']:.1f} % "
            f"(labelled good {100 * ref:.1f} %, ratio {res['ratio_to_labelled']:.2f})")
    out["physics"] = dataclasses.asdict(physics)
    return out


def detections_markdown(res: dict) -> str:
    """Per run: executed success of the top-1, the rectangle metric and the antipodal check on the same frames,
    the baselines executed, the labelled good grasps and the ratio."""
    lines = ["| split | run | frames | executed top-1 % | rectangle (25%, 30°) % | antipodal % | labelled good "
             "executed % | ratio | " + " | ".join(f"{b} executed %" for b in ("mean_centre", "train_mean",
                                                                                 "nearest_neighbour")) + " |",
             "|---" * 11 + "|"]
    for r in res["runs"]:
        ex = r["executed"]
        base = " | ".join(_pct(ex[b]) if b in ex else "-" for b in ("mean_centre", "train_mean", "nearest_neighbour"))
        lines.append(f"| {r['split_name']} | {Path(r['checkpoint']).parent.name} | {r['n_frames']} | "
                     f"{_pct(ex['detector'])} | {_pct(r['rectangle'])} | {_pct(r['antipodal'])} | "
                     f"{_pct(r['labelled_good'])} | {r['ratio_to_labelled']:.2f} | {base} |")
    weakest = []
    for r in res["runs"]:
        if not r["executed"]["detector"].get("by_object"):
            continue
        line = f"- {r['split_name']}, {Path(r['checkpoint']).parent.name}: lifted least often: {weakest_objects(r)}"
        if "rectangle_vs_executed" in r:
            a = r["rectangle_vs_executed"]
            line += (f"; the rectangle metric accepts {a['first_only']} top-1s the gripper fails and rejects "
                     f"{a['second_only']} it lifts")
        weakest.append(line)
    return "\n".join(lines + ([""] + weakest if weakest else []))


def _physics(a) -> GripperPhysics:
    kw = {}
    if a.shake:
        kw["shake_amplitude_m"] = 0.02
    if a.grip_force_n is not None:
        kw["grip_force_n"] = a.grip_force_n
    return GripperPhysics(**kw)


def main(argv=None):
    ap = argparse.ArgumentParser(description="Grasps executed in the twin's physics: the detector's top-1 "
                                             "(RUN DATASET EPISODES) or every labelled grasp (--labels EPISODES).")
    ap.add_argument("paths", nargs="*", help="RUN DATASET_DIR EPISODES_DIR")
    ap.add_argument("--labels", metavar="EPISODES_DIR",
                    help="calibrate: execute every labelled grasp of these episodes")
    ap.add_argument("--split")
    ap.add_argument("--fold", type=int)
    ap.add_argument("--every", type=int, help="execute the top-1 of every N-th test frame of each object (default 20)")
    ap.add_argument("--shake", action="store_true", help="shake after the hold: 2 cm vertical at 2 Hz for 1 s")
    ap.add_argument("--grip-force-n", type=float, help="grip force per finger, N (default 20, the 2F-85's lowest)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, help="the baselines' seed (default 0)")
    ap.add_argument("--mesh-dir", help="the folder of user meshes the episodes were generated with")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--figure", help="--labels: write the success rates as a PNG here")
    ap.add_argument("--overwrite", action="store_true", help="replace an earlier run's --json or --figure")
    a = ap.parse_args(argv)
    for path in (a.json, a.figure):
        check_not_replacing(path, a.overwrite)
    if a.labels:  # every labelled grasp: nothing to sample, no split, no baselines
        given = [f"--{k}" for k in ("split", "fold", "every", "seed") if getattr(a, k) is not None]
        if given:
            raise ValueError(f"--labels executes every labelled grasp; {', '.join(given)} "
                             f"appl{'y' if len(given) > 1 else 'ies'} to RUN DATASET EPISODES only: drop "
                             f"{'them' if len(given) > 1 else 'it'}")
    every = 20 if a.every is None else a.every
    if a.workers < 1 or every < 1:
        raise ValueError(f"--workers and --every must be at least 1, got {a.workers}, {every}")
    if a.figure and not a.labels:
        raise ValueError("--figure draws the calibration of --labels EPISODES_DIR; drop it or pass --labels")
    physics = _physics(a)
    if a.labels:
        if a.paths:
            raise ValueError("--labels takes the episodes folder alone; drop RUN DATASET EPISODES")
        res = calibrate(a.labels, physics, a.workers, a.mesh_dir)
        print(calibration_markdown(res))
        if a.figure:
            calibration_figure(res, a.figure)
    else:
        if len(a.paths) != 3:
            raise ValueError("pass RUN DATASET_DIR EPISODES_DIR (or --labels EPISODES_DIR to calibrate)")
        _episode_files(a.paths[2])  # checked before the detector runs over the test frames
        res = execute_detections(*a.paths, split=a.split, fold=a.fold, every=every, physics=physics,
                                 workers=a.workers, seed=0 if a.seed is None else a.seed, mesh_dir=a.mesh_dir)
        print(detections_markdown(res))
    if a.json:
        write_json_atomic(a.json, res, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
