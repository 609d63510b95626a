"""AEDAT 4 (DV), through iniVation's ``dv-processing`` (optional extra ``evgrasp[formats]``).

dv-processing is a compiled package with wheels for CPython on Linux, macOS and Windows; it stays optional so
that evgrasp installs where no wheel exists. DV uses the top-left origin and µs timestamps, as evgrasp.

File layout (checked here, for the byte offset of damage): ``#!AER-DAT4.0\\r\\n``, int32 header size, the header
(a FlatBuffer ``IOHE``: compression, dataTablePosition, infoNode), then packets of (int32 stream id, int32 size,
size bytes) up to the data table at dataTablePosition. dv-processing 2.1 loops forever on some damaged packets
and data tables, so it decodes in a child process (``python -m evgrasp.formats.aedat4_child``) that streams the events
back and is stopped when it makes no progress for ``timeout_s``.
"""
from __future__ import annotations

import os
import select
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

from evgrasp.events import EVENT_DTYPE
from evgrasp.formats.common import RecordingError, RecordingReader, check_order, check_sensor, write_atomic

__all__ = ["MAGIC", "available", "table_position", "check_structure", "open_aedat4", "write_aedat4"]

MAGIC = b"#!AER-DAT4.0\r\n"
_BATCH = 1 << 18  # events per written packet
_END, _ERROR = -1, -2  # frame codes of the child's stream
_TIMEOUT_S = 30.0  # no event batch for this long: the decoder is stuck


def available() -> bool:
    try:
        import dv_processing  # noqa: F401
    except ImportError:
        return False
    return True


def _dv():
    try:
        import dv_processing as dv
    except ImportError:
        raise ImportError("AEDAT 4 needs iniVation's dv-processing: pip install 'evgrasp[formats]'"
                          " (or pip install dv-processing)") from None
    return dv


def table_position(path) -> tuple[int, int]:
    """(offset of the first packet, dataTablePosition or -1) from the file header's FlatBuffer."""
    with open(path, "rb") as f:
        head = f.read(len(MAGIC) + 4)
        if head[:len(MAGIC)] != MAGIC:
            raise RecordingError(path, "byte 0", f"not an AEDAT 4 file (expected {MAGIC!r})",
                                 "pick the reader by the file's real format")
        size = int.from_bytes(head[len(MAGIC):], "little", signed=True) if len(head) == len(MAGIC) + 4 else -1
        buf = f.read(max(size, 0))
    first = len(MAGIC) + 4 + size
    try:
        if size < 8 or len(buf) != size or buf[4:8] != b"IOHE":
            raise ValueError
        root = struct.unpack_from("<I", buf, 0)[0]
        vt = root - struct.unpack_from("<i", buf, root)[0]
        n_fields = (struct.unpack_from("<H", buf, vt)[0] - 4) // 2
        off = struct.unpack_from("<H", buf, vt + 4 + 2)[0] if n_fields > 1 else 0  # field 1: dataTablePosition
        table = struct.unpack_from("<q", buf, root + off)[0] if off else -1
    except (ValueError, struct.error):
        raise RecordingError(path, f"byte {len(MAGIC)}", "truncated or corrupt file header",
                             "re-record or re-export the file") from None
    return first, int(table)


def check_structure(path) -> None:
    """Walk the packet headers up to the data table; raise RecordingError at the first that does not fit."""
    first, table = table_position(path)
    end = os.path.getsize(path)
    stop = table if 0 < table <= end else end
    if table > end:
        raise RecordingError(path, f"byte {end}", f"truncated: the data table should start at byte {table}",
                             "re-export the file")
    pos = first
    with open(path, "rb") as f:
        while pos < stop:
            f.seek(pos)
            head = f.read(8)
            size = int.from_bytes(head[4:8], "little", signed=True) if len(head) == 8 else -1
            if size < 0 or pos + 8 + size > stop:
                raise RecordingError(path, f"byte {pos}", "truncated or corrupt packet", "re-export or cut the file there")
            pos += 8 + size


# -- the decoding child: frames on stdout, int64 code (>= 0: that many events follow) ---------------------------------
def _child(path: str, t0_us: int | None, t1_us: int | None) -> None:
    out = sys.stdout.buffer

    def frame(code: int, payload: bytes = b"") -> None:
        out.write(struct.pack("<q", code) + payload)
        out.flush()

    try:
        dv = _dv()
        rec = dv.io.MonoCameraRecording(path)
        if not rec.isEventStreamAvailable():
            raise ValueError("no event stream (record the DVS events, not only frames)")
        w, h = rec.getEventResolution()
        out.write(struct.pack("<ii", int(w), int(h)))
        while True:
            batch = rec.getNextEventBatch()
            if batch is None:
                break
            a = batch.numpy()
            if len(a) == 0 or (t0_us is not None and a["timestamp"][-1] < t0_us):
                continue
            ev = np.empty(len(a), EVENT_DTYPE)
            ev["t"], ev["x"], ev["y"], ev["p"] = a["timestamp"], a["x"], a["y"], a["polarity"]
            frame(len(ev), ev.tobytes())
            if t1_us is not None and ev["t"][-1] >= t1_us:
                break
        frame(_END)
    except Exception as e:  # everything goes to the parent, as a message
        msg = f"{type(e).__name__}: {e}".encode()
        frame(_ERROR, struct.pack("<q", len(msg)) + msg)


