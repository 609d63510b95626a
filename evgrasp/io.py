"""The episode file: the one module that knows its layout (documented in docs/format.md).

One HDF5 file per episode.  Events stream in as chunks (bounded memory whatever the
episode length); everything is written under ``<name>.h5.tmp`` and renamed when the
file is complete, so a file named ``.h5`` is always whole.
"""
from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import os
import re
import resource
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np

from evgrasp.events import EVENT_DTYPE, empty_events
from evgrasp.timebase import Step

__all__ = ["LAYOUT_VERSION", "StepInfo", "EpisodeWriter", "EpisodeFile", "episode_path", "run_folder", "is_complete",
           "file_sha256", "episode_summary", "write_bytes_atomic", "write_text_atomic", "write_json_atomic",
           "hdf5_saw_failed_write"]

LAYOUT_VERSION = 1
_EVENT_CHUNK = 1 << 16  # events per HDF5 chunk
_COMPRESSION = dict(compression="gzip", compression_opts=1, shuffle=True)  # built into every HDF5: no plugin
_STEP_DTYPE = np.dtype([("name", "S16"), ("t_start_us", "<i8"), ("t_end_us", "<i8"), ("lighting", "S8"), ("leds", "S8")])


StepInfo = Step  # one recording step: evgrasp.timebase.Step


def episode_path(out_dir, episode_id: str) -> Path:
    """``OUT/episodes/<episode id>.h5``."""
    return Path(out_dir) / "episodes" / f"{episode_id}.h5"


def run_folder(path) -> Path:
    """The generation run an episode file belongs to: ``OUT`` for ``OUT/episodes/<id>.h5`` (else its folder)."""
    p = Path(path)
    return p.parent.parent if p.parent.name == "episodes" else p.parent


def is_complete(path) -> bool:
    """True when ``path`` exists and opens as a finished episode file."""
    try:
        with h5py.File(path, "r") as f:
            return bool(f.attrs.get("complete", False))
    except (OSError, KeyError):
        return False


# Room kept beyond a write's own bytes: appending rewrites each event dataset's last partial chunk (up to 512 KiB)
# and the metadata is flushed on close.
_ROOM_RESERVE_BYTES = 4 << 20


def _check_room(path: Path, nbytes: int) -> None:
    """Raise ``OSError`` (ENOSPC, EFBIG) before a write of about ``nbytes`` that the disk or the file-size limit
    (``ulimit -f``) could not take.  HDF5 is never handed a failed write if it can be helped: after one, its
    state can crash the process when the file is closed."""
    need = int(nbytes) + _ROOM_RESERVE_BYTES
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    size = path.stat().st_size if path.exists() else 0
    if limit != resource.RLIM_INFINITY and size + need > limit:
        raise OSError(errno.EFBIG, f"{os.strerror(errno.EFBIG)} for the file-size limit (ulimit -f: {limit} bytes)",
                      str(path))
    if shutil.disk_usage(path.parent).free < need:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


@contextlib.contextmanager
def _write_errors(path: Path):
    """Raise a failed write as ``OSError(errno, strerror, path)``.

    h5py writes an object's cached data when the object is freed, and an error there is only printed
    ("Exception ignored ... Can't decrement id ref count"); such errors are collected here and raised.
    """
    caught = []
    old_hook, old_err = sys.unraisablehook, sys.stderr
    sys.unraisablehook = lambda u: caught.append(u.exc_value)
    sys.stderr = printed = io.StringIO()  # h5py prints the freed object's traceback itself
    try:
        yield
    except (OSError, RuntimeError) as e:
        err = _write_error(e, path)
        _note_failed(err is not e)
        raise err from None
    finally:
        sys.unraisablehook, sys.stderr = old_hook, old_err
    if caught:
        _note_failed(True)
        raise _write_error(caught[0], path)
    if printed.getvalue():
        sys.stderr.write(printed.getvalue())


_hdf5_saw_failed_write = False


def _note_failed(failed: bool) -> None:
    global _hdf5_saw_failed_write
    _hdf5_saw_failed_write = _hdf5_saw_failed_write or failed


