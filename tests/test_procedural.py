"""Generated objects: names and ranges, determinism across processes, distinctness, validity, difficulty."""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest
import shapely.geometry as sg
import trimesh

from sim.envs.grasps import GraspParams, grasp_candidates
from sim.envs.objects import ObjectSpec, get_object, resolve_objects
from sim.envs.procedural import (
    KINDS, GenLimits, build_generated, describe, difficulty, expand_generated, gen_name, generated_info, is_generated,
    parse_generated, shape_complexity,
)

P = GraspParams()


def _digest(name):
    o = build_generated(name)
    return hashlib.sha256(o.mesh.vertices.tobytes() + o.mesh.faces.tobytes()).hexdigest()


def test_names_and_range_spelling():
    assert gen_name(42) == "gen_000042" and parse_generated("gen_000042") == 42
    assert gen_name(1234567) == "gen_1234567" and parse_generated("gen_1234567") == 1234567
    assert is_generated("gen_000000") and not is_generated("gen_42") and not is_generated("box_00")
    assert expand_generated("gen:3-5") == ["gen_000003", "gen_000004", "gen_000005"]
    assert expand_generated("gen:7") == ["gen_000007"]
    assert len(expand_generated("gen:0-999")) == 1000 and expand_generated("box_00") is None
    assert resolve_objects("gen:0-2") == ["gen_000000", "gen_000001", "gen_000002"]
    assert resolve_objects(["box_00", "gen:10-11"]) == ["box_00", "gen_000010", "gen_000011"]
    assert resolve_objects("gen_000009,mug_01") == ["gen_000009", "mug_01"]
    assert len(expand_generated("gen:5-1000004")) == 1_000_000  # the most one range names
    for bad in ("gen:5-3", "gen:a-b", "gen:1-2-3", "gen:0-99999999999"):
        with pytest.raises(ValueError) as e:
            resolve_objects(bad)
        assert "\n" not in str(e.value) and "gen:" in str(e.value)
    with pytest.raises(ValueError):
        resolve_objects("gen:0-1,gen_000001")  # duplicates
    with pytest.raises(ValueError):
        parse_generated("gen_12")
    with pytest.raises(ValueError):
        gen_name(-1)