class _Child:
    """The decoding child process and its stream; reads raise TimeoutError when it stalls."""

    def __init__(self, path, t0_us, t1_us, timeout_s):
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])  # evgrasp's folder: the child imports evgrasp
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        args = [sys.executable, "-m", "evgrasp.formats.aedat4_child", str(path), str(t0_us), str(t1_us)]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
        self.fd, self.timeout_s = self.proc.stdout.fileno(), timeout_s

    def read(self, n: int) -> bytes:
        parts, left = [], n
        while left:
            ready, _, _ = select.select([self.fd], [], [], self.timeout_s)
            if not ready:
                raise TimeoutError
            chunk = os.read(self.fd, min(left, 1 << 22))
            if not chunk:
                raise EOFError
            parts.append(chunk)
            left -= len(chunk)
        return b"".join(parts)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.proc.stdout.close()


def _stream(path, t0_us=None, t1_us=None, timeout_s=_TIMEOUT_S):
    """Yield (width, height) first, then event batches, from a decoding child."""
    child = _Child(path, t0_us, t1_us, timeout_s)
    n_done, last_t = 0, None
    try:
        try:
            yield struct.unpack("<ii", child.read(8))
            while True:
                code = struct.unpack("<q", child.read(8))[0]
                if code == _END:
                    return
                if code == _ERROR:
                    msg = child.read(struct.unpack("<q", child.read(8))[0]).decode(errors="replace")
                    check_structure(path)
                    raise RecordingError(path, f"event {n_done}", f"dv-processing cannot decode it ({msg})",
                                         "re-export or cut the file there")
                ev = np.frombuffer(child.read(code * EVENT_DTYPE.itemsize), EVENT_DTYPE).copy()
                n_done += len(ev)
                last_t = int(ev["t"][-1])
                yield ev
        except (TimeoutError, EOFError) as e:
            check_structure(path)
            what = "stalled" if isinstance(e, TimeoutError) else "stopped"
            where = "the file header" if last_t is None else f"event {n_done} (t = {last_t} µs)"
            raise RecordingError(path, where, f"dv-processing {what} decoding it (a damaged packet or data table)",
                                 "re-export or cut the file there") from None
    finally:
        child.close()


def open_aedat4(path, width: int | None = None, height: int | None = None,
                timeout_s: float = _TIMEOUT_S) -> RecordingReader:
    _dv()
    path = Path(path)
    check_structure(path)  # damage in the packet framing: an error with its byte offset, before decoding
    if width is not None and height is not None:
        w, h = int(width), int(height)
    else:
        probe = _stream(path, timeout_s=timeout_s)
        try:
            w, h = next(probe)
        finally:
            probe.close()
    reader = RecordingReader(path, "aedat4", w, h, None)

    def chunks(t0_us=None, t1_us=None):
        last_t = np.iinfo(np.int64).min
        stream = _stream(path, t0_us, t1_us, timeout_s)
        next(stream)
        for ev in stream:
            check_order(ev["t"], last_t, path, lambda i: f"event {i} of the batch from {int(ev['t'][0])} µs")
            last_t = int(ev["t"][-1])
            yield ev

    reader.chunks = chunks
    return reader


def write_aedat4(path, events, width: int, height: int, overwrite: bool = False) -> Path:
    """Write an AEDAT 4 file with one event stream (LZ4-compressed packets of up to 2^18 events)."""
    dv = _dv()
    events = check_sensor(events, width, height)
    name = "DAVIS240C" if (width, height) == (240, 180) else "evgrasp"

    def write(tmp):
        writer = dv.io.MonoCameraWriter(str(tmp), dv.io.MonoCameraWriter.EventOnlyConfig(name, (int(width), int(height))))
        for i0 in range(0, len(events), _BATCH):
            store = dv.EventStore()
            push = store.push_back
            part = events[i0:i0 + _BATCH]
            for t, x, y, p in zip(part["t"].tolist(), part["x"].tolist(), part["y"].tolist(), part["p"].tolist()):
                push(t, x, y, bool(p))
            writer.writeEvents(store)
        del writer  # closes the file (writes the data table)

    return write_atomic(path, write, overwrite)
