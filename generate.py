#!/usr/bin/env python
"""evgrasp's main job: generate synthetic Event-Stream grasping episodes.

    python generate.py                      # the default small dataset (3 objects) into ./data/
    python generate.py --preset smoke       # one short episode, under a minute
    python generate.py --preset paper       # the paper's 91 objects
    python generate.py verify DIR           # check every file against DIR/manifest.json
    python generate.py reproduce [--quick]  # the whole paper chain: generate, track, annotate, train, evaluate

See docs/cli.md for every option.
"""
from __future__ import annotations

import argparse
import errno
import os
import shlex
import signal
import sys
from pathlib import Path


def _periods(text: str) -> tuple:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--led-periods wants comma-separated microseconds, e.g. 3000,3800,4400,5000; got {text!r}")


def generation_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="generate.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=("default", "smoke", "paper", "detector"), default="default",
                   help="default: 3 objects, full protocol; smoke: 1 object, short motion period; paper: 91 objects; "
                        "detector: the object-only steps only (detector data labelled from ground truth)")
    p.add_argument("--objects", nargs="+", default=None, metavar="N_OR_NAME",
                   help="a count (the first N default objects, spread over families) or object names "
                        "(python -c 'from sim.envs import OBJECT_NAMES; print(OBJECT_NAMES)' lists them)")
    p.add_argument("--out", default="data", help="output folder (episodes/, previews/, manifest.json, README.md)")
    p.add_argument("--seed", type=int, default=0, help="run seed; every random draw of every episode flows from it")
    p.add_argument("--episodes-per-object", type=int, default=1, help="episodes recorded per object")
    p.add_argument("--lighting", choices=("bright", "dark"), default="bright",
                   help="room lighting during the two LED steps (the object-only steps are dark, then bright)")
    p.add_argument("--led-periods", type=_periods, default=None, metavar="US,US,US,US",
                   help="LED blinking periods in microseconds (default 3000,3800,4400,5000, Section III-A)")
    p.add_argument("--mesh-dir", default=None, help="a folder of your own OBJ/STL meshes to use as objects")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", dest="overrides",
                   help="override a rig setting (a sim.envs.RigConfig field), e.g. --set motion_period_s=3.0")
    p.add_argument("--overwrite", action="store_true", help="regenerate episodes that already exist")
    p.add_argument("--no-previews", action="store_true", help="skip the PNG/GIF previews")
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run episodes as Ray tasks: on a local Ray instance, or on the cluster at ADDRESS")
    p.add_argument("--ray-timeout-s", type=_positive, default=30.0, metavar="S",
                   help="give up when the cluster at --ray ADDRESS does not answer within S seconds (default 30)")
    return p


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not 0 < v < float("inf"):
        raise argparse.ArgumentTypeError(f"wants a positive number of seconds, got {text!r}")
    return v


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = "python generate.py " + " ".join(shlex.quote(a) for a in argv)
    # A file-size limit (ulimit -f) must fail the write (EFBIG), not kill the process.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    if argv and argv[0] == "verify":
        return _verify(argv[1:])
    if argv and argv[0] == "reproduce":
        from evgrasp.cli import run_cli
        from evgrasp.reproduce import main as reproduce_main

        return run_cli(reproduce_main, argv[1:])
    args = generation_parser().parse_args(argv)
    # Imported after parsing (measured: evgrasp.generation pulls in sim.envs, ~1.1 s): --help and usage errors
    # answer at once.
    from evgrasp.generation import RunConfig, generate, parse_overrides

    def run():
        cfg = RunConfig(preset=args.preset, objects=tuple(args.objects or ()), seed=args.seed,
                        episodes_per_object=args.episodes_per_object, led_periods_us=args.led_periods,
                        lighting=args.lighting, mesh_dir=args.mesh_dir, previews=not args.no_previews,
                        rig_overrides=parse_overrides(args.overrides))
        return generate(cfg, args.out, overwrite=args.overwrite, workers=args.workers, ray_address=args.ray,
                        ray_connect_timeout_s=args.ray_timeout_s, command=command)

    code, summary = _run_reporting_errors(run, args.out)
    if code == 0:
        where = f"files in {summary['out']}/episodes" + (f", previews in {summary['out']}/previews"
                                                         if summary["previews"] else "")
        print(f"{summary['generated']} episodes generated, {summary['skipped']} already complete; "
              f"{summary['events']:,} events, {summary['sim_s']:.1f} sim s in {summary['wall_s']:.1f} wall s; {where}")
    return code


