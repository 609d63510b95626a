"""Generation at scale: same bytes for 1 or 2 workers and Ray, a killed worker loses nothing, verify and resume."""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from evgrasp.generation import GenerationError, RunConfig, generate, plan_episodes, verify
from evgrasp.io import episode_path

ROOT = Path(__file__).resolve().parent.parent
# A short protocol: four 0.6 s steps, small motion the arm can follow.  Previews off to keep the test quick.
TINY = (("motion_period_s", 0.3), ("tilt_deg", 3.0), ("yaw_deg", 3.0), ("gap_s", 0.02), ("settle_s", 0.2))


def tiny(objects=2, **kw):
    return RunConfig(preset="smoke", objects=(str(objects),), seed=7, rig_overrides=TINY, previews=False, **kw)


def _bytes(out):
    return {p.name: p.read_bytes() for p in sorted((Path(out) / "episodes").glob("*.h5"))}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("w1")
    summary = generate(tiny(), out, workers=1)
    assert summary["generated"] == 2
    return out


def test_two_workers_and_ray_give_the_same_bytes(reference, tmp_path):
    ref = _bytes(reference)
    assert len(ref) == 2
    generate(tiny(), tmp_path / "w2", workers=2)
    assert _bytes(tmp_path / "w2") == ref
    generate(tiny(), tmp_path / "ray", ray_address="local")
    assert _bytes(tmp_path / "ray") == ref


