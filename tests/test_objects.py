"""Object library: names, determinism, mass properties, resting on a table in MuJoCo, user meshes, errors."""
from __future__ import annotations

import re

import mujoco
import numpy as np
import pytest
import shapely.geometry as sg
import trimesh

from sim.envs.objects import (
    DENSITY_KG_M3, FAMILIES, OBJECT_NAMES, PAPER_OBJECT_COUNT, ROLES, TOOL_FAMILIES, add_object, build_object,
    get_object, load_mesh_folder, resolve_objects,
)

# One object per family, a different index in each, for the fast default run.
SAMPLE = [f"{fam}_{i % 7:02d}" for i, fam in enumerate(FAMILIES)]


def test_names_unique_and_spread_over_families():
    assert len(OBJECT_NAMES) == 7 * len(FAMILIES) == 140
    assert len(set(OBJECT_NAMES)) == len(OBJECT_NAMES)
    for n in OBJECT_NAMES:
        assert re.fullmatch(r"[a-z_]+_\d\d", n), n
        assert n.rsplit("_", 1)[0] in FAMILIES
    assert len(FAMILIES) >= 9
    counts = {f: sum(n.rsplit("_", 1)[0] == f for n in OBJECT_NAMES) for f in FAMILIES}
    assert min(counts.values()) >= 3


def test_paper_preset_draws_across_old_and_new_families():
    """The paper's 91 objects: 4-5 of every family, the old names first in each round (box_00 .. prism_00,
    screwdriver_00 .. wheel_00, box_01, ...), so the first 13 are the v0.2 spread."""
    names = resolve_objects(PAPER_OBJECT_COUNT)
    assert len(names) == 91 == len(set(names))
    counts = {f: sum(n.rsplit("_", 1)[0] == f for n in names) for f in FAMILIES}
    assert set(counts.values()) == {4, 5}
    assert sum(counts[f] for f in TOOL_FAMILIES) == 4 * len(TOOL_FAMILIES)
    assert names[:13] == [f"{f}_00" for f in FAMILIES[:13]] and names[13] == "screwdriver_00"


# Vertex hashes (rounded to 1 nm) of objects of the v0.2 library, computed before the tool families were
# added: adding families must not change what an existing name means.
V02_VERTEX_SHA256 = {
    "box_00": "26039b12cfe8184c", "mug_03": "83db837e129ba4cf", "hammer_05": "9b7a4a472aedec41",
    "glue_gun_02": "c9d4c2a33c1f8337", "spatula_06": "4705a98d85937295", "torus_01": "a461d29e76c46536",
    "convex_04": "d1e4976e6f61fba9",
}


def _vertex_sha(name):
    import hashlib
    o = build_object(name)
    v = np.round(o.mesh.vertices, 9) + 0.0
    return hashlib.sha256(v.tobytes() + o.mesh.faces.astype(np.int64).tobytes()).hexdigest()[:16]


@pytest.mark.parametrize("name", sorted(V02_VERTEX_SHA256))
def test_existing_names_keep_their_meshes(name):
    """The booleans of the tool objects are manifold3d's: its 4.0 release meshes them differently (hence the
    pin in pyproject.toml), so a failure here names the installed version."""
    from evgrasp.seeding import library_versions
    assert _vertex_sha(name) == V02_VERTEX_SHA256[name], library_versions()["manifold3d"]


@pytest.mark.parametrize("family", TOOL_FAMILIES)
def test_tool_families_are_parts_with_roles(family):
    """Each tool is a union of coloured parts: the roles are known, every part lies inside the object's
    bounds, the union's volume is between the largest part's and the parts' sum, and more than one role."""
    for i in (0, 4):
        o = build_object(f"{family}_{i:02d}")
        assert len(o.parts) >= 2 and len({r for r, _ in o.parts}) >= 2
        vols = []
        for role, p in o.parts:
            assert role in ROLES and p.is_watertight
            assert np.all(p.bounds[0] >= o.mesh.bounds[0] - 1e-6) and np.all(p.bounds[1] <= o.mesh.bounds[1] + 1e-6)
            vols.append(p.volume)
        assert max(vols) - 1e-12 <= o.mesh.volume <= sum(vols) + 1e-12