def test_same_seed_same_bytes_in_another_process():
    names = ["gen_000003", "gen_000011"]
    code = ("import hashlib; from sim.envs.procedural import build_generated as b; "
            f"print(' '.join(hashlib.sha256(b(n).mesh.vertices.tobytes() + b(n).mesh.faces.tobytes()).hexdigest() "
            f"for n in {names!r}))")
    env = dict(os.environ, PYTHONHASHSEED="4321", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert out.stdout.split() == [_digest(n) for n in names]
    # get_object goes through the same path; another object seed gives another object
    a = get_object("gen_000003")
    np.testing.assert_array_equal(a.mesh.vertices, build_generated("gen_000003").mesh.vertices)
    b = build_generated("gen_000003", seed=1)
    assert b.mesh.vertices.shape != a.mesh.vertices.shape or not np.allclose(b.mesh.vertices, a.mesh.vertices)


def test_different_seeds_give_different_shapes():
    objs = [build_generated(gen_name(i)) for i in range(8)]
    sig = {(len(o.mesh.faces), tuple(np.round(o.mesh.extents, 4)), round(o.mesh.volume, 9)) for o in objs}
    assert len(sig) == len(objs)
    kinds = {describe(gen_name(i))[0] for i in range(8)}
    assert len(kinds) >= 3 and kinds <= set(KINDS)


def _check_valid(o: ObjectSpec, lim=GenLimits()):
    m = o.mesh
    assert m.is_watertight and m.body_count == 1 and m.volume >= lim.min_volume_m3, o.name
    assert lim.min_mass_kg <= o.mass_kg <= lim.max_mass_kg, (o.name, o.mass_kg)
    assert m.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(o.com[:2], 0.0, atol=1e-9)
    bottom = m.vertices[m.vertices[:, 2] < 1e-6, :2]
    assert sg.MultiPoint([tuple(p) for p in bottom]).convex_hull.buffer(-lim.support_margin_m).contains(sg.Point(0, 0))
    # fits the view: footprint within max_radius_m of the com (the orbit pivot's neighbourhood), not too tall
    assert np.linalg.norm(m.vertices[:, :2], axis=1).max() <= lim.max_radius_m and m.extents[2] <= lim.max_height_m
    # fits the gripper: a good grasp opens at most 85 mm; a bad one exists; with an rng of the rig's kind
    g = grasp_candidates(o, np.random.default_rng(12345))
    assert g.good.any() and (~g.good).any(), o.name
    assert np.all(g.opening_m[g.good] <= P.max_opening_m)


@pytest.mark.parametrize("i", range(0, 30, 5))
def test_sample_is_valid(i):
    _check_valid(build_generated(gen_name(i)))


@pytest.mark.slow
@pytest.mark.parametrize("i", range(30))
def test_thirty_seeds_are_valid(i):
    _check_valid(build_generated(gen_name(i)))


def _spec(mesh):
    m = mesh.copy()
    m.density = 700.0
    return ObjectSpec(name="x", family="user", mesh=m, mass_kg=float(m.mass), inertia=np.array(m.moment_inertia),
                      com=np.array(m.center_mass))


def test_difficulty_cube_against_thin_blade():
    """Antipodal share by hand: a 50 mm cube's good lines start on its four sides (4/6 of the area) at heights
    the fingers reach, [2 mm, top - 1 mm]: 4/6 x 47/50 good -> difficulty 0.373.  A 100 x 30 x 5 mm blade:
    sides 1300 of 7300 mm^2, reachable on 2 of their 5 mm: difficulty 1 - 0.4 x 1300/7300 = 0.929."""
    cube = trimesh.creation.box(extents=(0.05, 0.05, 0.05)).apply_translation([0, 0, 0.025])
    blade = trimesh.creation.box(extents=(0.1, 0.03, 0.005)).apply_translation([0, 0, 0.0025])
    rng = np.random.default_rng(0)
    d_cube = difficulty(_spec(cube), rng, n_points=1500)
    d_blade = difficulty(_spec(blade), rng, n_points=1500)
    assert d_cube == pytest.approx(1 - 4 / 6 * 47 / 50, abs=0.03)
    assert d_blade == pytest.approx(1 - 0.4 * 1300 / 7300, abs=0.02)
    # shape complexity: a box's curvature sits on its 12 edges (most balls see none), a sphere's is everywhere
    # the same 1/r: both give a narrow histogram; a superquadric-like free form spreads it
    c_cube = shape_complexity(_spec(cube), np.random.default_rng(1))
    c_sphere = shape_complexity(_spec(trimesh.creation.icosphere(subdivisions=4, radius=0.03)),
                                np.random.default_rng(1))
    c_gen = generated_info("gen_000000").complexity_bits
    assert c_cube < 1.0 and c_sphere < 1.0 and c_gen > 1.2


def test_difficulty_stored_and_banded():
    from sim.envs.procedural import select_generated

    names = expand_generated("gen:0-3")
    d = [generated_info(n).difficulty for n in names]
    assert all(0.0 <= x <= 1.0 for x in d)
    assert generated_info(names[0]).difficulty == d[0]  # deterministic
    med = float(np.median(d))
    assert select_generated(names, (0.0, med)) == [n for n, x in zip(names, d) if x < med]
    with pytest.raises(ValueError):
        select_generated(names, (0.6, 0.2))


def test_generated_object_records_an_object_only_episode(tmp_path):
    """A generated object in the rig, only the object-only step (RigConfig.protocol_steps): events are recorded,
    the ground-truth grasps are in the image, and the dataset build labels it from the ground truth alone."""
    import h5py

    from evgrasp.dataset import process_episode
    from evgrasp.record import record_episode
    from sim.envs import GraspRig, RigConfig

    cfg = RigConfig.smoke(object_name="gen_000002", protocol_steps=("object_bright",))
    assert cfg.duration_us == 2 * 500_000
    rig = GraspRig(cfg, seed=1)
    assert [s.name for s in rig.steps] == ["object_bright"] and rig.steps[0].t_start_us == 0
    assert not rig.led_state(np.arange(0, cfg.duration_us, 997)).any()
    path = tmp_path / "gen.h5"
    stats = record_episode(rig, path, seed=2)
    rig.close()
    assert stats["events"] > 1000
    with h5py.File(path, "r") as f:
        gp = f["gt/grasps_px"][()]
    assert np.isfinite(gp).all() and (gp[..., 0] > 0).mean() > 0.9 and (gp[..., 0] < 240).mean() > 0.9
    res = process_episode(path)
    n = len(res["frames/t0_us"])
    assert n == cfg.duration_us // 20_000
    assert np.isfinite(res["grasps/gt/good"]).all() and np.isnan(res["grasps/tracked/good"]).all()
    assert res["grasps/gt/multi"].shape[:2] == (n, len(res["grasps/gt/multi_good"][0]))


def test_protocol_steps_validated_and_detector_preset():
    from evgrasp.generation import RunConfig, rig_config
    from sim.envs import RigConfig

    d = RigConfig.detector()
    assert d.protocol_steps == ("object_dark", "object_bright")
    full = RigConfig()
    assert d.duration_us == 2 * 4_000_000 + 500_000 and full.duration_us == 4 * 4_000_000 + 3 * 500_000
    assert rig_config(RunConfig(preset="detector"), "gen_000001").protocol_steps == d.protocol_steps
    assert rig_config(RunConfig(), "box_00").protocol_steps == full.protocol_steps
    for bad in ((), ("object_bright", "object_dark"), ("led_good", "led_good"), ("flash",)):
        with pytest.raises(ValueError) as e:
            RigConfig(protocol_steps=bad)
        assert "\n" not in str(e.value) and "protocol_steps" in str(e.value)


def test_public_names_exist():
    import sim.envs.procedural as procedural
    for n in procedural.__all__:
        assert hasattr(procedural, n), n
