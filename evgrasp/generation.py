"""Dataset generation: plan episodes, run them (one process, N processes or Ray), keep a manifest.

Every episode is a pure function of (run configuration, object, index): its seed comes from
:func:`evgrasp.record.episode_seed`, never from order or worker, so the files are the same
bytes whatever the number of workers.  Everything a run is given is checked before anything is
created; a run holds an exclusive lock on its output folder (:class:`OutputLock`).
"""
from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import math
import os
import shutil
import socket
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

import evgrasp
from evgrasp.card import write_card
from evgrasp.distributed import check_reachable, run_tasks
from evgrasp.io import (EpisodeFile, episode_path, episode_summary, file_sha256, is_complete, write_bytes_atomic,
                        write_json_atomic)
from evgrasp.preview import write_previews
from evgrasp.record import episode_seed, record_episode
from sim.envs import GraspRig, RigConfig
from sim.envs.grasps import grasp_candidates
from sim.envs.objects import OBJECT_NAMES, get_object, resolve_objects
from sim.envs.procedural import is_generated

__all__ = ["RunConfig", "Episode", "GenerationError", "OutputLock", "plan_episodes", "rig_config", "parse_overrides",
           "check_run", "run_episode", "generate", "verify", "rebuild_manifest", "load_manifest",
           "run_config_from_manifest", "file_sha256", "MAX_SEED"]

PRESETS = ("default", "smoke", "paper", "detector")
MAX_SEED = 2**64 - 1  # run seeds are unsigned 64-bit (numpy SeedSequence entropy, the episode file's run_seed)


class GenerationError(Exception):
    """A run that cannot go on as asked (unwritable or full --out, another configuration's episodes, a folder
    in use, a damaged manifest).  The message is one line saying what to do; the CLI prints it, exit code 1."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What a generation run makes.  ``objects``: a count (first N defaults, spread over families) or names."""

    preset: str = "default"
    objects: tuple = ()
    seed: int = 0
    episodes_per_object: int = 1
    led_periods_us: tuple | None = None
    lighting: str = "bright"  # lighting of the two LED steps; the object steps are dark then bright (Section II-B)
    mesh_dir: str | None = None
    rig_overrides: tuple = ()  # ((field, value), ...) applied to sim.envs.RigConfig, e.g. (("motion_period_s", 3.0),)
    previews: bool = True

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
        if self.lighting not in ("bright", "dark"):
            raise ValueError(f"--lighting must be 'bright' or 'dark', got {self.lighting!r}")
        if self.episodes_per_object < 1:
            raise ValueError("episodes_per_object must be at least 1")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"--seed must be an integer in 0..{MAX_SEED} (2**64 - 1), got {self.seed}")

    def default_object_count(self) -> int:
        return {"default": 3, "smoke": 1, "paper": 91, "detector": 3}[self.preset]

    def hash(self) -> str:
        """Identity of the configuration (what makes an episode's bytes), for the manifest."""
        d = dataclasses.asdict(self)
        d.pop("previews")
        d.pop("objects")
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class Episode:
    episode_id: str
    object_name: str
    index: int
    seed: int


def plan_episodes(cfg: RunConfig) -> list[Episode]:
    """The run's episodes.  Without ``objects``: every mesh of ``mesh_dir`` if given, else the preset's count."""
    if cfg.objects:
        spec = cfg.objects
    elif cfg.mesh_dir is not None:
        spec = [n for n in resolve_objects("all", mesh_dir=cfg.mesh_dir) if n not in OBJECT_NAMES]
    else:
        spec = (str(cfg.default_object_count()),)
    if len(spec) == 1 and str(spec[0]).isdigit():
        names = resolve_objects(int(spec[0]), mesh_dir=cfg.mesh_dir)
    else:
        names = resolve_objects(list(spec), mesh_dir=cfg.mesh_dir)
    return [Episode(f"{n}-{i:02d}", n, i, episode_seed(cfg.seed, n, i))
            for n in names for i in range(cfg.episodes_per_object)]


def parse_overrides(items) -> tuple:
    """``--set FIELD=VALUE`` texts -> ((field, value), ...), each value JSON-parsed where it parses, else the text
    (checked against the field by :func:`rig_config`)."""
    out = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set wants FIELD=VALUE, got {item!r}")
        try:
            value = json.loads(value)
        except json.JSONDecodeError:
            pass
        out.append((key.strip(), value))
    return tuple(out)