def test_tool_families_have_concavities_thin_parts_and_several_heights():
    """The tool shapes the paper's objects have: concave outlines or holes (pliers, scissors, clamp, wheel,
    brush: volume below 85 % of the convex hull's), thin parts (screwdriver shaft, drill bit, scissor blades:
    a part under 9 mm in two dimensions or a sheet under 4 mm), and heights from flat (< 15 mm) to tall (> 40 mm)."""
    for fam in ("pliers", "scissors", "clamp", "wheel", "brush"):
        o = build_object(f"{fam}_01")
        assert o.mesh.volume < 0.85 * o.mesh.convex_hull.volume, fam
    for fam in ("screwdriver", "drill", "scissors"):
        o = build_object(f"{fam}_02")
        assert any(np.sort(p.extents)[1] < 0.009 or p.extents.min() < 0.004 for _, p in o.parts), fam
    heights = {f: build_object(f"{f}_03").extents_m[2] for f in TOOL_FAMILIES}
    assert min(heights.values()) < 0.015 and max(heights.values()) > 0.04, heights


def test_same_seed_identical_other_seed_differs():
    for n in ("box_03", "mug_01", "convex_02", "hammer_05"):
        a, b = build_object(n, seed=7), build_object(n, seed=7)
        np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
        np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
        assert a.mass_kg == b.mass_kg
        c = build_object(n, seed=8)
        assert c.mesh.vertices.shape != a.mesh.vertices.shape or not np.allclose(c.mesh.vertices, a.mesh.vertices)
    # different names of one family differ too
    assert not np.allclose(build_object("box_00").mesh.extents, build_object("box_01").mesh.extents)


def test_box_mass_and_inertia_analytic():
    o = build_object("box_02")
    x, y, z = o.mesh.extents
    rho = DENSITY_KG_M3["box"]
    m = rho * x * y * z
    assert o.mass_kg == pytest.approx(m, rel=1e-9)
    np.testing.assert_allclose(np.diag(o.inertia), m / 12 * np.array([y * y + z * z, x * x + z * z, x * x + y * y]),
                               rtol=1e-9)
    np.testing.assert_allclose(o.com, [0, 0, z / 2], atol=1e-12)


def test_cylinder_mass_and_inertia_analytic():
    o = build_object("cylinder_04")
    r = o.mesh.extents[0] / 2           # 40-gon: circumradius; area = n/2 r^2 sin(2 pi / n)
    h = o.mesh.extents[2]
    m = DENSITY_KG_M3["cylinder"] * np.pi * r * r * h
    assert o.mass_kg == pytest.approx(m, rel=0.01)
    izz = 0.5 * m * r * r
    ixx = m * (3 * r * r + h * h) / 12
    np.testing.assert_allclose(np.diag(o.inertia), [ixx, ixx, izz], rtol=0.02)


def _check_plausible(o):
    assert o.mesh.is_watertight
    assert 0.005 < o.mass_kg < 1.5, (o.name, o.mass_kg)
    rho = o.mass_kg / o.mesh.volume
    assert 100 < rho < 2500, (o.name, rho)
    w = np.linalg.eigvalsh(o.inertia)
    np.testing.assert_allclose(o.inertia, o.inertia.T, atol=1e-15)
    assert w.min() > 0, (o.name, w)
    assert w[0] + w[1] >= w[2] * (1 - 1e-9)  # triangle inequality of principal moments
    # resting pose: bottom at z = 0, com above the origin and inside the support polygon
    assert o.mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(o.com[:2], 0.0, atol=1e-9)
    bottom = o.mesh.vertices[o.mesh.vertices[:, 2] < 1e-6, :2]
    support = sg.MultiPoint([tuple(p) for p in bottom]).convex_hull
    assert support.buffer(-0.002).contains(sg.Point(o.com[0], o.com[1])), o.name
    assert 0.01 < o.mesh.extents.max() < 0.35  # tabletop size (graspability: tests/test_grasps.py)


@pytest.mark.parametrize("name", SAMPLE)
def test_sample_builds_plausible(name):
    _check_plausible(build_object(name))


@pytest.mark.slow
@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_every_object_builds_plausible(name):
    _check_plausible(build_object(name))