def test_rerun_skips_and_verify_finds_damage(reference, tmp_path):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    assert generate(tiny(), out)["skipped"] == 2
    m = json.loads((out / "manifest.json").read_text())
    assert set(m["episodes"]) == {e.episode_id for e in plan_episodes(tiny())}
    eps = sorted((out / "episodes").glob("*.h5"))
    data = bytearray(eps[0].read_bytes())
    data[len(data) // 2] ^= 0xFF  # a flipped byte
    eps[0].write_bytes(bytes(data))
    eps[1].unlink()
    rep = verify(out)
    assert rep["corrupted"] == [eps[0].stem] and rep["missing"] == [eps[1].stem] and not rep["ok"]
    summary = generate(tiny(), out)  # a rerun regenerates exactly those two
    assert summary["generated"] == 2
    assert _bytes(out) == _bytes(reference) and not verify(out)["corrupted"]


def test_episodes_of_another_version_are_kept_unless_overwrite(reference, tmp_path):
    import shutil

    import evgrasp

    out = tmp_path / "old"
    shutil.copytree(reference, out)
    m = json.loads((out / "manifest.json").read_text())
    first = sorted(m["episodes"])[0]
    m["episodes"][first]["evgrasp_version"] = "0.0.0"
    (out / "manifest.json").write_text(json.dumps(m))
    assert evgrasp.__version__ != "0.0.0"
    before = _bytes(out)
    with pytest.raises(GenerationError, match="0.0.0.*--overwrite"):  # never replaced unless asked
        generate(tiny(), out)
    assert _bytes(out) == before
    summary = generate(tiny(), out, overwrite=True)
    assert summary["generated"] == 2 and _bytes(out) == _bytes(reference)


def test_killed_worker_loses_and_duplicates_nothing(reference, tmp_path):
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "kill"
    cmd = [sys.executable, "-c",
           "from evgrasp.generation import generate; import tests.test_generation as t; "
           f"generate(t.tiny(), {str(out)!r}, workers=2)"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    killed = False
    deadline = time.time() + 300
    while not killed and proc.poll() is None and time.time() < deadline:
        for child in psutil.Process(proc.pid).children(recursive=True):
            try:
                if any(f.path.endswith(".h5.tmp") for f in child.open_files()):
                    child.kill()
                    killed = True
                    break
            except psutil.Error:
                pass
        time.sleep(0.05)
    assert killed, "no worker was seen writing an episode"
    assert proc.wait(timeout=600) == 0
    assert _bytes(out) == _bytes(reference)
    assert not list((out / "episodes").glob("*.tmp"))
    m = json.loads((out / "manifest.json").read_text())
    assert sorted(m["episodes"]) == sorted(p.stem for p in (out / "episodes").glob("*.h5"))


def test_bad_run_settings_are_one_line_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown preset"):
        RunConfig(preset="huge")
    with pytest.raises(ValueError, match="unknown rig setting"):
        generate(RunConfig(preset="smoke", rig_overrides=(("warp_speed", 9),)), tmp_path)
    r = subprocess.run([sys.executable, "generate.py", "--objects", "no_such_object", "--out", str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "error:" in r.stderr


# -- bad input, interruptions, full disks, concurrent runs (each a one-line error, nothing half-made) -------------

def _gen(args, **kw):
    """generate.py in its own process: (exit code, stdout, stderr)."""
    r = subprocess.run([sys.executable, "generate.py", *map(str, args)], cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, **kw)
    return r.returncode, r.stdout, r.stderr


TINY_SET = [a for k, v in TINY for a in ("--set", f"{k}={v}")]


def _error_line(stderr: str) -> str:
    """The last stderr line, asserted to be the only error line and no traceback."""
    assert "Traceback" not in stderr, stderr
    line = stderr.strip().splitlines()[-1]
    assert line.startswith("error: "), stderr
    return line


def _meshes(folder: Path, **meshes) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, m in meshes.items():
        if isinstance(m, bytes):
            (folder / f"{name}.obj").write_bytes(m)
        else:
            m.export(folder / f"{name}.obj")
    return folder


def test_zero_volume_mesh_fails_in_seconds_naming_the_file(tmp_path):
    import trimesh

    # watertight (every edge shared by two faces) but flat: today's stable-pose search never ends on it
    flat = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.02, 0.02, 0]],
                           [[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]], process=False)
    with np.errstate(invalid="ignore"):
        assert flat.is_watertight and flat.volume == 0
    d = _meshes(tmp_path / "m", flat=flat)
    t = time.time()
    code, _, err = _gen(["--preset", "smoke", "--mesh-dir", d, "--out", tmp_path / "o", "--no-previews"], timeout=120)
    assert time.time() - t < 60 and code == 2
    line = _error_line(err)
    assert "flat.obj" in line and "no volume" in line
    assert not (tmp_path / "o").exists()  # nothing created before the checks pass


@pytest.mark.parametrize("kind, problem", [("nan", "non-finite"), ("two", "2 separate bodies"),
                                           ("thin", "no grasp"), ("random", "cannot read")])
def test_degenerate_user_meshes_are_one_line_errors_naming_the_file(tmp_path, kind, problem):
    import trimesh

    from evgrasp.generation import check_run

    box = trimesh.creation.box((0.04, 0.04, 0.04))
    if kind == "nan":  # one corner of a tetrahedron at NaN
        (tmp_path / "nan.obj").write_text("v nan 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\n"
                                          "f 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n")
        d = tmp_path
    elif kind == "two":
        d = _meshes(tmp_path, two=trimesh.util.concatenate([box, box.copy().apply_translation([0.1, 0, 0])]))
    elif kind == "thin":  # a 0.5 mm sheet: the plates find nothing to close on
        d = _meshes(tmp_path, thin=trimesh.creation.box((0.06, 0.06, 0.0005)))
    else:
        d = _meshes(tmp_path, random=np.random.default_rng(0).bytes(2000))
    cfg = RunConfig(preset="smoke", mesh_dir=str(d), previews=False)
    with pytest.raises(ValueError) as e:
        check_run(cfg, plan_episodes(cfg))
    msg = str(e.value)
    assert f"{kind}.obj" in msg and problem in msg and "\n" not in msg


def test_inverted_mesh_is_turned_outside_out(tmp_path):
    import trimesh

    from sim.envs.objects import load_mesh_folder

    box = trimesh.creation.box((0.04, 0.03, 0.02))
    box.invert()
    assert box.volume < 0
    obj = load_mesh_folder(_meshes(tmp_path, inv=box))["inv"]
    assert obj.mesh.volume == pytest.approx(0.04 * 0.03 * 0.02) and obj.mass_kg > 0


def test_mesh_dir_without_objects_uses_every_mesh_of_the_folder(tmp_path):
    import trimesh

    d = _meshes(tmp_path, **{f"part{i}": trimesh.creation.box((0.03 + 0.002 * i, 0.03, 0.03)) for i in range(5)})
    cfg = RunConfig(mesh_dir=str(d))  # the default preset would take 3 objects
    assert [e.object_name for e in plan_episodes(cfg)] == [f"part{i}" for i in range(5)]
    assert [e.object_name for e in plan_episodes(RunConfig(mesh_dir=str(d), objects=("2",)))] == ["part0", "part1"]


def _fsize_limit(limit: int):
    import resource
    import signal

    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # so a test runner's default does not matter
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return pre


def test_file_size_limit_stops_at_the_first_write_cleanly(tmp_path):
    out = tmp_path / "o"
    code, _, err = _gen(["--preset", "smoke", "--objects", "2", "--seed", 7, "--out", out, "--no-previews", *TINY_SET],
                        preexec_fn=_fsize_limit(3_000_000), timeout=300)
    assert code == 1, err  # today: a segmentation fault (139) after h5py "Exception ignored" messages
    line = _error_line(err)
    assert "File too large" in line and "ulimit -f" in line
    assert [x for x in err.splitlines() if x.strip() and "episodes:" not in x] == [line]  # no h5py messages
    assert not list(out.rglob("*.tmp")) and not list(out.rglob("*.h5"))
    assert json.loads((out / "manifest.json").read_text())["episodes"] == {}


def test_disk_full_after_an_episode_keeps_it_and_the_manifest(reference, tmp_path, monkeypatch):
    import shutil

    import evgrasp.io

    out = tmp_path / "full"
    real = shutil.disk_usage

    def disk_usage(path):  # the disk fills up as soon as the first episode is complete
        u = real(path)
        full = any((out / "episodes").glob("*.h5"))
        return u._replace(free=0) if full else u._replace(free=max(u.free, 1 << 40))

    monkeypatch.setattr(evgrasp.io.shutil, "disk_usage", disk_usage)
    with pytest.raises(OSError) as e:
        generate(tiny(), out)
    assert "No space left" in str(e.value)
    monkeypatch.undo()
    eps = sorted((out / "episodes").glob("*"))
    assert [p.suffix for p in eps] == [".h5"]  # one complete episode, no partial .tmp
    assert eps[0].read_bytes() == _bytes(reference)[eps[0].name]
    m = json.loads((out / "manifest.json").read_text())
    assert sorted(m["episodes"]) == [eps[0].stem] and verify(out)["ok"] == [eps[0].stem]
    assert verify(out)["not_generated"] == [e.episode_id for e in plan_episodes(tiny()) if e.episode_id != eps[0].stem]


def test_unreachable_ray_cluster_fails_in_bounded_time(tmp_path):
    t = time.time()
    code, _, err = _gen(["--preset", "smoke", "--ray", "127.0.0.1:1", "--ray-timeout-s", "2", "--out", tmp_path / "o"],
                        timeout=120)
    assert code == 1 and time.time() - t < 60
    line = _error_line(err)
    assert "127.0.0.1:1" in line and "ray start --head" in line
    assert not (tmp_path / "o").exists()


def test_ray_address_check():
    import socket

    from evgrasp.distributed import ClusterUnreachableError, check_reachable

    with socket.socket() as s:  # something listening: reachable
        s.bind(("127.0.0.1", 0))
        s.listen()
        check_reachable(f"127.0.0.1:{s.getsockname()[1]}", 1.0)
    with socket.socket() as s:  # a port nobody listens on: refused at once
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(ClusterUnreachableError, match=f"127.0.0.1:{port} within 1 s.*ray start --head"):
            check_reachable(f"127.0.0.1:{port}", 1.0)
    with pytest.raises(ValueError, match="HOST:PORT"):
        check_reachable("nohost", 1.0)


def test_second_run_into_the_same_folder_refuses_and_the_first_finishes(reference, tmp_path):
    out = tmp_path / "shared"
    first = subprocess.Popen([sys.executable, "-c", "from evgrasp.generation import generate; "
                              f"import tests.test_generation as t; generate(t.tiny(), {str(out)!r})"],
                             cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, stderr=subprocess.DEVNULL)
    lock = out / ".lock"
    deadline = time.time() + 120
    while not (lock.exists() and lock.read_text().strip()) and time.time() < deadline:
        time.sleep(0.05)
    t = time.time()
    code, _, err = _gen(["--preset", "smoke", "--objects", "2", "--seed", 7, "--out", out, "--no-previews", *TINY_SET],
                        timeout=120)
    assert code == 1 and time.time() - t < 30
    line = _error_line(err)
    assert str(out) in line and f"pid {first.pid}" in line
    assert first.wait(timeout=600) == 0
    assert _bytes(out) == _bytes(reference) and verify(out)["ok"] == sorted(p[:-3] for p in _bytes(reference))


def test_stale_lock_of_a_killed_run_is_taken_over(tmp_path):
    from evgrasp.generation import OutputLock

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    tmp_path.joinpath(".lock").write_text(f"{dead.pid} somehost\n")  # left by a run killed with SIGKILL
    with OutputLock(tmp_path) as lock:
        assert (tmp_path / ".lock").read_text().split()[0] == str(os.getpid())
        assert OutputLock(tmp_path).owner() == f"pid {os.getpid()} on {socket_host()}"
        with pytest.raises(GenerationError, match=f"in use by another run \\(pid {os.getpid()}"):
            OutputLock(tmp_path).__enter__()
        assert lock.fd is not None
    assert OutputLock(tmp_path).owner() is None


def socket_host():
    import socket

    return socket.gethostname()


def _main(argv, capsys):
    """generate.py's main() in this process (validation errors need no interpreter of their own)."""
    import generate as cli

    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("seed", [2**64, -1])
def test_seed_out_of_range_names_the_option(tmp_path, capsys, seed):
    code, _, err = _main(["--preset", "smoke", "--seed", seed, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "--seed" in _error_line(err) and "2**64 - 1" in err
    assert not (tmp_path / "o").exists()


def test_largest_seed_works_and_no_previews_are_announced(tmp_path, capsys):
    from evgrasp.io import EpisodeFile

    code, out, err = _main(["--preset", "smoke", "--seed", 2**64 - 1, "--out", tmp_path / "o", "--no-previews",
                            *TINY_SET], capsys)
    assert code == 0, err
    assert "previews" not in out and not (tmp_path / "o" / "previews").exists()
    with EpisodeFile(next((tmp_path / "o" / "episodes").glob("*.h5"))) as f:
        assert int(f.attrs["run_seed"]) == 2**64 - 1


@pytest.mark.parametrize("value, wants", [("abc", "a number"), ("[1,2]", "a number"), ("Infinity", "finite"),
                                          ("-1", "positive")])
def test_set_values_are_converted_and_checked_naming_the_field(tmp_path, capsys, value, wants):
    code, _, err = _main(["--preset", "smoke", "--set", f"motion_period_s={value}", "--out", tmp_path / "o"], capsys)
    line = _error_line(err)
    assert code == 2 and "motion_period_s" in line and wants in line
    assert not (tmp_path / "o").exists()


def test_set_values_take_the_field_type():
    from evgrasp.generation import rig_config

    rc = rig_config(RunConfig(preset="smoke", rig_overrides=(("motion_period_s", 1), ("periods_per_step", 3.0),
                                                             ("grasp_params", {"friction": 0.4}))), "box_00")
    assert type(rc.motion_period_s) is float and rc.motion_period_s == 1.0
    assert type(rc.periods_per_step) is int and rc.periods_per_step == 3
    assert rc.grasp_params.friction == 0.4 and rc.grasp_params.max_opening_m == 0.085
    for bad in ((("periods_per_step", 2.5)), (("grasp_params", {"no_such": 1})), (("led_lighting", 3))):
        with pytest.raises(ValueError, match=bad[0]):
            rig_config(RunConfig(rig_overrides=(bad,)), "box_00")


def test_led_period_longer_than_a_step_is_rejected(tmp_path, capsys):
    code, _, err = _main(["--preset", "smoke", "--led-periods", "1000000000,3800,4400,5000", "--out", tmp_path / "o"],
                         capsys)
    line = _error_line(err)
    assert code == 2 and "1000000000" in line and "longer than an LED step (1000000 µs" in line
    assert not (tmp_path / "o").exists()


def test_damaged_manifest_is_named_and_repair_rebuilds_it(reference, tmp_path, capsys):
    import shutil

    out = tmp_path / "damaged"
    shutil.copytree(reference, out)
    good = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text('{"episodes": {"box_00-00": {"file": ')  # cut short
    for argv in (["--preset", "smoke", "--objects", "2", "--seed", 7, "--out", out, *TINY_SET], ["verify", out]):
        code, _, err = _main(argv, capsys)
        line = _error_line(err)
        assert code == 1 and f"manifest.json in {out} is damaged" in line and "verify" in line and "--repair" in line
    code, text, err = _main(["verify", out, "--repair"], capsys)
    assert code == 0, err
    assert "rebuilt from 2 intact episodes" in text
    rebuilt = json.loads((out / "manifest.json").read_text())["episodes"]
    keys = ("file", "bytes", "sha256", "config_hash", "seed", "object", "index", "events", "duration_us", "steps")
    assert {e: {k: v[k] for k in keys} for e, v in rebuilt.items()} == \
        {e: {k: v[k] for k in keys} for e, v in good["episodes"].items()}
    assert generate(tiny(), out)["skipped"] == 2  # the rebuilt manifest serves the next run
    assert (out / "manifest.json.damaged").read_text() == '{"episodes": {"box_00-00": {"file": '
    empty = tmp_path / "empty"  # a damaged manifest beside no episode: nothing to rebuild from, nothing replaced
    empty.mkdir()
    (empty / "manifest.json").write_text("{")
    code, _, err = _main(["verify", empty, "--repair"], capsys)
    assert code == 1 and "holds no complete episode to rebuild manifest.json from" in _error_line(err)
    assert (empty / "manifest.json").read_text() == "{" and not (empty / "manifest.json.damaged").exists()


def test_verify_reports_unplanned_and_stray_files_and_repair_finishes(reference, tmp_path, capsys):
    import shutil

    out = tmp_path / "half"
    shutil.copytree(reference, out)
    m = json.loads((out / "manifest.json").read_text())
    last = sorted(m["episodes"])[-1]
    del m["episodes"][last]  # a run interrupted before its last episode
    (out / "manifest.json").write_text(json.dumps(m))
    (out / "episodes" / f"{last}.h5").unlink()
    (out / "episodes" / f"{last}.h5.tmp").write_bytes(b"partial")
    rep = verify(out)
    assert rep["not_generated"] == [last] and rep["stray_tmp"] == [f"{last}.h5.tmp"] and rep["writer"] is None
    code, text, _ = _main(["verify", out], capsys)
    assert code == 1 and f"not generated: {last}" in text and f"stray .tmp: {last}.h5.tmp" in text
    code, text, _ = _main(["verify", out, "--repair"], capsys)
    assert code == 0 and _bytes(out) == _bytes(reference) and not list((out / "episodes").glob("*.tmp"))