def _coerce(name: str, default, value):
    """A ``--set`` value (JSON-parsed, else the raw text) as the type of the field's default; numbers finite.
    Dataclass fields take a JSON object of their own fields (``--set 'grasp_params={"friction": 0.4}'``)."""

    def bad(wants: str) -> ValueError:
        return ValueError(f"--set {name}={json.dumps(value) if not isinstance(value, str) else value}: "
                          f"{name} wants {wants}")

    if dataclasses.is_dataclass(default):
        fields = {f.name for f in dataclasses.fields(default)}
        if not isinstance(value, dict):
            raise bad(f"a JSON object of {type(default).__name__} fields ({', '.join(sorted(fields))})")
        for k in value:
            if k not in fields:
                raise ValueError(f"--set {name}: unknown field {k!r}; fields: {', '.join(sorted(fields))}")
        return dataclasses.replace(default, **{k: _coerce(f"{name}.{k}", getattr(default, k), v)
                                               for k, v in value.items()})
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number" if isinstance(default, float) else "an integer")
        if not math.isfinite(value):
            raise bad("a finite number")
        if isinstance(default, int):
            if value != int(value):
                raise bad("an integer")
            return int(value)
        return float(value)
    if isinstance(default, tuple):
        if not isinstance(value, list):
            raise bad(f"a list like {json.dumps(list(default))}")
        return tuple(_coerce(f"{name}[{i}]", default[0], v) if default else v for i, v in enumerate(value))
    if default is None or isinstance(default, str):
        if value is not None and not isinstance(value, str):
            raise bad("a text")
        return value
    raise ValueError(f"--set {name}: this rig setting cannot be set from the command line")


def rig_config(cfg: RunConfig, object_name: str) -> RigConfig:
    """The rig configuration of one object's episodes: the preset, then the run's options and ``--set`` values
    (each converted to its field's type and checked; ValueError names the field)."""
    rc = {"smoke": RigConfig.smoke, "detector": RigConfig.detector}.get(cfg.preset, RigConfig)()
    fields = {f.name for f in dataclasses.fields(RigConfig)}
    sets = {}
    for k, v in cfg.rig_overrides:
        if k not in fields:
            raise ValueError(f"unknown rig setting {k!r}; settable fields: {', '.join(sorted(fields))}")
        sets[k] = _coerce(k, getattr(rc, k), v)
    kw = {"object_name": object_name, "led_lighting": cfg.lighting, "mesh_dir": cfg.mesh_dir, **sets}
    if cfg.led_periods_us is not None:
        kw["led_periods_us"] = tuple(cfg.led_periods_us)
    rc = dataclasses.replace(rc, **kw)
    step_us = int(rc.periods_per_step) * int(round(rc.motion_period_s * 1e6))
    if max(rc.led_periods_us) > step_us:
        raise ValueError(f"LED period {max(rc.led_periods_us)} µs is longer than an LED step ({step_us} µs = "
                         "periods_per_step x motion_period_s), so that LED would not blink; give --led-periods "
                         f"of at most {step_us} µs (the paper's: 3000,3800,4400,5000)")
    return rc


def check_run(cfg: RunConfig, plan: list[Episode]) -> None:
    """Check everything the run was given before anything is written: each object's rig configuration, and
    each user mesh (readable, a solid, graspable).  ValueError saying what is wrong."""
    for name in dict.fromkeys(e.object_name for e in plan):
        rc = rig_config(cfg, name)
        if name in OBJECT_NAMES or is_generated(name):  # generated objects are checked as they are drawn
            continue
        obj = get_object(name, mesh_dir=cfg.mesh_dir)  # a degenerate mesh: ValueError naming the file
        # The rig draws its grasps with the episode's generator; a fixed one tells whether any exist at all.
        cand = grasp_candidates(obj, np.random.default_rng(0), rc.grasp_params, 1, 1)
        if not np.any(cand.good):
            files = [f.name for f in Path(cfg.mesh_dir).iterdir() if f.stem == name]
            raise ValueError(f"mesh {str(Path(cfg.mesh_dir) / (files[0] if files else name))!r} has no grasp "
                             f"for the {rc.grasp_params.max_opening_m * 1000:.0f} mm gripper (its footprint is "
                             f"{obj.extents_m[0] * 1000:.1f} x {obj.extents_m[1] * 1000:.1f} mm, "
                             f"{obj.extents_m[2] * 1000:.1f} mm tall); choose another mesh")