def _settle(o, table="plane", pos=(0.02, -0.01, 0.0), yaw=0.4, seconds=1.5):
    """Drop `o` onto a table in a tiny scene; returns (displacement m, tilt deg, warnings)."""
    s = mujoco.MjSpec()
    s.option.timestep = 0.002
    g = s.worldbody.add_geom()
    if table == "plane":
        g.type, g.size = mujoco.mjtGeom.mjGEOM_PLANE, [1, 1, 0.1]
        top = 0.0
    else:
        g.type, g.size, g.pos = mujoco.mjtGeom.mjGEOM_BOX, [0.4, 0.4, 0.02], [0, 0, 0.7]
        top = 0.72
    p = (pos[0], pos[1], top + pos[2])
    add_object(s, o, pos=p, yaw_rad=yaw)
    m = s.compile()
    d = mujoco.MjData(m)
    for _ in range(int(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)
    warnings = [int(d.warning[i].number) for i in range(len(d.warning))]
    disp = np.linalg.norm(d.qpos[:3] - (np.array(p) + [0, 0, 0]))
    z_axis = np.zeros(9)
    mujoco.mju_quat2Mat(z_axis, d.qpos[3:7])
    tilt = np.degrees(np.arccos(np.clip(z_axis[8], -1, 1)))
    return disp, tilt, warnings, d.qvel.copy()


def _check_settles(name, table):
    disp, tilt, warnings, qvel = _settle(build_object(name), table)
    assert not any(warnings), (name, warnings)
    assert disp < 0.003, (name, disp)
    assert tilt < 2.0, (name, tilt)
    # at rest: a box table's convex-convex contacts leave a slight rocking (< 0.1 rad/s, sub-degree)
    assert np.linalg.norm(qvel[:3]) < 5e-3 and np.linalg.norm(qvel[3:]) < 0.1, (name, qvel)


@pytest.mark.parametrize("name", SAMPLE)
def test_sample_settles_on_plane(name):
    _check_settles(name, "plane")


@pytest.mark.parametrize("name", SAMPLE[::3])
def test_sample_settles_on_box_table(name):
    _check_settles(name, "box")


@pytest.mark.slow
@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_every_object_settles(name):
    _check_settles(name, "plane")
    _check_settles(name, "box")


def test_add_object_places_mesh_and_inertia():
    o = build_object("mug_03")
    s = mujoco.MjSpec()
    pos, yaw = np.array([0.1, -0.2, 0.3]), 0.7
    add_object(s, o, pos=pos, name="thing", yaw_rad=yaw)
    m = s.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    gid = m.geom("thing_geom").id
    mid = m.geom_dataid[gid]
    v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    world = v @ d.geom_xmat[gid].reshape(3, 3).T + d.geom_xpos[gid]
    c, s_ = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
    expect = o.mesh.vertices @ rz.T + pos
    np.testing.assert_allclose(np.sort(world, axis=0)[[0, -1]], np.sort(expect, axis=0)[[0, -1]], atol=1e-7)
    bid = m.body("thing").id
    assert m.body_mass[bid] == pytest.approx(o.mass_kg)
    np.testing.assert_allclose(d.xipos[bid], rz @ o.com + pos, atol=1e-9)
    # inertia in the world frame equals R I R^T
    ximat = d.ximat[bid].reshape(3, 3)
    np.testing.assert_allclose(ximat @ np.diag(m.body_inertia[bid]) @ ximat.T, rz @ o.inertia @ rz.T,
                               atol=1e-12)
    assert m.jnt_type[m.joint("thing_free").id] == mujoco.mjtJoint.mjJNT_FREE


def _write_meshes(tmp_path):
    box = trimesh.creation.box(extents=(0.08, 0.05, 0.02))
    rot = trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3))
    box.apply_transform(rot)
    box.apply_translation([0.3, -0.1, 0.5])
    box.export(tmp_path / "tilted_box.stl")
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.02, sections=32)
    cyl.export(tmp_path / "puck.obj")
    (tmp_path / "notes.txt").write_text("not a mesh")
    return box


def test_user_mesh_folder_loads_in_stable_pose(tmp_path):
    _write_meshes(tmp_path)
    objs = load_mesh_folder(tmp_path)
    assert sorted(objs) == ["puck", "tilted_box"]
    b = objs["tilted_box"]
    assert b.family == "user"
    # the most probable resting pose of a flat box is its largest face down
    # (STL stores float32: micrometre tolerances), long side along x
    np.testing.assert_allclose(b.mesh.extents, [0.08, 0.05, 0.02], atol=1e-6)
    assert b.mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(b.com, [0, 0, 0.01], atol=1e-6)
    assert b.mass_kg == pytest.approx(DENSITY_KG_M3["user"] * 0.08 * 0.05 * 0.02, rel=1e-4)
    p = objs["puck"]
    assert p.mesh.extents[2] == pytest.approx(0.02, abs=1e-6)  # lies on a flat cap
    _check_plausible(p)
    disp, tilt, warnings, _ = _settle(b)
    assert not any(warnings) and disp < 0.003 and tilt < 2.0
    # resolve_objects mixes user names and defaults; get_object finds both
    assert resolve_objects("puck,box_00", mesh_dir=tmp_path) == ["puck", "box_00"]
    assert resolve_objects(3, mesh_dir=tmp_path) == ["puck", "tilted_box", "box_00"]
    assert get_object("puck", mesh_dir=tmp_path).mass_kg == pytest.approx(p.mass_kg)


