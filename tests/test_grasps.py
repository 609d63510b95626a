"""Grasp candidates, checked against an independent exact-section reference, analytic cubes and shapely."""
from __future__ import annotations

import numpy as np
import pytest
import shapely.geometry as sg
import trimesh

from evgrasp.markers import corners_to_grasp, grasp_to_corners
from sim.envs.grasps import BAD_REASONS, N_GOOD, GraspParams, Grasps, corners_in_world, grasp_candidates
from sim.envs.objects import FAMILIES, OBJECT_NAMES, ObjectSpec, build_object

P = GraspParams()
CONE = np.degrees(np.arctan(P.friction))
SAMPLE = [f"{fam}_{(i + 3) % 7:02d}" for i, fam in enumerate(FAMILIES)]


def _cube(side):
    m = trimesh.creation.box(extents=(side, side, side))
    m.apply_translation([0, 0, side / 2])
    rho = 500.0
    return ObjectSpec(name="cube", family="user", mesh=m, mass_kg=rho * side ** 3,
                      inertia=np.eye(3) * rho * side ** 5 / 6, com=np.array([0, 0, side / 2]))


class _Sections:
    """Reference first-touch: exact mesh sections (trimesh.intersections.mesh_plane) on a 0.5 mm height
    grid, each segment clipped to the plate strip analytically (a continuous strip, not sampled lines)."""

    def __init__(self, mesh, step=5e-4):
        self.mesh = mesh
        self.top = mesh.bounds[1, 2]
        self.cache = {}
        self.step = step

    def section(self, z):
        key = round(z, 7)
        if key not in self.cache:
            seg, faces = trimesh.intersections.mesh_plane(self.mesh, [0, 0, 1], [0, 0, z], return_faces=True)
            self.cache[key] = (np.asarray(seg)[:, :, :2], self.mesh.face_normals[faces])
        return self.cache[key]

    def first_touch(self, corners, z_line):
        """-> (lo, hi) along d from plate-1 edge midpoint, and per side a list of (u, angle_deg) of touching faces."""
        m1 = 0.5 * (corners[0, :2] + corners[1, :2])
        m2 = 0.5 * (corners[2, :2] + corners[3, :2])
        d = (m2 - m1) / np.linalg.norm(m2 - m1)
        e = np.array([-d[1], d[0]])
        half = 0.5 * np.linalg.norm(corners[1, :2] - corners[0, :2])
        z0 = max(P.min_height_m, z_line - P.finger_depth_m)
        zs = np.append(np.arange(z0, self.top, self.step), min(z_line, self.top - 1e-6))
        lo_side, hi_side = [], []
        for z in zs:
            seg, nrm = self.section(z)
            if len(seg) == 0:
                continue
            a, b = seg[:, 0] - m1, seg[:, 1] - m1
            sa, sb = a @ e, b @ e
            ua, ub = a @ d, b @ d
            # clip each segment to |s| <= half (parametric, exact)
            ds = sb - sa
            with np.errstate(divide="ignore", invalid="ignore"):
                l1 = np.where(np.abs(ds) > 1e-15, (-half - sa) / ds, -np.inf)
                l2 = np.where(np.abs(ds) > 1e-15, (half - sa) / ds, np.inf)
            lmin = np.clip(np.minimum(l1, l2), 0, 1)
            lmax = np.clip(np.maximum(l1, l2), 0, 1)
            inside_const = np.abs(ds) <= 1e-15
            ok = np.where(inside_const, np.abs(sa) <= half, lmax > lmin)
            for lam in (lmin, lmax):
                u = ua + lam * (ub - ua)
                cos = nrm[:, :2] @ d
                lo_side += list(zip(u[ok], np.degrees(np.arccos(np.clip(-cos[ok], -1, 1)))))
                hi_side += list(zip(u[ok], np.degrees(np.arccos(np.clip(cos[ok], -1, 1)))))
        if not lo_side:
            return None
        lo = min(u for u, _ in lo_side)
        hi = max(u for u, _ in hi_side)
        return lo, hi, lo_side, hi_side


def _best_angle(side, extreme, sign, tol):
    return min(a for u, a in side if sign * (u - extreme) <= tol)


def _check_rectangles(g: Grasps):
    assert g.corners.shape == (len(g), 4, 3)
    np.testing.assert_allclose(g.corners[..., 2], 0.0)
    cxywht = corners_to_grasp(g.corners[..., :2])
    np.testing.assert_allclose(cxywht[:, 3], P.plate_length_m, atol=1e-12)   # grasping edge = plate
    np.testing.assert_allclose(cxywht[:, 2], g.opening_m, atol=1e-12)        # auxiliary edge = opening
    # rectangles: the grasping edges are perpendicular to the auxiliary edges
    aux = g.corners[:, 2, :2] - g.corners[:, 0, :2]
    grip = g.corners[:, 1, :2] - g.corners[:, 0, :2]
    np.testing.assert_allclose(np.einsum("gk,gk->g", aux, grip), 0.0, atol=1e-12)
    assert set(g.reason) <= {"antipodal", *BAD_REASONS}
    assert all((r == "antipodal") == bool(ok) for r, ok in zip(g.reason, g.good))


