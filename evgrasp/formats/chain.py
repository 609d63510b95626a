"""The annotation chain on a recording of one's own four-LED rig (Sections II-IV), without ground truth.

    python -m evgrasp.formats.chain RECORDING --steps steps.json --out DIR
        [--periods 3000,3800,4400,5000] [--motion-period-ms 2000] [--grasps grasps.json] [--object NAME]
        [--width W --height H] [--seed 0] [--overwrite]

RECORDING: any format :func:`evgrasp.formats.read_recording` reads. ``steps.json`` (as written by
``python -m evgrasp.formats.export`` for twin episodes)::

    {"led_periods_us": [3000, 3800, 4400, 5000], "motion_period_us": 2000000,
     "steps": [{"name": "led_good", "t_start_us": 0, "t_end_us": 10000000}, {"name": "led_bad", ...},
               {"name": "object_dark", ...}, {"name": "object_bright", ...}]}

A step named ``led_good`` / ``led_bad`` (or with ``"leds": "good"|"bad"``) shows that LED layout; the others are
object-only steps, whose lighting is ``"lighting"`` or, by default, dark when the name says so. ``grasps.json``
(optional, the paper's manual annotation of one frame): ``{"t_us": T, "corners": [[[x, y] x 4] x G],
"good": [true, ...]}``, pixels at time T of an object-only step, LED order; without it the dataset has the
single good and bad grasps only.

Writes DIR/tracks.h5 (1 kHz tracks of every LED step), DIR/trails.png, DIR/annotations.h5 (per 1 ms cycle of the
object-only steps: the eight LEDs, the single and multi-grasp rectangles), DIR/dataset/ (dataset.h5 and
splits.json in the layout of docs/format.md, labels under ``grasps/tracked`` only: there is no ground truth),
and DIR/summary.json. Every file is written under a temporary name and renamed.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import h5py
import numpy as np

from evgrasp.annotate import (apply_homography, drop_merged, homographies, parallelogram_to_rectangle,
                              propagation_std, register_points, smooth_tracks)
from evgrasp.dataset import DatasetParams, make_splits, sync_times, write_dataset, write_splits
from evgrasp.dataset.chain import recover_leds, window_cycles
from evgrasp.encode import merged_windows, window_starts
from evgrasp.formats import open_recording
from evgrasp.formats.common import write_atomic
from evgrasp.io import StepInfo
from evgrasp.seeding import identity_seed
from evgrasp.timebase import nearest_index, nearest_values
from evgrasp.tracking import TrackerParams, aligned_windows, run_tracker

__all__ = ["Protocol", "load_protocol", "load_grasps", "track_led_steps", "annotate_step", "run_chain", "main"]

_LIGHTING = {"bright": 1, "dark": 0}  # /frames/lighting codes (docs/format.md)


@dataclasses.dataclass(frozen=True)
class Protocol:
    """The recording's four-step protocol (Section II-B): LED periods (µs, LEDs 1-4), motion period, steps."""

    led_periods_us: tuple
    motion_period_us: float
    steps: tuple

    def __post_init__(self):
        if len(self.led_periods_us) < 1 or any(p <= 0 for p in self.led_periods_us) or \
                len(set(self.led_periods_us)) != len(self.led_periods_us):
            raise ValueError(f"LED periods must be distinct positive µs, got {list(self.led_periods_us)}")
        if not self.motion_period_us > 0:
            raise ValueError("the motion period is needed for the synchronisation (eq. 1): give motion_period_us "
                             "in the steps file or --motion-period-ms")
        layouts = sorted(s.leds for s in self.steps if s.leds)
        if layouts != ["bad", "good"] or not any(s.leds is None for s in self.steps):
            raise ValueError("the steps must be one LED-good step, one LED-bad step and at least one object-only "
                             f"step; got {[(s.name, s.leds) for s in self.steps]}")
        for a, b in zip(self.steps, self.steps[1:]):
            if not (a.t_start_us < a.t_end_us <= b.t_start_us):
                raise ValueError(f"steps must be in time order and not overlap: {a.name} [{a.t_start_us}, "
                                 f"{a.t_end_us}) then {b.name} [{b.t_start_us}, {b.t_end_us})")


