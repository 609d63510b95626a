"""The AEDAT 4 reader's child process (evgrasp.formats.aedat4): ``python -m evgrasp.formats.aedat4_child PATH T0 T1``
decodes PATH and streams its events to stdout.  A module of its own that nothing imports, so that ``-m`` runs it
once (evgrasp.formats imports aedat4 itself).
"""
import sys

from evgrasp.formats.aedat4 import _child

if __name__ == "__main__":
    if len(sys.argv) != 4 or not all(a == "None" or a.lstrip("-").isdigit() for a in sys.argv[2:4]):
        print("error: python -m evgrasp.formats.aedat4_child is the AEDAT 4 reader's child process, not a command; "
              "read a recording with evgrasp.io.read_recording, or run python -m evgrasp.formats.chain on it "
              "(docs/recordings.md)", file=sys.stderr)
        raise SystemExit(2)
    _child(sys.argv[1], *(None if a == "None" else int(a) for a in sys.argv[2:4]))