def _check_against_reference(obj: ObjectSpec, g: Grasps, pos_tol=1e-3):
    ref = _Sections(obj.mesh)
    foot = sg.MultiPoint([tuple(p) for p in obj.mesh.vertices[:, :2]]).convex_hull
    for c, ok, why, w, z in zip(g.corners, g.good, g.reason, g.opening_m, g.height_m):
        rect = sg.Polygon(c[[0, 1, 3, 2], :2])
        if why == "off_object":
            assert not rect.intersects(foot), obj.name
            continue
        r = ref.first_touch(c, z)
        assert r is not None, (obj.name, why)
        lo, hi, lo_side, hi_side = r
        # the plates sit where the object is first touched: grasp edge 1 at u = 0, edge 2 at u = w
        assert abs(lo - 0.0) < pos_tol and abs(hi - w) < pos_tol, (obj.name, why, lo, hi, w)
        a_lo = _best_angle(lo_side, lo, 1, P.contact_tol_m + pos_tol)
        a_hi = _best_angle(hi_side, hi, -1, P.contact_tol_m + pos_tol)
        if ok:
            assert hi - lo <= P.max_opening_m + 1e-9, obj.name
            assert max(a_lo, a_hi) <= CONE, (obj.name, a_lo, a_hi)   # inside the friction cone
        elif why == "too_wide":
            assert hi - lo > P.max_opening_m, obj.name
        elif why == "unstable_axis":
            tight_lo = _best_angle(lo_side, lo, 1, P.contact_tol_m)
            tight_hi = _best_angle(hi_side, hi, -1, P.contact_tol_m)
            assert max(tight_lo, tight_hi) > CONE, (obj.name, tight_lo, tight_hi)


def test_long_bar_gets_every_default_good_grasp_spread_along_it():
    """A 200 x 30 x 30 mm bar: only lines across its short axes fit the 85 mm gripper, so every good grasp opens
    exactly 30 mm; there is room for N_GOOD spread ones (centres >= 6 mm or angles >= 12 deg apart) along it."""
    m = trimesh.creation.box(extents=(0.2, 0.03, 0.03))
    m.apply_translation([0, 0, 0.015])
    bar = ObjectSpec(name="bar", family="user", mesh=m, mass_kg=0.1, inertia=np.eye(3) * 1e-4,
                     com=np.array([0, 0, 0.015]))
    g = grasp_candidates(bar, np.random.default_rng(3))
    assert g.good.sum() == N_GOOD
    np.testing.assert_allclose(g.opening_m[g.good], 0.03, atol=1e-9)
    gr = corners_to_grasp(g.corners[g.good][..., :2])
    for i in range(N_GOOD):
        for j in range(i):
            dth = abs((gr[i, 4] - gr[j, 4] + 90) % 180 - 90)
            assert np.hypot(*(gr[i, :2] - gr[j, :2])) >= 0.006 - 1e-9 or dth >= 12.0 - 1e-9
    assert np.ptp(gr[:, 0]) > 0.1  # spread along the bar, not bunched at one place


def test_cube_good_grasps_open_exactly_its_side():
    side = 0.05
    obj = _cube(side)
    g = grasp_candidates(obj, np.random.default_rng(0), n_good=6, n_bad=6)
    _check_rectangles(g)
    assert g.good.sum() == 6
    np.testing.assert_allclose(g.opening_m[g.good], side, atol=1e-9)
    # closing along a face normal: theta in {0, 90} degrees, plates on the faces x or y = +-side/2
    th = corners_to_grasp(g.corners[g.good][..., :2])[:, 4]
    assert np.all(np.minimum(np.abs(th - 90), np.minimum(th, 180 - th)) < 1e-6)
    axis = np.where(np.abs(th - 90) < 1, 1, 0)                      # coordinate along the closing line
    plate_u = np.abs(g.corners[g.good][np.arange(len(axis)), :, axis])
    np.testing.assert_allclose(plate_u, side / 2, atol=1e-9)
    # a 50 mm cube fits the gripper along every line: no too_wide; unstable ones run near the diagonals
    bad = [r for r in g.reason if r != "antipodal"]
    assert len(bad) == 6 and "too_wide" not in bad and {"unstable_axis", "off_object"} <= set(bad)
    # an unstable line either runs near a diagonal (both faces at a corner outside the cone) or only
    # grazes the cube (the plate strip overlaps its footprint by less than a plate length)
    cube = sg.box(-side / 2, -side / 2, side / 2, side / 2)
    for c, r in zip(g.corners, g.reason):
        if r == "unstable_axis":
            t = corners_to_grasp(c[None, :, :2])[0, 4] % 90
            overlap = sg.Polygon(c[[0, 1, 3, 2], :2]).intersection(cube).area / sg.Polygon(c[[0, 1, 3, 2], :2]).area
            assert abs(t - 45) < 45 - CONE or overlap < 0.5, (t, overlap)
    _check_against_reference(obj, g)