def load_protocol(path, periods_us=None, motion_period_us=None) -> Protocol:
    """Read a steps file; ``periods_us`` / ``motion_period_us`` override its values."""
    try:
        doc = json.loads(Path(path).read_text())
        steps = []
        for s in doc["steps"]:
            name = str(s["name"])
            leds = s.get("leds", {"led_good": "good", "led_bad": "bad"}.get(name))
            lighting = s.get("lighting", "dark" if "dark" in name else "bright")
            if lighting not in _LIGHTING:
                raise ValueError(f"step {name}: lighting must be 'bright' or 'dark', got {lighting!r}")
            steps.append(StepInfo(name, int(s["t_start_us"]), int(s["t_end_us"]), lighting, leds or None))
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a steps file ({type(e).__name__}: {e}); see docs/recordings.md") from None
    periods = periods_us if periods_us is not None else doc.get("led_periods_us")
    if periods is None:
        raise ValueError(f"{path} has no led_periods_us; pass --periods")
    T = motion_period_us if motion_period_us is not None else doc.get("motion_period_us", 0)
    return Protocol(tuple(int(p) for p in periods), float(T), tuple(steps))


def load_grasps(path) -> dict:
    """The manual annotation of one frame: {"t_us": int, "corners": (G, 4, 2), "good": (G,) bool}."""
    try:
        doc = json.loads(Path(path).read_text())
        corners = np.asarray(doc["corners"], np.float64).reshape(-1, 4, 2)
        good = np.asarray(doc.get("good", [True] * len(corners)), bool)
        t_us = int(doc["t_us"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as e:
        raise ValueError(f"{path}: not a grasp annotation ({type(e).__name__}: {e}); it needs \"t_us\" and "
                         "\"corners\" (G x 4 x 2 pixels), see docs/recordings.md") from None
    if good.shape != (len(corners),):
        raise ValueError(f"{path}: 'good' must have one flag per grasp ({len(corners)})")
    return {"t_us": t_us, "corners": corners, "good": good}


def track_led_steps(reader, protocol: Protocol, params: DatasetParams, seed: int) -> dict:
    """Track each LED step (Section III) and keep the estimates with evidence (as the dataset build does).

    Returns {layout: {"t_us" (K,), "xy" (K, 4, 2) raw, "evidence" (K, 4), "xy_labelled" (K, 4, 2) gated,
    merged markers dropped, smoothed}}."""
    tparams = params.tracker or TrackerParams()
    periods = np.asarray(protocol.led_periods_us)
    th = tparams.reselect_thresholds(periods)
    out = {}
    led_steps = {s.leds: s for s in protocol.steps if s.leds}
    for k, (layout, s) in enumerate(sorted(led_steps.items())):
        ev = reader.read(s.t_start_us, s.t_end_us)
        r = run_tracker(ev, periods, params.track_method, tparams, seed=seed + k, width=reader.width,
                        height=reader.height, t0_us=s.t_start_us, t1_us=s.t_end_us)
        strong = np.percentile(r.evidence, 90, axis=0) if len(r.t_us) else np.zeros(len(periods))
        xy = np.where((r.evidence >= np.maximum(params.min_evidence * strong, th))[..., None], r.xy, np.nan)
        xy = drop_merged(xy, params.min_separation_px)
        if params.smooth_leds is not None:
            xy = smooth_tracks(xy, params.smooth_leds, seed=seed + 10 + k)
        out[layout] = {"t_us": r.t_us, "xy": r.xy, "evidence": r.evidence, "xy_labelled": xy}
    return out


def annotate_step(step: StepInfo, protocol: Protocol, tracks: dict, params: DatasetParams, grasps_ref=None,
                  seed: int = 0) -> dict:
    """One object-only step, per 1 ms cycle: the eight LEDs synchronised (eq. 1) and registered (eq. 16), the
    single good / bad rectangles and, given ``grasps_ref`` (G, 4, 2) in this step's reference frame, the
    multi-grasp rectangles. Returns arrays keyed t_us, leds8, ref8, H, good, bad, multi (C, G, 4, 2)."""
    steps, T = list(protocol.steps), protocol.motion_period_us
    index = {s.name: i for i, s in enumerate(steps)}
    n_sync, win_sync = aligned_windows([s.t_end_us for s in steps], T)
    t_cyc = np.arange(step.t_start_us, step.t_end_us, 1000, dtype=np.int64)
    led_name = {s.leds: s.name for s in steps if s.leds}
    leds = {}
    for layout in ("good", "bad"):
        t_led = sync_times(t_cyc, n_sync, win_sync, index[led_name[layout]], index[step.name], T)
        leds[layout] = nearest_values(tracks[layout]["t_us"], tracks[layout]["xy_labelled"], t_led, tol_us=500)
    led8 = np.concatenate([leds["good"], leds["bad"]], axis=1)
    hp, sigma = params.multi.homography, params.track_sigma_px
    Hk, ref8, r = register_points(led8, hp, sigma_px=sigma)
    lab = recover_leds(led8, (Hk, ref8, r), params)
    out = {"t_us": t_cyc, "leds8": lab, "ref8": ref8, "H": Hk, "reference_cycle": int(r),
           "good": parallelogram_to_rectangle(lab[:, :4]), "bad": parallelogram_to_rectangle(lab[:, 4:])}
    G = 0 if grasps_ref is None else len(grasps_ref)
    quad = np.full((len(t_cyc), G, 4, 2), np.nan)
    if G:
        quad = apply_homography(Hk, grasps_ref)
        sdq = propagation_std(Hk, ref8, led8, grasps_ref.reshape(-1, 2), sigma, hp.ransac_px).reshape(len(t_cyc), G, 4)
        quad[~np.all(sdq <= params.max_std_px, axis=-1)] = np.nan
        if params.multi.smooth_grasps is not None:
            quad = smooth_tracks(quad.reshape(len(t_cyc), -1, 2), params.multi.smooth_grasps, seed).reshape(quad.shape)
    out["multi"] = parallelogram_to_rectangle(quad)
    return out


def _grasps_in_references(annot: dict, grasps: dict, hp) -> dict:
    """The annotated grasps carried into each object step's reference frame: through the annotated cycle's
    homography back to its step's reference, then from that reference's eight LEDs to each other step's."""
    home = next((name for name, a in annot.items() if a["t_us"][0] <= grasps["t_us"] <= a["t_us"][-1]), None)
    if home is None:
        raise ValueError(f"the grasp annotation's t_us {grasps['t_us']} is in no object-only step")
    a = annot[home]
    k = int(nearest_index(a["t_us"], grasps["t_us"]))
    if not np.all(np.isfinite(a["H"][k])):
        raise ValueError(f"no homography at the annotated instant {grasps['t_us']} µs (too few LEDs tracked); "
                         "annotate another frame")
    g_home = apply_homography(np.linalg.inv(a["H"][k]), grasps["corners"])
    out = {}
    for name, b in annot.items():
        if name == home:
            out[name] = g_home
            continue
        ok = np.all(np.isfinite(a["ref8"]), axis=-1) & np.all(np.isfinite(b["ref8"]), axis=-1)
        H = homographies(a["ref8"][ok], b["ref8"][ok][None], hp)[0] if ok.sum() >= 4 else np.full((3, 3), np.nan)
        out[name] = apply_homography(H, g_home)
    return out


def _plot_trails(path, tracks: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(tracks), figsize=(6 * len(tracks), 6), sharex="col", squeeze=False)
    colours = ["tab:red", "tab:blue", "tab:green", "tab:orange"]
    for c, (layout, tr) in enumerate(sorted(tracks.items())):
        ts = (tr["t_us"] - tr["t_us"][0]) / 1e6 if len(tr["t_us"]) else tr["t_us"]
        for k in range(2):
            ax = axes[k, c]
            for l in range(tr["xy"].shape[1]):
                ax.plot(ts, tr["xy"][:, l, k], color=colours[l % 4], lw=0.5, alpha=0.4)
                ax.plot(ts, tr["xy_labelled"][:, l, k], color=colours[l % 4], lw=1.0,
                        label=f"LED {l + 1}" if k == 0 else None)
            ax.set_ylabel(f"{'xy'[k]} (px)")
            ax.grid(alpha=0.3)
        axes[0, c].set_title(f"LED-{layout} step: tracked (faint) and kept for the labels")
        axes[1, c].set_xlabel("time in step (s)")
    axes[0, 0].legend(ncol=4, fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _h5(path, groups: dict, attrs: dict) -> None:
    def write(tmp):
        with h5py.File(tmp, "w") as f:
            for k, v in attrs.items():
                f.attrs[k] = v
            for g, arrays in groups.items():
                for name, a in arrays.items():
                    f.create_dataset(f"{g}/{name}", data=a)

    write_atomic(path, write, overwrite=True)


def _write_dataset(directory: Path, frames: dict, attrs: dict, episode: str, obj: str, seed: int,
                   params: DatasetParams):
    """dataset.h5 (docs/format.md, labels under grasps/tracked only) and splits.json."""
    merged = frames.pop("merged")
    N = len(merged)
    fields = {"t0_us": frames["t0_us"], "t1_us": frames["t1_us"], "lighting": frames["lighting"],
              "episode": np.zeros(N, np.int32), "object": np.zeros(N, np.int32)}
    grasps = {f"tracked/{k}": frames[k] for k in ("good", "bad", "multi", "multi_good")}
    write_dataset(directory, merged, fields, grasps, episodes=[episode], objects=[obj], attrs=attrs,
                  channels=params.channels, sources=("tracked",))
    write_splits(directory, make_splits(np.zeros(N, np.int64), params.k_folds, seed))


def run_chain(recording, protocol: Protocol, out, params: DatasetParams = DatasetParams(), seed: int = 0,
              grasps: dict | None = None, object_name: str | None = None, overwrite: bool = False,
              **read_options) -> dict:
    """Tracks, rectangles, encoded frames and a dataset folder from one recording; returns the summary."""
    out = Path(out)
    if (out / "summary.json").exists() and not overwrite:
        raise FileExistsError(f"{out} holds a finished chain; pass --overwrite (overwrite=True) to redo it")
    out.mkdir(parents=True, exist_ok=True)
    reader = open_recording(recording, **read_options)
    W, H = reader.width, reader.height
    name = Path(recording).name.split(".")[0]
    # seeds as the dataset build draws them for an episode of this name: a twin episode gets the build's labels
    track_seed, multi_seed, _ = (int(v) for v in identity_seed(int(seed), name).generate_state(3))
    tracks = track_led_steps(reader, protocol, params, track_seed)
    _h5(out / "tracks.h5", {f"led_{k}": v for k, v in tracks.items()},
        {"led_periods_us": np.asarray(protocol.led_periods_us), "cycle_ms": (params.tracker or TrackerParams()).step_ms})
    _plot_trails(out / "trails.png", tracks)
    obj_steps = [s for s in protocol.steps if s.leds is None]
    annot = {s.name: annotate_step(s, protocol, tracks, params) for s in obj_steps}
    good_flags = np.zeros(0, bool)
    if grasps is not None:
        refs = _grasps_in_references(annot, grasps, params.multi.homography)
        annot = {s.name: annotate_step(s, protocol, tracks, params, refs[s.name], multi_seed + i)
                 for i, s in enumerate(obj_steps)}
        good_flags = grasps["good"]
    _h5(out / "annotations.h5", {name: {k: v for k, v in a.items() if k != "reference_cycle"}
                                 for name, a in annot.items()}, {"ground_truth": "none"})
    enc, wus = params.encode, params.encode.window_us
    frames = {k: [] for k in ("merged", "t0_us", "t1_us", "lighting", "good", "bad", "multi", "multi_good")}
    for s in obj_steps:
        a = annot[s.name]
        starts = window_starts(s.t_start_us, s.t_end_us, enc)
        ev = reader.read(s.t_start_us, s.t_end_us)
        frames["merged"].append(merged_windows(ev, starts, wus, W, H, params.lif, params.channels))
        ci = window_cycles(starts, wus, s.t_start_us, len(a["t_us"]))
        frames["t0_us"].append(starts)
        frames["t1_us"].append(starts + wus)
        frames["lighting"].append(np.full(len(starts), _LIGHTING[s.lighting], np.uint8))
        for name in ("good", "bad", "multi"):
            frames[name].append(a[name][ci])
        frames["multi_good"].append(np.broadcast_to(good_flags, (len(ci), len(good_flags))))
    frames = {k: np.concatenate(v) for k, v in frames.items()}
    attrs = {"params": params.to_json(), "seed": int(seed), "width": W, "height": H,
             "motion_period_us": int(round(protocol.motion_period_us)), "ground_truth": "none",
             "recording": str(recording)}
    n_frames = len(frames["t0_us"])
    labelled = {k: int(np.all(np.isfinite(frames[k]), axis=(-2, -1)).sum()) for k in ("good", "bad")}
    _write_dataset(out / "dataset", frames, attrs, name, object_name or name, seed, params)
    summary = {"recording": str(recording), "format": reader.format, "width": W, "height": H,
               "skipped_words": reader.skipped, "ground_truth": "none: every label is the tracked pipeline's",
               "tracks": {k: {"cycles": int(len(v["t_us"])),
                              "kept_fraction": [float(np.mean(np.isfinite(v["xy_labelled"][:, l, 0])))
                                                for l in range(v["xy"].shape[1])]} for k, v in tracks.items()},
               "frames": n_frames, "frames_with_good": labelled["good"], "frames_with_bad": labelled["bad"],
               "multi_grasps": int(len(good_flags)),
               "outputs": ["tracks.h5", "trails.png", "annotations.h5", "dataset/dataset.h5", "dataset/splits.json"]}
    write_atomic(out / "summary.json", lambda tmp: tmp.write_text(json.dumps(summary, indent=1) + "\n"), overwrite=True)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording")
    ap.add_argument("--steps", required=True, help="steps file (JSON): LED periods, motion period, step boundaries")
    ap.add_argument("--out", required=True)
    ap.add_argument("--periods", default=None, help="LED periods µs, e.g. 3000,3800,4400,5000 (overrides the file)")
    ap.add_argument("--motion-period-ms", type=float, default=None, help="the arm's motion period (overrides the file)")
    ap.add_argument("--grasps", default=None, help="manual grasp annotation of one frame (JSON)")
    ap.add_argument("--object", default=None, help="object name in the dataset (default: the recording's name)")
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--height", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--overwrite", action="store_true")
    a = ap.parse_args(argv)
    try:
        if (a.width is None) != (a.height is None):
            raise ValueError("--width and --height go together: give both, or neither to take the recording's")
        try:
            periods = None if a.periods is None else [int(p) for p in a.periods.split(",")]
        except ValueError:
            raise ValueError(f"--periods takes comma-separated periods in µs, e.g. 3000,3800,4400,5000; got "
                             f"{a.periods!r}") from None
        protocol = load_protocol(a.steps, periods, None if a.motion_period_ms is None else a.motion_period_ms * 1000)
        grasps = None if a.grasps is None else load_grasps(a.grasps)
        size = {} if a.width is None else {"width": a.width, "height": a.height}
        s = run_chain(a.recording, protocol, a.out, seed=a.seed, grasps=grasps, object_name=a.object,
                      overwrite=a.overwrite, **size)
    except (ValueError, OSError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{s['frames']} frames ({s['frames_with_good']} with the good grasp, {s['frames_with_bad']} with the bad one)"
          f" -> {a.out}/dataset; tracks, trails.png and annotations.h5 in {a.out}")
    missing = [k for k in ("good", "bad") if not s[f"frames_with_{k}"]]
    if missing:  # nothing tracked: an error; one LED step untracked: a warning
        both = len(missing) == 2
        what = "no frame got a grasp label" if both else f"no frame got the {missing[0]} grasp"
        print(f"{'error' if both else 'warning'}: {what}: the LEDs of the LED-{' and LED-'.join(missing)} "
              f"step{'s' if both else ''} were not tracked (see {a.out}/trails.png); check the steps file's times "
              f"and the LED periods against the recording, then rerun with --overwrite", file=sys.stderr)
        return 1 if both else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
