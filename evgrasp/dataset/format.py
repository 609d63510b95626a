"""The assembled dataset's files: the one module that knows their layout (documented in docs/format.md).

``DIR/dataset.h5`` (frames and grasp labels, :class:`DatasetWriter` / :class:`DatasetFile`), ``DIR/splits.json``
(:func:`write_splits` / :func:`read_splits`) and the build's per-episode caches ``DIR/cache/<episode id>.h5``
(:func:`write_cache` / :class:`CacheFile`).  Also the one definition of a frame's positive grasps
(:func:`positive_corners`).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from evgrasp.encode import MERGED
from evgrasp.io import write_json_atomic

__all__ = ["FORMAT_VERSION", "SOURCES", "LIGHTING_CODE", "positive_corners", "DatasetWriter", "write_dataset",
           "DatasetFile", "dataset_path", "write_splits", "read_splits", "write_cache", "CacheFile"]

FORMAT_VERSION = 1
SOURCES = ("tracked", "gt")
LIGHTING_CODE = {"bright": 1, "dark": 0}
_FRAME_CHUNKS = dict(compression="gzip", compression_opts=4, shuffle=True)
_FRAME_FIELDS = (("t0_us", np.int64), ("t1_us", np.int64), ("episode", np.int32), ("object", np.int32),
                 ("lighting", np.uint8))
_COPY_BLOCK = 256  # frames per copy: bounded memory, and the slab size of :meth:`DatasetFile.frames`


def _frame_layout(shape) -> dict:
    """create_dataset options of stored merged frames (N, H, W, C): one compressed chunk per frame, the same in the
    build caches and in ``dataset.h5``, so that assembly copies the compressed chunks (:func:`_copy_frames`)."""
    return dict(chunks=(1,) + tuple(int(s) for s in shape[1:]), **_FRAME_CHUNKS) if shape[0] else {}


def _copy_frames(dst, i0: int, src) -> None:
    """dst[i0:i0 + len(src)] = src.  An h5py dataset of the same chunks and filters (a cache written by this
    version) is copied chunk by chunk still compressed: the bytes a recompression would give (the same zlib, level
    and shuffle), without it.  Anything else (an array, an older cache) is written in blocks of _COPY_BLOCK."""
    n = len(src)
    raw = (isinstance(src, h5py.Dataset) and src.chunks == dst.chunks and src.dtype == dst.dtype
           and (src.compression, src.compression_opts, src.shuffle, src.fletcher32, src.scaleoffset)
           == (dst.compression, dst.compression_opts, dst.shuffle, dst.fletcher32, dst.scaleoffset))
    if raw:
        rest = (0,) * (len(src.shape) - 1)
        for j in range(n):
            mask, chunk = src.id.read_direct_chunk((j,) + rest)
            dst.id.write_direct_chunk((i0 + j,) + rest, chunk, mask)
        return
    for j in range(0, n, _COPY_BLOCK):
        dst[i0 + j:i0 + min(n, j + _COPY_BLOCK)] = src[j:j + _COPY_BLOCK]


def positive_corners(good, multi, multi_good, max_multi: int | None = None) -> np.ndarray:
    """The positive (good) grasps of one frame: (G', 4, 2) float64 = ``multi[multi_good]`` followed by the single
    ``good`` grasp, rows with a NaN corner dropped.

    good (4, 2), multi (G, 4, 2), multi_good (G,) bool: one frame's ``/grasps/<source>/...`` rows.  These are the
    detector's training targets and the evaluation's ground truth (Section VI-B).
    max_multi: keep only the first ``max_multi`` good multi-grasp slots (the label density; the slots are the
    object's grasps, best first, the same in every frame of it); None keeps them all.
    """
    mg = np.asarray(multi_good, bool)
    if max_multi is not None:
        mg = mg & (np.cumsum(mg) <= int(max_multi))
    parts = [np.asarray(multi, np.float64)[mg].reshape(-1, 4, 2),
             np.asarray(good, np.float64).reshape(-1, 4, 2)]
    c = np.concatenate(parts, axis=0)
    return c[np.all(np.isfinite(c), axis=(1, 2))]


def dataset_path(directory) -> Path:
    """``DIR/dataset.h5`` (a path to the file itself is taken as is)."""
    p = Path(directory)
    return p / "dataset.h5" if p.is_dir() else p


def _check_sources(sources) -> tuple:
    """The label sources to write, in the order of :data:`SOURCES`; at least one."""
    sources = tuple(sources)
    bad = [s for s in sources if s not in SOURCES]
    if bad or not sources:
        raise ValueError(f"label sources must be a non-empty subset of {SOURCES}, got {sources}")
    return tuple(s for s in SOURCES if s in sources)


def _check_channels(channels) -> tuple:
    """The merged frame's channel names: a non-empty tuple of distinct strings."""
    ch = (channels,) if isinstance(channels, str) else tuple(str(c) for c in channels)
    if not ch or len(set(ch)) != len(ch):
        raise ValueError(f"channels must be distinct encoding names, got {channels!r}")
    return ch


def _names(d) -> tuple:
    return tuple(s.decode() if isinstance(s, bytes) else str(s) for s in d[()])


# ----------------------------------------------------------------------------- dataset.h5: writing

class DatasetWriter:
    """Writes ``DIR/dataset.h5`` (via ``dataset.h5.tmp``, renamed by :meth:`close`) block by block.

    n_frames N, height H, width W of the merged frames, channels: their C encodings' names in order (default
    :data:`evgrasp.encode.MERGED`; stored as the ``channels`` attribute when they differ from it), max_grasps G;
    episodes (E,) ids, objects (O,) names; attrs: the root attributes after ``format_version`` (in this order); sources: the label sources
    written, a subset of :data:`SOURCES` in that order (a recording without ground truth has ``("tracked",)``).
    Use as a context manager: on an exception the temporary file is removed.
    """

    def __init__(self, directory, *, n_frames: int, height: int, width: int, max_grasps: int, episodes, objects,
                 attrs: dict, channels=MERGED, sources=SOURCES):
        self.sources = _check_sources(sources)
        self.channels = _check_channels(channels)
        self.path = Path(directory) / "dataset.h5"
        self.tmp = self.path.with_name("dataset.h5.tmp")
        N, H, W, C = int(n_frames), int(height), int(width), len(self.channels)
        self.f = f = h5py.File(self.tmp, "w")
        f.attrs["format_version"] = FORMAT_VERSION
        for k, v in attrs.items():
            f.attrs[k] = v
        if self.channels != MERGED:  # absent: the default composition (files written before the attribute existed)
            f.attrs["channels"] = np.array(self.channels, dtype=h5py.string_dtype())
        str_dt = h5py.string_dtype()
        f.create_dataset("episodes", data=np.array(list(episodes), dtype=object), dtype=str_dt)
        f.create_dataset("objects", data=np.array(list(objects), dtype=object), dtype=str_dt)
        fr = f.create_group("frames")
        fr.create_dataset("merged", shape=(N, H, W, C), dtype=np.uint8, **_frame_layout((N, H, W, C)))
        for name, dt in _FRAME_FIELDS:
            fr.create_dataset(name, shape=(N,), dtype=dt)
        for src in self.sources:
            g = f.create_group(f"grasps/{src}")
            g.create_dataset("good", shape=(N, 4, 2), dtype=np.float32)
            g.create_dataset("bad", shape=(N, 4, 2), dtype=np.float32)
            g.create_dataset("multi", shape=(N, int(max_grasps), 4, 2), dtype=np.float32, fillvalue=np.nan)
            g.create_dataset("multi_good", shape=(N, int(max_grasps)), dtype=bool, fillvalue=False)

    def put(self, i0: int, merged, frames: dict, grasps: dict) -> None:
        """Write frames [i0, i0 + n).  merged: (n, H, W, C) uint8, any sliceable (an open cache's dataset is
        copied chunk by chunk, :func:`_copy_frames`); frames: {t0_us, t1_us, lighting, episode, object} (n,)
        arrays or scalars;
        grasps: {"<source>/<good|bad|multi|multi_good>": array} for each written source, multi (n, G_e <= G, 4, 2)."""
        fr = self.f["frames"]
        n = len(merged)
        sl = slice(i0, i0 + n)
        _copy_frames(fr["merged"], i0, merged)
        for name in ("t0_us", "t1_us", "lighting", "episode", "object"):
            fr[name][sl] = frames[name]
        for src in self.sources:
            g = self.f[f"grasps/{src}"]
            for name in ("good", "bad"):
                g[name][sl] = grasps[f"{src}/{name}"]
            m = np.asarray(grasps[f"{src}/multi"])
            g["multi"][sl, :m.shape[1]] = m
            g["multi_good"][sl, :m.shape[1]] = grasps[f"{src}/multi_good"]

    def close(self) -> Path:
        """Finish: rename the complete file to ``dataset.h5``; returns its path."""
        self.f.close()
        os.replace(self.tmp, self.path)
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:  # a failed write leaves no file behind
            if self.f.id.valid:
                self.f.close()
            self.tmp.unlink(missing_ok=True)
        return False


def write_dataset(directory, merged, frames: dict, grasps: dict, *, episodes, objects, attrs: dict | None = None,
                  channels=MERGED, sources=SOURCES) -> Path:
    """Write a whole ``DIR/dataset.h5`` from arrays in memory (the same layout as a build); returns its path.

    merged (N, H, W, C) uint8 with C = len(channels); frames, grasps, channels, sources as :class:`DatasetWriter`,
    for all N frames.
    """
    sources, channels = _check_sources(sources), _check_channels(channels)
    merged = np.asarray(merged, np.uint8)
    N, H, W, C = merged.shape
    if C != len(channels):
        raise ValueError(f"merged frames have {C} channels but {len(channels)} channel names were given {channels}")
    G = max(np.asarray(grasps[f"{s}/multi"]).shape[1] for s in sources)
    Path(directory).mkdir(parents=True, exist_ok=True)
    with DatasetWriter(directory, n_frames=N, height=H, width=W, max_grasps=G, episodes=episodes, objects=objects,
                       attrs=attrs or {}, channels=channels, sources=sources) as w:
        w.put(0, merged, frames, grasps)
        return w.close()


# ----------------------------------------------------------------------------- dataset.h5: reading

class DatasetFile:
    """Reads ``DIR/dataset.h5`` (or the file itself); the ``format_version`` is checked on opening.

    Whole per-frame arrays are read on demand (:meth:`frame_field`, :meth:`grasps`); frames by index
    (:meth:`frame`, :meth:`frames`).  The file stays open until :meth:`close` (a context manager too); a pickled
    reader (a torch ``DataLoader`` worker) reopens it on first use.
    """

    def __init__(self, path):
        self.path = dataset_path(path)
        if not self.path.exists():
            raise ValueError(f"{self.path} not found; pass a dataset folder written by "
                             "`python -m evgrasp.dataset build`")
        self._f = None
        v = self._file().attrs.get("format_version")
        if v is None or int(v) != FORMAT_VERSION:
            self.close()
            raise ValueError(f"{self.path} has dataset format version {v}, this evgrasp reads version "
                             f"{FORMAT_VERSION}; rebuild it with `python -m evgrasp.dataset build ... --overwrite`")

    def _file(self) -> h5py.File:
        if self._f is None:
            try:
                self._f = h5py.File(self.path, "r")
            except OSError as e:  # h5py's "file signature not found" and the like: not an HDF5 file
                if isinstance(e, (FileNotFoundError, PermissionError, IsADirectoryError)):
                    raise
                raise ValueError(f"{self.path} is not a readable HDF5 dataset ({e}); pass a dataset folder written "
                                 "by `python -m evgrasp.dataset build`") from None
        return self._f

    @property
    def attrs(self) -> dict:
        return dict(self._file().attrs)

    @property
    def n_frames(self) -> int:
        return int(self._file()["frames/merged"].shape[0])

    @property
    def height(self) -> int:
        return int(self._file()["frames/merged"].shape[1])

    @property
    def width(self) -> int:
        return int(self._file()["frames/merged"].shape[2])

    @property
    def frame_shape(self) -> tuple:
        """(H, W, C) of a merged frame."""
        return tuple(int(n) for n in self._file()["frames/merged"].shape[1:])

    @property
    def channels(self) -> tuple:
        """The merged frame's channels, in order: encoding names (:data:`evgrasp.encode.ENCODINGS`)."""
        ch = self._file().attrs.get("channels")
        return MERGED if ch is None else tuple(c.decode() if isinstance(c, bytes) else str(c) for c in ch)

    @property
    def episodes(self) -> tuple:
        return _names(self._file()["episodes"])

    @property
    def objects(self) -> tuple:
        return _names(self._file()["objects"])

    @property
    def sources(self) -> tuple:
        return tuple(s for s in SOURCES if f"grasps/{s}" in self._file())

    def frame_field(self, name: str) -> np.ndarray:
        """(N,) ``/frames/<name>``: t0_us, t1_us, episode, object or lighting."""
        return self._file()[f"frames/{name}"][()]

    def grasps(self, source: str, name: str, index=None) -> np.ndarray:
        """``/grasps/<source>/<name>`` (good, bad, multi, multi_good): all frames, or frame(s) ``index``."""
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        if source not in self.sources:
            raise ValueError(f"{self.path} has no {source!r} labels (it has {', '.join(self.sources) or 'none'}); "
                             "ask for a source it has")
        d = self._file()[f"grasps/{source}/{name}"]
        return d[()] if index is None else d[index]

    def frame(self, j: int) -> np.ndarray:
        """(H, W, C) uint8 merged frame j, channels :attr:`channels`."""
        return self._file()["frames/merged"][int(j)]

    def frames(self, indices) -> np.ndarray:
        """(K, H, W, C) uint8 merged frames for ``indices`` (any order, repeats allowed)."""
        idx = np.asarray(indices, dtype=np.int64)
        d = self._file()["frames/merged"]
        out = np.empty((len(idx),) + d.shape[1:], np.uint8)
        # Slab reads of the blocks that hold any wanted frame: much faster than fancy indexing on per-frame
        # chunks, and never more than one pass over the file.
        b_ = _COPY_BLOCK
        for b in np.unique(idx // b_):
            want = np.flatnonzero(idx // b_ == b)
            slab = d[int(b * b_):int(min((b + 1) * b_, d.shape[0]))]
            out[want] = slab[idx[want] - b * b_]
        return out

    def positives(self, source: str, indices=None, max_multi: int | None = None) -> list:
        """[(G_i, 4, 2) float64] :func:`positive_corners` of the frames ``indices`` (default all), with at most
        ``max_multi`` good multi-grasps each (None: all)."""
        good, multi, mg = (self.grasps(source, n) for n in ("good", "multi", "multi_good"))
        idx = np.arange(len(good)) if indices is None else np.asarray(indices, dtype=np.int64)
        return [positive_corners(good[i], multi[i], mg[i], max_multi) for i in idx]

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_f"] = None
        return d


# ----------------------------------------------------------------------------- splits.json

def write_splits(directory, splits: dict) -> Path:
    """``DIR/splits.json`` (temporary name + rename)."""
    return write_json_atomic(Path(directory) / "splits.json", splits)


def read_splits(directory) -> dict:
    """``DIR/splits.json``: {"seed", "image_wise": {"k", "folds"}, "object_wise": {"k", "folds", ...}}."""
    p = Path(directory) / "splits.json"
    if not p.exists():
        raise ValueError(f"{p} not found; the dataset folder needs its splits.json "
                         "(`python -m evgrasp.dataset build` writes it)")
    return json.loads(p.read_text())


# ----------------------------------------------------------------------------- build caches

def write_cache(path, res: dict, attrs: dict) -> None:
    """One episode's build result: arrays of ``res`` as datasets (``frames/merged`` compressed), its other
    values and then ``attrs`` as attributes, ``complete`` last; written to ``path.tmp`` and renamed."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        for k, v in res.items():
            if isinstance(v, np.ndarray):
                kw = _frame_layout(v.shape) if k == "frames/merged" and v.size else {}
                f.create_dataset(k, data=v, **kw)
            else:
                f.attrs[k] = v
        for k, v in attrs.items():
            f.attrs[k] = v
        f.attrs["complete"] = True
    os.replace(tmp, path)


class CacheFile:
    """Reads a build cache (a context manager): ``.attrs``, ``[name]`` -> array, ``.dataset(name)`` -> lazy,
    ``.shape(name)``.  A file that does not open raises OSError."""

    def __init__(self, path):
        self.path = Path(path)
        self._f = h5py.File(self.path, "r")

    @property
    def attrs(self) -> dict:
        return dict(self._f.attrs)

    def __getitem__(self, name: str) -> np.ndarray:
        return self._f[name][()]

    def dataset(self, name: str):
        """The stored array ``name`` unread: slicing it reads the slice."""
        return self._f[name]

    def shape(self, name: str) -> tuple:
        return tuple(self._f[name].shape)

    def close(self) -> None:
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
