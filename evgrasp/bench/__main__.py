"""Every benchmark in one run (``make bench``): each prints its own figures.

    python -m evgrasp.bench
"""
from __future__ import annotations

import argparse
import subprocess
import sys

from evgrasp.cli import run_cli

BENCHES = [
    ("scene rendering and physics", ["-m", "sim.envs.bench"]),
    ("DVS emulator", ["-m", "evgrasp.bench.emulator"]),
    ("recording, end to end", ["-m", "evgrasp.bench.record"]),
    ("temporal sampling against a dense reference", ["-m", "evgrasp.bench.sampling"]),
    ("transition intervals and filters", ["-m", "evgrasp.tracking.bench"]),
    ("encodings", ["-m", "evgrasp.bench.encode"]),
    ("recording formats", ["-m", "evgrasp.bench.formats"]),
]


def main(argv=None) -> int:
    argparse.ArgumentParser(prog="python -m evgrasp.bench", description=__doc__).parse_args(argv)
    failed = 0
    for title, args in BENCHES:
        print(f"\n== {title}: python {' '.join(args)}", flush=True)
        failed += subprocess.call([sys.executable, *args]) != 0
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
