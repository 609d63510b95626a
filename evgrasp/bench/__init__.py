"""Benchmark scripts: ``python -m evgrasp.bench.emulator`` (DVS emulator frames/s and events/s)."""