def _run_reporting_errors(fn, out):
    """Run ``fn()``; return (exit code, its result), with a one-line message on stderr for an error."""
    from evgrasp.distributed import ClusterUnreachableError, WorkerDiedError
    from evgrasp.generation import GenerationError

    try:
        return 0, fn()
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2, None
    except (GenerationError, ClusterUnreachableError, WorkerDiedError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1, None
    except KeyboardInterrupt:
        print("interrupted: complete episodes are kept; rerun the same command to finish the rest", file=sys.stderr)
        return 130, None
    except OSError as e:
        hint = ("raise the limit or choose another --out" if e.errno == errno.EFBIG
                else "free space or choose another --out")
        print(f"error: {e.strerror or e} ({getattr(e, 'filename', '') or out}); {hint}", file=sys.stderr)
        return 1, None


def _verify(argv) -> int:
    p = argparse.ArgumentParser(prog="generate.py verify", description="check a dataset folder against its manifest")
    p.add_argument("dir")
    p.add_argument("--repair", action="store_true",
                   help="regenerate the missing, truncated, corrupted and not yet generated episodes, remove stray "
                        ".tmp files; a damaged manifest.json is rebuilt from the intact episodes")
    args = p.parse_args(argv)
    from evgrasp.generation import (GenerationError, OutputLock, generate, load_manifest, rebuild_manifest,
                                    run_config_from_manifest, verify)

    def check():
        try:
            rep = verify(args.dir)
        except GenerationError:
            if not (args.repair and (Path(args.dir) / "manifest.json").exists()):
                raise
            with OutputLock(args.dir):
                n = rebuild_manifest(args.dir)
            print(f"manifest.json rebuilt from {n} intact episodes; the run's configuration was lost with it: "
                  "rerun the generating command (README.md shows it) to add any missing episodes")
            rep = verify(args.dir)
        for kind in VERIFY_LABELS:
            for item in rep[kind]:
                print(f"{VERIFY_LABELS[kind]}: {item}")
        if rep["writer"]:
            print(f"note: a run ({rep['writer']}) is writing into {args.dir}; its .tmp files are in progress")
        print(", ".join([f"{len(rep['ok'])} ok"] + [f"{len(rep[k])} {VERIFY_LABELS[k]}" for k in VERIFY_LABELS]))
        bad = [e for k in ("missing", "corrupted", "incomplete", "not_generated") for e in rep[k]]
        if (bad or rep["stray_tmp"]) and args.repair:
            for name in rep["stray_tmp"]:
                (Path(args.dir) / "episodes" / name).unlink(missing_ok=True)
            cfg = run_config_from_manifest(load_manifest(args.dir))
            if bad and cfg is None:
                raise GenerationError(f"the run configuration of {args.dir} is unknown; rerun the generating "
                                      "command to regenerate the missing episodes")
            if bad:
                generate(cfg, args.dir, overwrite=True, only=set(bad))
            return _verify([args.dir])
        return 1 if bad or rep["stray_tmp"] else 0

    code, result = _run_reporting_errors(check, args.dir)
    return result if code == 0 else code


VERIFY_LABELS = {"missing": "missing", "corrupted": "corrupted", "incomplete": "incomplete",
                 "not_generated": "not generated", "stray_tmp": "stray .tmp"}


if __name__ == "__main__":
    code = main()
    from evgrasp.io import hdf5_saw_failed_write

    if hdf5_saw_failed_write():  # HDF5 was handed a failed write: its teardown at exit can crash; skip it
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