def test_cube_wider_than_gripper_has_no_good_grasp():
    obj = _cube(0.1)
    g = grasp_candidates(obj, np.random.default_rng(1))
    assert not g.good.any()
    assert "too_wide" in g.reason
    assert np.all(g.opening_m[np.array(g.reason) == "too_wide"] > P.max_opening_m)
    _check_against_reference(obj, g)


@pytest.mark.parametrize("name", ["box_01", "mug_02", "hammer_03", "bowl_04", "torus_05", "glue_gun_01",
                                  "bottle_06"])
def test_sample_grasps_match_reference(name):
    obj = build_object(name)
    g = grasp_candidates(obj, np.random.default_rng(5))
    _check_rectangles(g)
    _check_against_reference(obj, g)


@pytest.mark.parametrize("name", SAMPLE)
def test_sample_objects_have_good_and_bad(name):
    g = grasp_candidates(build_object(name), np.random.default_rng(0))
    _check_rectangles(g)
    assert g.good.sum() >= 1 and (~g.good).sum() >= 1, (name, g.reason)
    assert np.all(g.opening_m[g.good] <= P.max_opening_m)
    assert np.all(g.angle_deg[g.good] <= CONE)


@pytest.mark.slow
@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_every_object_has_good_and_bad_matching_reference(name):
    obj = build_object(name)
    g = grasp_candidates(obj, np.random.default_rng(0))
    _check_rectangles(g)
    assert g.good.sum() >= 3 and (~g.good).sum() >= 3, (name, g.reason)
    _check_against_reference(obj, g)


def test_user_polygon_prism_opens_across_flats(tmp_path):
    """A 32-gon puck from a user STL: antipodal grasps close on parallel faces, opening 2 r cos(pi/32)."""
    from sim.envs.objects import load_mesh_folder
    r = 0.03
    trimesh.creation.cylinder(radius=r, height=0.025, sections=32).export(tmp_path / "puck.stl")
    obj = load_mesh_folder(tmp_path)["puck"]
    g = grasp_candidates(obj, np.random.default_rng(2))
    assert g.good.sum() == 6
    np.testing.assert_allclose(g.opening_m[g.good], 2 * r * np.cos(np.pi / 32), atol=2e-6)  # float32 STL
    assert "too_wide" not in g.reason  # 60 mm across corners < 85 mm
    assert np.all(np.diff(np.max(g.angle_deg[g.good], axis=1)) >= 0)  # best first


def test_deterministic_given_rng():
    obj = build_object("l_shape_02")
    a = grasp_candidates(obj, np.random.default_rng(9))
    b = grasp_candidates(obj, np.random.default_rng(9))
    np.testing.assert_array_equal(a.corners, b.corners)
    assert a.reason == b.reason
    c = grasp_candidates(obj, np.random.default_rng(10))
    assert c.corners.shape != a.corners.shape or not np.allclose(c.corners, a.corners)


def test_counts_and_input_unchanged():
    obj = build_object("cylinder_02")
    v = obj.mesh.vertices.copy()
    g = grasp_candidates(obj, np.random.default_rng(0), n_good=2, n_bad=4)
    assert g.good.sum() == 2 and (~g.good).sum() == 4
    np.testing.assert_array_equal(obj.mesh.vertices, v)
    g0 = grasp_candidates(obj, np.random.default_rng(0), n_good=0, n_bad=0)
    assert g0.corners.shape == (0, 4, 3) and g0.good.shape == (0,)


def test_corners_in_world():
    c = np.array([[[0.01, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]]])
    w = corners_in_world(c, pos=(1.0, 2.0, 0.5), yaw_rad=np.pi / 2)
    np.testing.assert_allclose(w[0, 0], [1.0, 2.01, 0.5], atol=1e-12)
    np.testing.assert_allclose(w[0, 1], [0.98, 2.0, 0.5], atol=1e-12)


def test_bad_params_and_inputs():
    for kw in (dict(max_opening_m=0), dict(friction=-0.1), dict(plate_length_m=0), dict(n_samples=2),
               dict(min_opening_m=0.1)):
        with pytest.raises(ValueError) as e:
            GraspParams(**kw)
        assert "\n" not in str(e.value) and "GraspParams" in str(e.value)
    with pytest.raises(ValueError) as e:
        grasp_candidates(build_object("box_00"), 0)
    assert "Generator" in str(e.value)


def test_is_antipodal_on_a_cube():
    """Across the middle of a 50 mm cube along a face normal: good; along the diagonal (contact normals 45 deg
    off the line, outside the friction cone) or beside the cube: not."""
    from sim.envs.grasps import is_antipodal
    obj = _cube(0.05)

    def rect(cx, cy, theta_deg, opening=0.06, plate=0.02):
        return grasp_to_corners(np.array([cx, cy, opening, plate, theta_deg]))

    assert is_antipodal(obj, rect(0, 0, 0))
    assert is_antipodal(obj, rect(0.005, -0.008, 90))
    assert not is_antipodal(obj, rect(0, 0, 45))
    assert not is_antipodal(obj, rect(0.2, 0.2, 0))