def run_episode(cfg: RunConfig, ep: Episode, out_dir, overwrite: bool = False, progress=None) -> dict:
    """Generate one episode file (and its previews).  Pure in (cfg, ep): same inputs, same bytes."""
    path = episode_path(out_dir, ep.episode_id)
    rig_seed, emu_seed = np.random.SeedSequence(ep.seed).generate_state(2, dtype=np.uint32)
    rig = GraspRig(rig_config(cfg, ep.object_name), seed=int(rig_seed))
    stats = record_episode(rig, path, seed=int(emu_seed), overwrite=overwrite, progress=progress,
                           attrs={"episode_id": ep.episode_id, "episode_seed": ep.seed, "run_seed": cfg.seed,
                                  "config_hash": cfg.hash()})
    if cfg.previews:
        write_previews(path, Path(out_dir) / "previews")
    return {**stats, **manifest_entry(cfg, ep, path)}


def _episode_task(task, progress) -> dict:
    """One episode as a :func:`evgrasp.distributed.run_tasks` task: ``task = (cfg, ep, out_dir)``; progress in sim-ms."""
    cfg, ep, out = task
    last = [0.0]

    def on_progress(ms, n_new):
        progress(round(ms) - round(last[0]))
        last[0] = ms

    return run_episode(cfg, ep, out, overwrite=True, progress=on_progress)


def manifest_entry(cfg: RunConfig, ep: Episode, path) -> dict:
    s = episode_summary(path)
    return {"episode_id": ep.episode_id, "object": ep.object_name, "index": ep.index, "seed": ep.seed,
            "config_hash": cfg.hash(), "evgrasp_version": evgrasp.__version__,
            "file": os.path.relpath(path, Path(path).parent.parent), "bytes": os.path.getsize(path),
            "events": s["events"], "duration_us": s["duration_us"], "steps": s["steps"], "sha256": file_sha256(path)}


def _write_manifest(out: Path, manifest: dict) -> None:
    write_json_atomic(out / "manifest.json", manifest, indent=1, sort_keys=True)


def load_manifest(out_dir, *, damaged_ok: bool = False) -> dict:
    """``DIR/manifest.json`` (``{"episodes": {}}`` when there is none).  A damaged one raises GenerationError
    saying how to proceed, or reads as empty with ``damaged_ok``."""
    p = Path(out_dir) / "manifest.json"
    if not p.exists():
        return {"episodes": {}}
    try:
        m = json.loads(p.read_text())
        if not isinstance(m, dict) or not isinstance(m.get("episodes", {}), dict):
            raise ValueError("not a manifest object")
    except (ValueError, UnicodeDecodeError) as e:
        if damaged_ok:
            return {"episodes": {}}
        raise GenerationError(f"manifest.json in {out_dir} is damaged ({e}); rebuild it from the intact episodes "
                              f"with `python generate.py verify {out_dir} --repair`, or regenerate everything with "
                              "--overwrite") from None
    m.setdefault("episodes", {})
    return m


def run_config_from_manifest(manifest: dict) -> RunConfig | None:
    """The RunConfig a manifest was made with (None when its ``run`` is unknown, e.g. a rebuilt manifest)."""
    run = dict(manifest.get("run") or {})
    if not run:
        return None
    run.pop("config_hash", None)
    run["rig_overrides"] = tuple(tuple(kv) for kv in run.get("rig_overrides", ()))
    return RunConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in run.items()})


class OutputLock:
    """An exclusive lock on an output folder: ``DIR/.lock`` (flock), holding the owner's pid and host.

    A second run into the folder raises GenerationError at once.  The kernel drops a flock when its owner
    dies, so the lock of a killed run is simply taken over.  The file stays (emptied) after release:
    deleting it would let two runs lock two different files.
    """

    NAME = ".lock"

    def __init__(self, out_dir):
        self.out = Path(out_dir)
        self.path = self.out / self.NAME
        self.fd: int | None = None

    def owner(self) -> str | None:
        """``"pid P on HOST"`` of the run holding the lock, None when it is free."""
        if not self.path.exists():
            return None
        fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _describe_owner(self.path)
        finally:
            os.close(fd)
        return None

    def __enter__(self):
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise GenerationError(f"cannot write to {self.out} ({e.strerror}); choose another --out") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise GenerationError(f"{self.out} is in use by another run ({_describe_owner(self.path)}); wait for "
                                  "it to finish, or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()} {socket.gethostname()}\n".encode())
        self.fd = fd
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            try:
                os.ftruncate(self.fd, 0)
            finally:
                os.close(self.fd)  # closing the descriptor releases the flock
                self.fd = None
        return False