def test_resolve_objects_counts_and_names():
    assert resolve_objects("3") == ["box_00", "cylinder_00", "bottle_00"]
    first = resolve_objects(len(FAMILIES))
    assert sorted(n.rsplit("_", 1)[0] for n in first) == sorted(FAMILIES)
    assert sorted(resolve_objects("all")) == sorted(OBJECT_NAMES)
    assert resolve_objects(["mug_01", "torus_06"]) == ["mug_01", "torus_06"]
    assert resolve_objects(" mug_01, torus_06 ") == ["mug_01", "torus_06"]


def _one_line(exc):
    msg = str(exc.value)
    assert "\n" not in msg and len(msg) > 20
    return msg


def test_errors_unknown_and_bad_selection():
    with pytest.raises(ValueError) as e:
        build_object("teapot_00")
    assert "python -m sim.envs.catalogue library" in _one_line(e)
    with pytest.raises(ValueError) as e:
        resolve_objects("box_00,teapot")
    assert "teapot" in _one_line(e)
    for bad in (0, "0", len(OBJECT_NAMES) + 1, [], "box_00,box_00"):
        with pytest.raises(ValueError) as e:
            resolve_objects(bad)
        _one_line(e)


def test_errors_bad_mesh_folders(tmp_path):
    with pytest.raises(ValueError) as e:
        load_mesh_folder(tmp_path / "missing")
    assert "folder" in _one_line(e)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError) as e:
        load_mesh_folder(tmp_path / "empty")
    assert "OBJ/STL" in _one_line(e)
    # names of library and generated objects are taken
    for stem in ("box_00", "gen_000001"):
        d = tmp_path / f"clash_{stem}"
        d.mkdir()
        trimesh.creation.box((0.04, 0.04, 0.04)).export(d / f"{stem}.stl")
        with pytest.raises(ValueError) as e:
            load_mesh_folder(d)
        assert "clashes" in _one_line(e) and stem in str(e.value)
    # unreadable
    d = tmp_path / "garbage"
    d.mkdir()
    (d / "junk.stl").write_bytes(b"\x00\x01 definitely not an stl")
    with pytest.raises(ValueError) as e:
        load_mesh_folder(d)
    _one_line(e)
    # empty files
    for fname, text in (("empty.obj", ""), ("empty.stl", "solid x\nendsolid x\n")):
        d = tmp_path / fname.replace(".", "_")
        d.mkdir()
        (d / fname).write_text(text)
        with pytest.raises(ValueError) as e:
            load_mesh_folder(d)
        assert "empty" in _one_line(e)
    # open tube: not watertight and not fillable
    d = tmp_path / "open"
    d.mkdir()
    tube = trimesh.creation.cylinder(radius=0.02, height=0.05, sections=24)
    keep = np.abs(tube.face_normals[:, 2]) < 0.5
    trimesh.Trimesh(tube.vertices, tube.faces[keep], process=False).export(d / "tube.stl")
    with pytest.raises(ValueError) as e:
        load_mesh_folder(d)
    assert "watertight" in _one_line(e)
    # millimetres instead of metres
    d = tmp_path / "mm"
    d.mkdir()
    trimesh.creation.box(extents=(80, 50, 20)).export(d / "big.stl")
    with pytest.raises(ValueError) as e:
        load_mesh_folder(d)
    assert "metres" in _one_line(e)
    # clash with a default name
    d = tmp_path / "clash"
    d.mkdir()
    trimesh.creation.box(extents=(0.05, 0.05, 0.05)).export(d / "box_00.stl")
    with pytest.raises(ValueError) as e:
        load_mesh_folder(d)
    _one_line(e)


def test_public_names_exist():
    import sim.envs.grasps as grasps
    import sim.envs.objects as objects
    for mod in (objects, grasps):
        for n in mod.__all__:
            assert hasattr(mod, n), (mod.__name__, n)


def test_deterministic_across_processes():
    """Seeding must not depend on the interpreter (e.g. Python's salted hash())."""
    import hashlib
    import os
    import subprocess
    import sys
    code = ("import hashlib; from sim.envs.objects import build_object; "
            "print(hashlib.sha256(build_object('glue_gun_04', 3).mesh.vertices.tobytes()).hexdigest())")
    env = dict(os.environ, PYTHONHASHSEED="12345")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    here = hashlib.sha256(build_object("glue_gun_04", 3).mesh.vertices.tobytes()).hexdigest()
    assert out.stdout.strip() == here


def test_catalogue_lists_the_library_without_warnings():
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "-m", "sim.envs.catalogue", "library"], cwd=root, capture_output=True,
                       text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(root)})
    assert r.returncode == 0 and "Warning" not in r.stderr, r.stderr
    assert r.stdout.split() == list(OBJECT_NAMES)
