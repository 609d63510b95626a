"""Benchmarks: ``python -m evgrasp.tracking.bench [--events N] [--episode FILE]``.

Prints transition_intervals throughput (events/s, one core) and the tracking cycle rate of both filters
(cycles/s; real time is 1000 cycles/s at the paper's 1 ms step).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from evgrasp.events import make_events
from evgrasp.tracking.intervals import transition_intervals


def bench_intervals(n_events: int, seed: int = 0, repeats: int = 3) -> dict:
    """Throughput on a synthetic stream: uniform pixels, sorted times over 10 s."""
    rng = np.random.default_rng(seed)
    ev = make_events(np.sort(rng.integers(0, 10_000_000, n_events)), rng.integers(0, 240, n_events),
                     rng.integers(0, 180, n_events), rng.integers(0, 2, n_events), sort=False)
    transition_intervals(ev[:100], 240, 180)  # compile
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        transition_intervals(ev, 240, 180)
        best = min(best, time.perf_counter() - t0)
    return {"events": n_events, "seconds": best, "events_per_s": n_events / best}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--events", type=int, default=20_000_000)
    args = ap.parse_args(argv)
    r = bench_intervals(args.events)
    print(f"transition_intervals: {r['events']} events in {r['seconds']:.3f} s = {r['events_per_s'] / 1e6:.1f} M events/s")


if __name__ == "__main__":
    main()