def _describe_owner(path: Path) -> str:
    pid, _, host = path.read_text().strip().partition(" ")
    return f"pid {pid} on {host}" if pid else "pid unknown"


def check_writable(out: Path) -> None:
    try:
        (out / "episodes").mkdir(parents=True, exist_ok=True)
        probe = out / ".write_probe"
        probe.write_bytes(b"ok")
        probe.unlink()
    except OSError as e:
        raise GenerationError(f"cannot write to {out} ({e.strerror}); choose another --out") from None
    free = shutil.disk_usage(out).free
    if free < 200 * 2**20:
        raise GenerationError(f"only {free / 2**20:.0f} MiB free under {out}; free some space or choose another --out")


def generate(cfg: RunConfig, out_dir, *, overwrite: bool = False, workers: int = 1, ray_address: str | None = None,
             ray_connect_timeout_s: float = 30.0, only: set | None = None, command: str = "") -> dict:
    """Generate every planned episode not already complete; returns a summary.

    Checks first (plan, rig settings, meshes, the manifest, the Ray address), then locks ``out_dir``; nothing
    is created before the checks pass.
    """
    if workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    plan = plan_episodes(cfg)
    check_run(cfg, plan)
    if only is not None:
        plan = [e for e in plan if e.episode_id in only]
    out = Path(out_dir)
    load_manifest(out, damaged_ok=overwrite)  # a damaged manifest stops the run before anything is written
    if ray_address not in (None, "", "local"):
        check_reachable(ray_address, ray_connect_timeout_s)
    with OutputLock(out):
        check_writable(out)
        manifest = load_manifest(out, damaged_ok=overwrite)
        manifest.update({"run": {**dataclasses.asdict(cfg), "config_hash": cfg.hash()},
                         "evgrasp_version": evgrasp.__version__})
        todo = _todo(cfg, out, plan, manifest, overwrite)
        _write_manifest(out, manifest)  # the run's plan is on disk from the start (verify lists what is missing)
        wall0 = time.perf_counter()
        results = []
        bar = tqdm(total=round(sum(_expected_ms(cfg, e) for e in todo)), unit="sim-ms",
                   desc=f"{len(todo)} episodes", dynamic_ncols=True)

        def on_result(res):
            manifest["episodes"][res["episode_id"]] = {k: v for k, v in res.items() if k not in ("path",)}
            _write_manifest(out, manifest)
            results.append(res)
            rate = sum(r["events"] for r in results) / max(1e-9, time.perf_counter() - wall0)
            bar.set_postfix(done=f"{len(results)}/{len(todo)}", ev_s=f"{rate:.3g}")

        try:
            run_tasks(_episode_task, [(cfg, ep, out) for ep in todo], workers=workers, ray_address=ray_address,
                      on_result=on_result, bar=bar, ray_connect_timeout_s=ray_connect_timeout_s)
        finally:
            bar.close()
        write_card(out, manifest, command=command)
    return {
        "episodes": len(plan), "generated": len(results), "skipped": len(plan) - len(todo),
        "events": int(sum(r["events"] for r in results)), "sim_s": float(sum(r["sim_s"] for r in results)),
        "wall_s": time.perf_counter() - wall0, "out": str(out.resolve()), "previews": cfg.previews,
    }


