"""Building the assembled dataset from a folder of episodes: checks, per-episode caches, assembly.

Each episode is processed (:func:`evgrasp.dataset.chain.process_episode`) into
``OUT_DIR/cache/<episode id>.h5`` (written atomically), so an interrupted build
resumes where it stopped; ``dataset.h5`` and ``splits.json`` are then assembled
from the caches (temporary name + rename).  Episodes run through
:func:`evgrasp.distributed.run_tasks`: the files are the same for any number of workers.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from evgrasp.distributed import run_tasks
from evgrasp.io import EpisodeFile, file_sha256, run_folder

from .chain import DatasetParams, process_episode
from .format import SOURCES, CacheFile, DatasetWriter, write_cache, write_splits
from .splits import make_splits, object_family

__all__ = ["build", "check_episodes", "build_episode"]


def _cache_path(out_dir: Path, episode_file: Path) -> Path:
    return out_dir / "cache" / f"{episode_file.stem}.h5"


def _cache_state(path: Path, params_json: str, seed: int, source_sha256: str) -> str:
    """"match": a complete cache of the same parameters, seed and episode bytes (caches from before the episode
    checksum was recorded are taken on parameters and seed); "stale": a complete one made otherwise; "none"."""
    try:
        with CacheFile(path) as f:
            a = f.attrs
    except (OSError, KeyError):
        return "none"
    if not a.get("complete"):
        return "none"
    try:
        same = (a["params"] == params_json and int(a["seed"]) == seed
                and a.get("source_sha256", source_sha256) == source_sha256)
    except KeyError:
        return "none"
    return "match" if same else "stale"


def _episode_files(episodes_dir) -> list[Path]:
    d = Path(episodes_dir)
    if (d / "episodes").is_dir():
        d = d / "episodes"
    files = sorted(p for p in d.glob("*.h5"))
    if not files:
        raise ValueError(f"no episode files (*.h5) in {episodes_dir}; generate some with `python generate.py`")
    return files


def _manifest(episode_files: list[Path]) -> tuple[Path, dict]:
    """The generation run's manifest beside the episodes folder (``RUN/manifest.json``, episodes in
    ``RUN/episodes``), as (path, {episode id: entry}); ({} when there is none)."""
    run = run_folder(episode_files[0])
    p = run / "manifest.json"
    if not p.exists():
        return p, {}
    try:
        return p, dict(json.loads(p.read_text()).get("episodes", {}))
    except (json.JSONDecodeError, AttributeError) as e:
        raise ValueError(f"{p} is damaged ({e}); check the run with `python generate.py verify {run}`") from None


def check_episodes(files: list[Path]) -> dict:
    """Each episode file opens as a complete episode and, where the run's manifest lists it, has the manifest's
    SHA-256; raises ValueError naming the first bad file.  Returns {path: sha256}."""
    mpath, entries = _manifest(files)
    run = mpath.parent
    sums = {}
    for p in files:
        EpisodeFile(p).close()  # a ValueError naming the file when it does not open as a complete episode
        sums[p] = file_sha256(p)
        want = entries.get(p.stem, {}).get("sha256")
        if want is not None and sums[p] != want:
            raise ValueError(f"{p} does not match its SHA-256 in {mpath} (damaged or replaced); check the run with "
                             f"`python generate.py verify {run}`")
    return sums


def build_episode(task, progress=None) -> str:
    """Process one episode into its cache; ``task`` = (episode path, cache path, DatasetParams, seed, sha256).
    Module-level so that it runs in other processes (:func:`evgrasp.distributed.run_tasks`)."""
    path, cache, params, seed, sha = task
    pj = params.to_json()
    try:
        res = process_episode(path, params, seed)
    except OSError as e:  # damage past what opening the file checks
        raise ValueError(f"{path} could not be read ({e}); check the run with "
                         f"`python generate.py verify {run_folder(path)}`") from None
    write_cache(cache, res, {"params": pj, "seed": int(seed), "source": str(path), "source_sha256": sha})
    if progress is not None:
        progress(1)
    return str(cache)


def build(episodes_dir, out_dir, params: DatasetParams = DatasetParams(), seed: int = 0,
          overwrite: bool = False, progress: bool = True, workers: int = 1, ray_address: str | None = None) -> Path:
    """Build ``out_dir/dataset.h5`` and ``out_dir/splits.json`` from every episode in ``episodes_dir``.

    Every episode is checked first (:func:`check_episodes`): nothing is built from a damaged one.
    Resumable: episodes whose cache (``out_dir/cache/<id>.h5``) was made with the
    same params and seed are not recomputed.  A cache made with other params or
    seed is an error unless ``overwrite`` (which recomputes everything).
    workers, ray_address: episodes processed in parallel (:func:`evgrasp.distributed.run_tasks`); the files are
    the same whatever the schedule.  Returns the path of ``dataset.h5``.
    """
    from tqdm import tqdm

    if int(workers) < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    out = Path(out_dir)
    files = _episode_files(episodes_dir)
    sums = check_episodes(files)
    pj = params.to_json()
    if overwrite and out.exists():
        shutil.rmtree(out / "cache", ignore_errors=True)
        for name in ("dataset.h5", "splits.json"):
            (out / name).unlink(missing_ok=True)
    todo = []
    for p in files:
        c = _cache_path(out, p)
        state = _cache_state(c, pj, seed, sums[p]) if c.exists() else "none"
        if state == "match":
            continue
        if state == "stale" and not overwrite:
            raise ValueError(f"{c} was built with other parameters, seed or episode file; pass overwrite=True "
                             "(--overwrite)")
        todo.append((p, c, params, int(seed), sums[p]))
    (out / "cache").mkdir(parents=True, exist_ok=True)
    with tqdm(total=len(todo), desc="episodes", unit="ep", disable=not progress or not todo) as bar:
        run_tasks(build_episode, todo, workers=int(workers), ray_address=ray_address, bar=bar)
    return _assemble(out, [_cache_path(out, p) for p in files], params, seed, progress)


def _assemble(out: Path, caches: list[Path], params: DatasetParams, seed: int, progress: bool) -> Path:
    from tqdm import tqdm

    sizes, gmax, eids, objs, periods = [], 0, [], [], []
    W = H = None
    for c in caches:
        with CacheFile(c) as f:
            a = f.attrs
            periods.append(int(a["motion_period_us"]))
            sizes.append(f.shape("frames/t0_us")[0])
            if sizes[-1] and f.shape("frames/merged")[-1] != len(params.channels):
                raise ValueError(f"{c} holds {f.shape('frames/merged')[-1]}-channel frames, the parameters ask for "
                                 f"{params.channels}; rebuild with --overwrite")
            gmax = max(gmax, f.shape("grasps/gt/multi")[1])
            eids.append(str(a["episode_id"]))
            objs.append(str(a["object"]))
            W, H = int(a["width"]), int(a["height"])
    objects = sorted(set(objs))
    attrs = {"params": params.to_json(), "seed": int(seed), "width": W or 0, "height": H or 0,
             "motion_period_us": periods[0] if len(set(periods)) == 1 else 0}  # 0: episodes differ
    with DatasetWriter(out, n_frames=int(sum(sizes)), height=H or 0, width=W or 0, max_grasps=gmax, episodes=eids,
                       objects=objects, attrs=attrs, channels=params.channels) as w:
        i0, t0s, t1s = 0, [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
        for e, (c, n) in enumerate(tqdm(list(zip(caches, sizes)), desc="assemble", unit="ep", disable=not progress)):
            with CacheFile(c) as cf:
                frames = {"t0_us": cf["frames/t0_us"], "t1_us": cf["frames/t1_us"],
                          "lighting": cf["frames/lighting"], "episode": e, "object": objects.index(objs[e])}
                grasps = {f"{src}/{name}": cf[f"grasps/{src}/{name}"] for src in SOURCES
                          for name in ("good", "bad", "multi", "multi_good")}
                w.put(i0, cf.dataset("frames/merged"), frames, grasps)
                t0s.append(np.asarray(frames["t0_us"], np.int64))
                t1s.append(np.asarray(frames["t1_us"], np.int64))
            i0 += n
        final = w.close()

    def per_frame(per_episode, dtype):
        return np.repeat(np.asarray(per_episode, dtype), sizes) if caches else np.zeros(0, dtype)

    write_splits(out, make_splits(per_frame([objects.index(o) for o in objs], np.int32), params.k_folds, seed,
                                  t0_us=np.concatenate(t0s), t1_us=np.concatenate(t1s),
                                  period_us=per_frame(periods, np.int64),
                                  families=per_frame([object_family(o) for o in objs], str), object_names=objects))
    return final
