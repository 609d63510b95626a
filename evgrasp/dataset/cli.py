"""``python -m evgrasp.dataset build|validate|figures`` (docs/cli.md)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from evgrasp.cli import USER_ERRORS, check_output_file
from evgrasp.encode import MERGED
from evgrasp.tracking.filters import METHODS

from .chain import DatasetParams

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m evgrasp.dataset",
                                 description="The assembled training dataset (Section IV): event frames + grasp "
                                             "annotations + splits.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="build DIR/dataset.h5 and DIR/splits.json from episode files")
    b.add_argument("episodes_dir", help="a folder of episode files (or a generate.py output folder)")
    b.add_argument("out_dir")
    b.add_argument("--window-ms", type=float, default=20.0, help="frame window and stride, ms (default 20)")
    b.add_argument("--track-method", choices=tuple(METHODS), default=DatasetParams.track_method,
                   help="the LED tracker (evgrasp.tracking.filters.METHODS; default smp-map, the paper's SMP with "
                        "eq. (10) from the evidence map; smp: its particle reading)")
    b.add_argument("--channels", default=",".join(MERGED),
                   help=f"the merged frame's encodings, in order (default {','.join(MERGED)})")
    b.add_argument("--k-folds", type=int, default=5)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--overwrite", action="store_true", help="discard caches and rebuild everything")
    b.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    b.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="process episodes as Ray tasks: on a local Ray instance, or on the cluster at ADDRESS")
    fg = sub.add_parser("figures", help="annotation figures (as Figs. 13-14) and the encodings strip")
    fg.add_argument("dataset_dir")
    fg.add_argument("--out", default=None, help="output folder (default DATASET_DIR/figures)")
    fg.add_argument("--objects", type=int, default=4, help="how many objects (episodes) to show")
    va = sub.add_parser("validate", help="annotation error of tracked vs ground truth, from the build caches")
    va.add_argument("dataset_dir")
    va.add_argument("--json", default=None, help="write the figures to this JSON file")
    return ap


def main(argv=None) -> int:
    from evgrasp.distributed import ClusterUnreachableError, WorkerDiedError

    a = _parser().parse_args(argv)
    try:
        if a.cmd == "build":
            from .builder import build
            from .format import DatasetFile

            p = DatasetParams(window_ms=a.window_ms, stride_ms=a.window_ms, track_method=a.track_method,
                              k_folds=a.k_folds, channels=tuple(c.strip() for c in a.channels.split(",")))
            path = build(a.episodes_dir, a.out_dir, p, seed=a.seed, overwrite=a.overwrite, workers=a.workers,
                         ray_address=a.ray)
            with DatasetFile(path) as f:
                print(f"{path}: {f.n_frames} frames, {len(f.episodes)} episodes, {len(f.objects)} objects")
        elif a.cmd == "figures":
            from .figures import write_figures

            if a.objects < 1:
                raise ValueError(f"--objects must be at least 1, got {a.objects}")
            for p in write_figures(a.dataset_dir, a.out, a.objects):
                print(p)
        elif a.cmd == "validate":
            from .validate import annotation_errors

            check_output_file(a.json, "--json")
            res = annotation_errors(a.dataset_dir)
            print(json.dumps(res, indent=1))
            if a.json:
                write_json_atomic(Path(a.json), res, indent=1)
    except USER_ERRORS as e:  # a bad argument or input
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (ClusterUnreachableError, WorkerDiedError) as e:  # a run that cannot go on
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted: finished episodes are kept in the cache; rerun the same command to finish the rest",
              file=sys.stderr)
        return 130
    return 0