def _todo(cfg: RunConfig, out: Path, plan: list[Episode], manifest: dict, overwrite: bool) -> list[Episode]:
    """The planned episodes to (re)make: not intact, of another configuration (with overwrite), or all (overwrite)."""
    todo = []
    for ep in plan:
        p = episode_path(out, ep.episode_id)
        entry = manifest["episodes"].get(ep.episode_id)
        intact = (entry is not None and is_complete(p) and os.path.getsize(p) == entry["bytes"]
                  and file_sha256(p) == entry["sha256"])
        same = intact and (entry["config_hash"], entry.get("evgrasp_version")) == (cfg.hash(), evgrasp.__version__)
        if intact and not same and not overwrite:  # a good episode of another configuration: never replaced silently
            raise GenerationError(f"{p} was made by evgrasp {entry.get('evgrasp_version')} with configuration "
                                  f"{entry['config_hash']} (this run: {evgrasp.__version__}, {cfg.hash()}); choose "
                                  "another --out, or pass --overwrite to regenerate it")
        if overwrite or not same:
            p.with_name(p.name + ".tmp").unlink(missing_ok=True)  # an interrupted write: redo it
            todo.append(ep)
    return todo


def _expected_ms(cfg: RunConfig, ep: Episode) -> float:
    return rig_config(cfg, ep.object_name).duration_us / 1000.0


VERIFY_KINDS = ("missing", "corrupted", "incomplete", "not_generated", "stray_tmp")


def verify(out_dir) -> dict:
    """Check a dataset folder against its manifest.

    Returns lists of episode ids: ``ok``; ``missing`` (in the manifest, no file), ``corrupted`` (size or SHA-256
    differ), ``incomplete`` (an unfinished file); ``not_generated`` (planned by the manifest's run configuration,
    never recorded); ``stray_tmp``: leftover ``*.tmp`` files (names); ``writer``: the run writing into the folder
    now, if any (its ``.tmp`` files are in progress, not stray).
    """
    out = Path(out_dir)
    manifest = load_manifest(out)
    if not manifest["episodes"] and not manifest.get("run"):
        raise GenerationError(f"{out} has no manifest.json with episodes; is it a generated dataset folder?")
    report = {"ok": [], **{k: [] for k in VERIFY_KINDS}, "writer": OutputLock(out).owner()}
    for eid, entry in sorted(manifest["episodes"].items()):
        p = out / entry["file"]
        if not p.exists():
            report["missing"].append(eid)
        elif not is_complete(p):
            report["incomplete"].append(eid)
        elif os.path.getsize(p) != entry["bytes"] or file_sha256(p) != entry["sha256"]:
            report["corrupted"].append(eid)
        else:
            report["ok"].append(eid)
    cfg = run_config_from_manifest(manifest)
    if cfg is not None:
        report["not_generated"] = [e.episode_id for e in plan_episodes(cfg) if e.episode_id not in manifest["episodes"]]
    if report["writer"] is None:
        report["stray_tmp"] = sorted(p.name for p in (out / "episodes").glob("*.tmp"))
    return report


def rebuild_manifest(out_dir) -> int:
    """Rebuild a damaged ``DIR/manifest.json`` from the complete episode files it lists; returns their count.

    The episode entries come from the files (identity, checksums, statistics); the run's configuration is
    lost with the damaged file, so ``run`` is left out and missing episodes cannot be named.  The damaged file is
    kept as ``manifest.json.damaged``; with no complete episode there is nothing to rebuild from, and it is left
    as it is (GenerationError).
    """
    out = Path(out_dir)
    episodes = {}
    for p in sorted((out / "episodes").glob("*.h5")):
        if not is_complete(p):
            continue
        with EpisodeFile(p) as f:
            a = f.attrs
        s = episode_summary(p)
        eid = str(a["episode_id"])
        episodes[eid] = {"episode_id": eid, "object": str(a["object"]), "index": int(eid.rsplit("-", 1)[1]),
                         "seed": int(a["episode_seed"]), "config_hash": str(a["config_hash"]),
                         "evgrasp_version": str(a["evgrasp_version"]), "file": os.path.relpath(p, out),
                         "bytes": os.path.getsize(p), "events": s["events"], "duration_us": s["duration_us"],
                         "steps": s["steps"], "sha256": file_sha256(p)}
    if not episodes:
        raise GenerationError(f"{out / 'episodes'} holds no complete episode to rebuild manifest.json from; the damaged "
                              "manifest is left as it is: rerun the generating command with --overwrite")
    damaged = out / "manifest.json"
    if damaged.exists():  # a copy: manifest.json itself is replaced atomically, never missing
        write_bytes_atomic(out / "manifest.json.damaged", damaged.read_bytes())
    _write_manifest(out, {"episodes": episodes, "evgrasp_version": evgrasp.__version__, "rebuilt_from_files": True})
    return len(episodes)