def hdf5_saw_failed_write() -> bool:
    """True once HDF5 itself was handed a failed write in this process (a disk that filled between
    :func:`_check_room` and the write).  HDF5's state is then unsafe to tear down (it can crash when the
    interpreter exits), so a command line ends such a process with ``os._exit``."""
    return _hdf5_saw_failed_write


def _write_error(e: BaseException, path: Path) -> BaseException:
    """The OSError(errno, strerror, path) of an h5py write failure; other errors unchanged."""
    m = re.search(r"errno = (\d+)", str(e))
    code = int(m.group(1)) if m else (getattr(e, "errno", None) if isinstance(e, OSError) else None)
    return e if code is None else OSError(code, os.strerror(code), str(path))


class EpisodeWriter:
    """Streams one episode to ``path`` (via ``path.tmp``).  Use as a context manager:
    on an exception the temporary file is removed and nothing that looks complete is left."""

    def __init__(self, path, *, width: int, height: int, K: np.ndarray, attrs: dict | None = None,
                 overwrite: bool = False):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists; pass overwrite=True (generate.py --overwrite) to replace it")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        _check_room(self.tmp, 0)
        try:
            self.f = h5py.File(self.tmp, "w")
        except OSError as e:
            self.tmp.unlink(missing_ok=True)
            raise _write_error(e, self.tmp) from None
        self.width, self.height = int(width), int(height)
        self.n_events = 0
        self._ms_to_idx: list[int] = []
        self._last_t = -1
        try:
            with _write_errors(self.tmp):
                self.f.attrs["layout_version"] = LAYOUT_VERSION
                self.f.attrs["complete"] = False
                for k, v in (attrs or {}).items():
                    if isinstance(v, int) and not isinstance(v, bool) and v >= 2**63:
                        v = np.uint64(v)  # seeds are unsigned 64-bit; HDF5 would store a Python int as int64
                    self.f.attrs[k] = v if isinstance(v, (int, float, str, np.integer, np.floating)) else json.dumps(v)
                calib = self.f.create_group("calib")
                calib["K"] = np.asarray(K, dtype=np.float64)
                calib.attrs["width"], calib.attrs["height"] = self.width, self.height
                ev = self.f.create_group("events")
                for name in EVENT_DTYPE.names:
                    dtype = np.uint16 if name in ("x", "y") else EVENT_DTYPE[name]
                    ev.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(_EVENT_CHUNK,),
                                      **_COMPRESSION)
                del calib, ev
        except BaseException:
            self.abort()
            raise

    # -- events -------------------------------------------------------------------------
    def add_events(self, events: np.ndarray) -> None:
        """Append a chunk of events (sorted, not earlier than anything written before)."""
        n = len(events)
        if n == 0:
            return
        t = events["t"]
        if t[0] < self._last_t or np.any(np.diff(t) < 0):
            raise ValueError("events must be appended in time order")
        # DSEC's ms_to_idx: entry i = index of the first event with t >= 1000 i.
        m0, m1 = len(self._ms_to_idx), int(t[-1] // 1000) + 1
        if m1 > m0:
            bounds = np.arange(m0, m1, dtype=np.int64) * 1000
            self._ms_to_idx.extend((self.n_events + np.searchsorted(t, bounds, side="left")).tolist())
        _check_room(self.tmp, events.nbytes)
        with _write_errors(self.tmp):
            for name in EVENT_DTYPE.names:
                self._append(name, events[name])
        self.n_events += n
        self._last_t = int(t[-1])

    def _append(self, name: str, values: np.ndarray) -> None:
        d = self.f["events"][name]
        d.resize((self.n_events + len(values),))
        d[self.n_events:] = values

    # -- metadata and ground truth -------------------------------------------------------
    def set_steps(self, steps) -> None:
        rows = np.array([(s.name, s.t_start_us, s.t_end_us, s.lighting, s.leds or "") for s in steps], dtype=_STEP_DTYPE)
        _check_room(self.tmp, rows.nbytes)
        with _write_errors(self.tmp):
            self.f.create_dataset("steps", data=rows)
            self.f.attrs["lighting"] = json.dumps({s.name: s.lighting for s in steps})

    def set_group(self, group: str, arrays: dict) -> None:
        """Write ``/group/<name>`` datasets (nested names like ``led_world/good`` allowed)."""
        for name, a in arrays.items():
            a = np.asarray(a)
            if a.dtype.kind == "U":
                a = a.astype("S")
            kw = {}
            if a.nbytes > 1 << 16:  # chunk whole rows along the leading (time) axis: fast time slices
                rows = max(1, min(len(a), (1 << 18) // max(1, a[0].nbytes)))
                kw = dict(chunks=(rows,) + a.shape[1:], **_COMPRESSION)
            _check_room(self.tmp, a.nbytes)
            with _write_errors(self.tmp):
                self.f.create_dataset(f"{group}/{name}", data=a, **kw)

    def close(self, duration_us: int) -> Path:
        """Finish the file: complete ``ms_to_idx`` up to the episode end, mark complete, rename."""
        n_ms = int(duration_us // 1000) + 1
        ms = self._ms_to_idx[:n_ms] + [self.n_events] * max(0, n_ms - len(self._ms_to_idx))
        _check_room(self.tmp, 8 * len(ms))
        with _write_errors(self.tmp):
            self.f["events"].create_dataset("ms_to_idx", data=np.asarray(ms, dtype=np.int64))
            self.f.attrs["duration_us"] = int(duration_us)
            self.f.attrs["num_events"] = int(self.n_events)
            self.f.attrs["complete"] = True
            self.f.close()
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Discard the episode: remove ``.tmp``.  HDF5's last writes (on close) go to an anonymous in-memory file,
        so closing cannot fail for want of disk space."""
        try:
            if self.f.id.valid:
                fd = self.f.id.get_vfd_handle()
                discard = os.memfd_create("discarded-episode")
                os.dup2(discard, fd)
                os.close(discard)
                with contextlib.suppress(Exception), _write_errors(self.tmp):
                    self.f.close()
        finally:
            self.tmp.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.abort()
        elif self.f.id.valid:
            self.abort()  # left open without close(): never leave a half file
            raise RuntimeError("EpisodeWriter left without close(duration_us); the episode was discarded")
        return False


class EpisodeFile:
    """Read an episode file lazily: events are sliced by time without loading the whole file."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"no episode file at {self.path}")
        run = run_folder(self.path)
        try:
            self.f = h5py.File(self.path, "r")
        except OSError as e:
            raise ValueError(f"{self.path} cannot be read as an episode file, truncated or damaged ({e}); check the "
                             f"run with `python generate.py verify {run}`") from None
        if not self.f.attrs.get("complete", False):
            self.f.close()
            raise ValueError(f"{self.path} is incomplete (interrupted write); regenerate it, or check the run with "
                             f"`python generate.py verify {run}`")

    # -- metadata -------------------------------------------------------------------------
    @property
    def attrs(self) -> dict:
        out = {}
        for k, v in self.f.attrs.items():
            if isinstance(v, str) and v[:1] in "{[":
                try:
                    v = json.loads(v)
                except json.JSONDecodeError:
                    pass
            out[k] = v
        return out

    @property
    def config(self) -> dict:
        return json.loads(self.f.attrs["config"]) if "config" in self.f.attrs else {}

    @property
    def motion_period_us(self) -> float | None:
        """The arm's motion period (Section II-B), from the rig configuration; None if not recorded."""
        rig = self.config.get("rig", {})
        return float(rig["motion_period_s"]) * 1e6 if "motion_period_s" in rig else None

    @property
    def K(self) -> np.ndarray:
        return self.f["calib/K"][()]

    @property
    def width(self) -> int:
        return int(self.f["calib"].attrs["width"])

    @property
    def height(self) -> int:
        return int(self.f["calib"].attrs["height"])

    @property
    def duration_us(self) -> int:
        return int(self.f.attrs["duration_us"])

    @property
    def num_events(self) -> int:
        return int(self.f["events/t"].shape[0])

    def ms_index(self) -> np.ndarray:
        """(duration_ms + 1,) int64 ``/events/ms_to_idx``: entry i = index of the first event with t >= 1000 i µs."""
        return self.f["events/ms_to_idx"][()]

    def event_count(self, t0_us: int | None = None, t1_us: int | None = None) -> int:
        """Number of events with ``t0_us <= t < t1_us`` (whole stream by default), without reading them."""
        return max(0, self._index(t1_us, self.num_events) - self._index(t0_us, 0))

    @property
    def steps(self) -> list[StepInfo]:
        return [StepInfo(r["name"].decode(), int(r["t_start_us"]), int(r["t_end_us"]), r["lighting"].decode(),
                         r["leds"].decode() or None) for r in self.f["steps"][()]]

    def step(self, name: str) -> StepInfo:
        for s in self.steps:
            if s.name == name:
                return s
        raise KeyError(f"no step {name!r}; steps are {[s.name for s in self.steps]}")

    def gt(self, name: str) -> np.ndarray:
        return self.f[f"gt/{name}"][()]

    def scene(self, name: str) -> np.ndarray:
        return self.f[f"scene/{name}"][()]

    # -- events ---------------------------------------------------------------------------
    def events(self, t0_us: int | None = None, t1_us: int | None = None) -> np.ndarray:
        """Events with ``t0_us <= t < t1_us`` (whole stream by default), as an EVENT_DTYPE array."""
        ev = self.f["events"]
        n = ev["t"].shape[0]
        i0, i1 = self._index(t0_us, 0), self._index(t1_us, n)
        out = np.empty(max(0, i1 - i0), dtype=EVENT_DTYPE)
        if len(out) == 0:
            return empty_events()
        for name in EVENT_DTYPE.names:
            out[name] = ev[name][i0:i1]
        return out

    def _index(self, t_us, default: int) -> int:
        """Index of the first event with t >= t_us, via ms_to_idx then a search inside one millisecond."""
        if t_us is None:
            return default
        ms = self.f["events/ms_to_idx"]
        n = self.f["events/t"].shape[0]
        m = int(t_us // 1000)
        if m < 0:
            return 0
        if m >= ms.shape[0]:
            return n
        lo = int(ms[m])
        hi = int(ms[m + 1]) if m + 1 < ms.shape[0] else n
        if hi <= lo:
            return lo
        return lo + int(np.searchsorted(self.f["events/t"][lo:hi], t_us, side="left"))

    def close(self):
        self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def shown_path(path) -> str:
    """``path`` as a report names it: relative to the working folder when inside it (a report made in one checkout
    reads the same in another), else as given."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def file_sha256(path) -> str:
    """SHA-256 of a file's bytes (the manifest's checksum; the dataset cache's record of its source)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def episode_summary(path) -> dict:
    """What the manifest records of an episode file: ``events``, ``duration_us`` and, per step, its
    ``t_start_us``, ``t_end_us``, ``lighting`` and ``events`` (counted with ``events/ms_to_idx``)."""
    with EpisodeFile(path) as f:
        ms = f.ms_index()
        dur = f.duration_us
        steps = {s.name: {"t_start_us": s.t_start_us, "t_end_us": s.t_end_us, "lighting": s.lighting,
                          "events": int(ms[min(s.t_end_us // 1000, dur // 1000)] - ms[s.t_start_us // 1000])}
                 for s in f.steps}
        return {"events": f.num_events, "duration_us": dur, "steps": steps}


def write_bytes_atomic(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via ``path.tmp`` and a rename: ``path`` is always whole (no ``.tmp`` left on error)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path, text: str) -> Path:
    """:func:`write_bytes_atomic` of UTF-8 text."""
    return write_bytes_atomic(path, text.encode())


def write_json_atomic(path, obj, **dumps_kw) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically; ``dumps_kw`` go to :func:`json.dumps` (``indent=1`` ...)."""
    return write_text_atomic(path, json.dumps(obj, **dumps_kw))


# Camera recordings (AEDAT 2.0/3.1/4, DSEC-style HDF5, .npy, .txt): evgrasp.formats, docs/recordings.md.
from evgrasp.formats import read_recording, write_recording  # noqa: E402

__all__ += ["read_recording", "write_recording"]
