"""The object library: procedural objects in 20 families (13 geometric and household shapes,
7 tool-like ones after the paper's daily tools), and user meshes.

Every object is a watertight trimesh in metres, in a stable resting pose with
its bottom at z = 0 and its centre of mass above the origin (com x = y = 0).
Sizes are drawn so that at least one horizontal width fits the gripper's
85 mm opening.  ``build_object(name, seed)`` is deterministic in (name, seed).
Objects made of parts (a handle and a head, jaws and grips) keep the parts with a
colour role each (``ObjectSpec.parts``), for the colour regions of sim.envs.looks.
Sources and derivation of every number: ``sim/assets/objects/README.md``.

List the default names with ``python -m sim.envs.catalogue library``.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import shapely.geometry as sg
import trimesh

from evgrasp.seeding import identity_seed
from sim.envs.objspec import ROLES, ObjectSpec, finalize
from sim.envs.procedural import build_generated, expand_generated, is_generated

__all__ = [
    "FAMILIES", "TOOL_FAMILIES", "OBJECT_NAMES", "PAPER_OBJECT_COUNT", "DENSITY_KG_M3", "MESH_SUFFIXES", "ROLES",
    "ObjectSpec",
    "build_object", "load_mesh_folder", "get_object", "resolve_objects", "add_object",
]

# Families in a fixed order; each has PER_FAMILY objects named f"{family}_{i:02d}".  New families go at
# the end (a family's position fixes where its objects come in the spread order of resolve_objects).
TOOL_FAMILIES = ("screwdriver", "brush", "pliers", "scissors", "clamp", "drill", "wheel")
FAMILIES = (
    "box", "cylinder", "bottle", "mug", "bowl", "hammer", "glue_gun", "spatula",
    "l_shape", "torus", "convex", "frustum", "prism",
) + TOOL_FAMILIES
PER_FAMILY = 7
OBJECT_NAMES = tuple(f"{fam}_{i:02d}" for fam in FAMILIES for i in range(PER_FAMILY))  # 20 x 7 = 140
# The size of the paper's Event-Stream dataset (Section II): the paper preset takes the first 91 objects
# of the spread order (resolve_objects), 4-5 of every family.
PAPER_OBJECT_COUNT = 91

# Uniform density per family, kg/m^3 (README: typical values of the material of
# the real object; hollow or filled objects use an average over the solid mesh).
DENSITY_KG_M3 = {
    "box": 500.0,        # cardboard box with contents / light wood
    "cylinder": 700.0,   # wooden dowel / filled can average
    "bottle": 600.0,     # plastic bottle, partly filled, averaged over the closed solid
    "mug": 2000.0,       # ceramic (the mesh is the hollow shell)
    "bowl": 1200.0,      # plastic / melamine shell
    "hammer": 1200.0,    # wood handle + metal head, averaged (toy-to-light-tool weight)
    "glue_gun": 600.0,   # hollow plastic housing averaged over the solid
    "spatula": 900.0,    # nylon / polypropylene
    "l_shape": 600.0,    # wood
    "torus": 1100.0,     # rubber ring
    "convex": 700.0,     # stone-like foam / wood block
    "frustum": 700.0,    # wood
    "prism": 650.0,      # wood
    "screwdriver": 1300.0,  # plastic handle + steel shaft, averaged
    "brush": 700.0,      # plastic handle and head; the bristle tufts' solid volume holds air
    "pliers": 2400.0,    # steel jaws + plastic grips, averaged and lightened (toy-to-light-tool weight)
    "scissors": 2000.0,  # steel blades + plastic rings, averaged
    "clamp": 2400.0,     # cast-iron C frame (7200) lightened: the toy-to-light-tool weight of the others
    "drill": 1000.0,     # hollow plastic housing, motor and battery, averaged over the solid
    "wheel": 1100.0,     # rubber tyre on a plastic hub
    "user": 700.0,       # default for user meshes
}
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off")


# ---------------------------------------------------------------- generators
# Each takes a Generator and returns a watertight mesh in a natural resting pose
# (bottom roughly at z = 0), or (mesh, parts) for an object of coloured parts (_assemble);
# finalize() normalises position and mass properties.

def _revolve(profile, sections=40) -> trimesh.Trimesh:
    """Solid of revolution about z of a (n, 2) [radius, z] profile that starts and ends on the axis."""
    m = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections)
    if m.volume < 0:
        m.invert()
    return m


def _cyl_x(radius, length, x0, z, sections=24) -> trimesh.Trimesh:
    """Cylinder along +x from x0 to x0 + length, axis at height z (lying on the table if z = radius)."""
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    m.apply_translation([x0 + length / 2, 0.0, z])
    return m


def _boxc(extents, centre) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def _union(parts) -> trimesh.Trimesh:
    return trimesh.boolean.union(parts, engine="manifold")


def _assemble(parts) -> tuple:
    """[(role, solid), ...] -> (their union, parts): an object of coloured parts."""
    return _union([m for _, m in parts]), tuple(parts)


def _slab(poly, z0, z1) -> trimesh.Trimesh:
    """A shapely polygon (x, y metres) extruded from z0 to z1."""
    m = trimesh.creation.extrude_polygon(poly, z1 - z0)
    m.apply_translation([0.0, 0.0, z0])
    return m


def _prism_x(n, apothem, length, x0, z0=0.0) -> trimesh.Trimesh:
    """A regular n-gon prism along +x from x0, lying on a flat face at height z0 (its axis at z0 + apothem)."""
    r = apothem / np.cos(np.pi / n)
    ang = -np.pi / 2 + np.pi / n + 2 * np.pi * np.arange(n) / n  # an edge centred straight down
    m = trimesh.creation.extrude_polygon(sg.Polygon(np.c_[r * np.cos(ang), r * np.sin(ang)]), length)
    m.apply_transform(np.array([[0, 0, 1, x0], [1, 0, 0, 0], [0, 1, 0, z0 + apothem], [0, 0, 0, 1.0]]))
    return m


def _bar(points, half_width) -> sg.Polygon:
    """A polyline (k, 2) thickened to a band of half_width with round ends (a handle, a shank)."""
    return sg.LineString(points).buffer(half_width, quad_segs=6)


def _gen_box(rng):
    x = rng.uniform(0.05, 0.12)
    y = rng.uniform(0.03, 0.075)  # across the narrow side: fits the 85 mm opening
    z = rng.uniform(0.03, 0.11)
    return _boxc((x, y, z), (0, 0, z / 2))


def _gen_cylinder(rng):
    r = rng.uniform(0.015, 0.038)
    h = rng.uniform(0.04, 0.14)
    m = trimesh.creation.cylinder(radius=r, height=h, sections=40)
    m.apply_translation([0, 0, h / 2])
    return m


def _gen_bottle(rng):
    r = rng.uniform(0.025, 0.037)
    h_body = rng.uniform(0.08, 0.14)
    h_sh = rng.uniform(0.02, 0.04)
    r_neck = rng.uniform(0.009, 0.014)
    h_neck = rng.uniform(0.015, 0.03)
    c = 0.003  # bottom chamfer
    top = h_body + h_sh + h_neck
    prof = [(0, 0), (r - c, 0), (r, c), (r, h_body), (r_neck, h_body + h_sh), (r_neck, top), (0, top)]
    return _revolve(prof)


def _gen_mug(rng):
    r = rng.uniform(0.03, 0.04)
    h = rng.uniform(0.07, 0.105)
    t = rng.uniform(0.003, 0.005)     # wall
    tb = rng.uniform(0.005, 0.008)    # bottom
    cup = _revolve([(0, 0), (r, 0), (r, h), (r - t, h), (r - t, tb), (0, tb)])
    rt = rng.uniform(0.005, 0.007)    # handle tube radius
    rh = rng.uniform(0.22, 0.3) * h   # handle major radius
    tor = trimesh.creation.torus(rh, rt, major_sections=32, minor_sections=12)
    tor.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # ring in the xz plane
    tor.apply_translation([r - t / 2, 0, h / 2])
    cavity = trimesh.creation.cylinder(radius=r - t, height=h, sections=40)
    cavity.apply_translation([0, 0, tb + h / 2 + 1e-4])
    outer = _union([trimesh.creation.cylinder(radius=r, height=h, sections=40).apply_translation([0, 0, h / 2]), tor])
    return trimesh.boolean.difference([outer, cavity], engine="manifold")


def _gen_bowl(rng):
    r_rim = rng.uniform(0.032, 0.041)   # rim diameter <= 82 mm: graspable across the rim
    r_foot = rng.uniform(0.45, 0.65) * r_rim
    h = rng.uniform(0.035, 0.06)
    t = rng.uniform(0.003, 0.005)
    lip = rng.uniform(0.005, 0.01)      # vertical band below the rim: horizontal normals for the plates
    tb = rng.uniform(0.004, 0.007)
    prof = [(0, 0), (r_foot, 0), (r_rim, h - lip), (r_rim, h), (r_rim - t, h), (r_rim - t, h - lip),
            (r_foot - t, tb), (0, tb)]
    return _revolve(prof, sections=48)


def _gen_hammer(rng):
    rh = rng.uniform(0.011, 0.016)
    lh = rng.uniform(0.17, 0.25)
    hx = rng.uniform(0.022, 0.032)      # head thickness along the handle
    hy = rng.uniform(0.07, 0.1)         # head length across
    hz = rng.uniform(max(2 * rh, 0.024), 0.034)
    handle = _cyl_x(rh, lh, 0.0, rh)
    head = _boxc((hx, hy, hz), (lh + hx / 2 - 0.004, 0, hz / 2))
    return _assemble([("handle", handle), ("metal", head)])


def _gen_glue_gun(rng):
    rb = rng.uniform(0.018, 0.024)
    lb = rng.uniform(0.13, 0.17)
    body = _cyl_x(rb, lb, 0.0, rb)
    gx, gy = rng.uniform(0.026, 0.034), rng.uniform(0.07, 0.09)
    gz = rng.uniform(0.6, 0.85) * 2 * rb
    grip = _boxc((gx, gy, gz), (0.3 * lb, -gy / 2 - 0.5 * rb, gz / 2))
    trig = _boxc((0.012, 0.025, 0.6 * gz), (0.3 * lb + gx / 2 + 0.01, -rb - 0.01, 0.3 * gz))
    noz = trimesh.creation.cone(radius=0.45 * rb, height=0.035, sections=20)
    noz.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    noz.apply_translation([lb - 0.002, 0, rb])
    return _assemble([("body", body), ("rubber", grip), ("accent", trig), ("metal", noz)])


def _gen_spatula(rng):
    rh = rng.uniform(0.008, 0.012)
    lh = rng.uniform(0.13, 0.19)
    tb = rng.uniform(0.004, 0.007)
    bx, by = rng.uniform(0.07, 0.1), rng.uniform(0.05, 0.075)
    handle = _cyl_x(rh, lh, 0.0, rh)
    neck = _boxc((0.03, 2 * rh, tb), (lh + 0.01, 0, tb / 2))
    blade = _boxc((bx, by, tb), (lh + 0.02 + bx / 2, 0, tb / 2))
    return _assemble([("handle", handle), ("body", neck), ("body", blade)])


def _gen_l_shape(rng):
    a, b = rng.uniform(0.06, 0.12), rng.uniform(0.05, 0.1)
    w = rng.uniform(0.022, 0.04)
    poly = sg.Polygon([(0, 0), (a, 0), (a, w), (w, w), (w, b), (0, b)])
    return trimesh.creation.extrude_polygon(poly, rng.uniform(0.015, 0.04))


def _gen_torus(rng):
    rr = rng.uniform(0.022, 0.03)
    rt = rng.uniform(0.007, min(0.013, 0.041 - rr))  # outer diameter <= 82 mm
    m = trimesh.creation.torus(rr, rt, major_sections=40, minor_sections=16)
    m.apply_translation([0, 0, rt])
    return m


def _gen_convex(rng):
    ax = np.array([rng.uniform(0.025, 0.05), rng.uniform(0.018, 0.034), rng.uniform(0.018, 0.04)])
    n = int(rng.integers(28, 48))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts = u * ax * rng.uniform(0.85, 1.0, size=(n, 1))
    hull = trimesh.convex.convex_hull(pts)
    tfs, probs = trimesh.poses.compute_stable_poses(hull)
    hull.apply_transform(tfs[int(np.argmax(probs))])
    # flatten the lowest 15% into a base: a broad support face (still convex), so it rests firmly
    v = hull.vertices.copy()
    z0 = v[:, 2].min() + 0.15 * np.ptp(v[:, 2])
    v[:, 2] = np.maximum(v[:, 2], z0)
    return trimesh.convex.convex_hull(v)


def _gen_frustum(rng):
    r0 = rng.uniform(0.025, 0.038)
    h = rng.uniform(0.05, 0.12)
    half_angle = np.radians(rng.uniform(3.0, 14.0))  # inside the friction cone of mu = 0.5 (26.6 deg)
    r1 = max(0.012, r0 - h * np.tan(half_angle))
    return _revolve([(0, 0), (r0, 0), (r1, h), (0, h)], sections=40)


def _gen_prism(rng):
    n = int(rng.choice([6, 8, 10, 12]))   # even: parallel opposite faces (antipodal)
    r = rng.uniform(0.02, 0.04)
    ang = np.arange(n) * 2 * np.pi / n
    poly = sg.Polygon(np.c_[r * np.cos(ang), r * np.sin(ang)])
    return trimesh.creation.extrude_polygon(poly, rng.uniform(0.03, 0.1))


# Tool-like families after the paper's daily tools (Section II: glue gun, pliers, brush, screwdriver, wheel).

def _gen_screwdriver(rng):
    n = int(rng.choice([6, 8]))          # hex / octagonal handle: it rests on a flat
    ra = rng.uniform(0.010, 0.014)       # handle apothem (half the width across flats)
    lh = rng.uniform(0.08, 0.115)        # handle
    rs = rng.uniform(0.0025, 0.004)      # shaft radius: a thin part
    ls = rng.uniform(0.06, 0.11)         # shaft
    sleeve = _prism_x(n, ra + 0.0012, 0.55 * lh, 0.2 * lh)  # rubber grip, 1.2 mm proud: the handle rests on it
    z = ra + 0.0012                      # axis height
    handle = _prism_x(n, ra, lh, 0.0, z - ra)
    ferrule = _cyl_x(0.62 * ra, 0.012, lh - 0.002, z, sections=20)
    shaft = _cyl_x(rs, ls, lh + 0.008, z, sections=16)
    tip_w = 2.6 * rs if rng.random() < 0.6 else 1.6 * rs   # flat blade or a narrower tip
    tip = _boxc((0.01, tip_w, 0.0012), (lh + 0.008 + ls + 0.004, 0.0, z))
    return _assemble([("handle", handle), ("rubber", sleeve), ("metal", ferrule), ("metal", shaft), ("metal", tip)])


def _gen_brush(rng):
    lh = rng.uniform(0.09, 0.13)         # handle, lying flat
    wh = rng.uniform(0.014, 0.02)
    th = rng.uniform(0.007, 0.011)
    lx, wy = rng.uniform(0.045, 0.065), rng.uniform(0.035, 0.05)   # head
    tz = rng.uniform(0.012, 0.018)
    handle = _slab(_bar([(0.0, 0.0), (lh, 0.0)], wh / 2), 0.0, th)
    head = _slab(sg.box(lh, -wy / 2, lh + lx, wy / 2).buffer(0.004, quad_segs=4), 0.0, tz)
    # bristle tufts on top of the head: a grid of thin cylinders (concavities between them)
    nx, ny = int(rng.integers(5, 8)), int(rng.integers(3, 5))
    rt = rng.uniform(0.0018, 0.0026)
    ht = rng.uniform(0.008, 0.014)
    tufts = []
    for x in np.linspace(lh + 0.006, lh + lx - 0.006, nx):
        for y in np.linspace(-wy / 2 + 0.006, wy / 2 - 0.006, ny):
            c = trimesh.creation.cylinder(radius=rt, height=ht + 0.001, sections=8)
            c.apply_translation([x, y, tz + ht / 2 - 0.0005])
            tufts.append(("accent", c))
    return _assemble([("handle", handle), ("body", head)] + tufts)


def _gen_pliers(rng):
    a = np.radians(rng.uniform(6.0, 13.0))    # half-angle between the handles
    lhd = rng.uniform(0.09, 0.125)            # handles, from the pivot
    wj = rng.uniform(0.014, 0.02)             # jaw width at the pivot
    lj = rng.uniform(0.025, 0.04)             # jaws
    tm = rng.uniform(0.008, 0.011)            # steel thickness
    tg = tm + rng.uniform(0.002, 0.004)       # grips are thicker: two heights
    rp = rng.uniform(0.008, 0.011)            # pivot
    bend = rng.uniform(-0.004, 0.006)         # handles bow outwards (> 0) or in
    tip = rng.uniform(0.003, 0.005)
    jaws = sg.Polygon([(0.0, -wj / 2), (lj, -tip / 2), (lj + 0.003, 0.0), (lj, tip / 2), (0.0, wj / 2)])
    slit = sg.box(0.45 * lj, -0.0006, lj + 0.004, 0.0006)   # the jaws' gap: a thin concavity
    arms, grips = [], []
    for side in (-1, 1):
        d = np.array([-np.cos(a), side * np.sin(a)])
        out = np.array([np.sin(a), side * np.cos(a)])   # away from the other handle
        pts = [(0.0, 0.0), tuple(0.5 * lhd * d + bend * out), tuple(lhd * d)]
        arms.append(_bar(pts, 0.0045))
        grips.append(_bar([pts[1], pts[2]], 0.0065))
    metal = jaws.difference(slit).union(sg.Point(0, 0).buffer(rp, quad_segs=8)).union(arms[0]).union(arms[1])
    parts = [("metal", _slab(metal, 0.0, tm))] + [("handle", _slab(g, 0.0, tg)) for g in grips]
    return _assemble(parts)


def _gen_scissors(rng):
    lb = rng.uniform(0.06, 0.095)             # blades, from the pivot
    wb = rng.uniform(0.012, 0.017)
    tb = rng.uniform(0.0025, 0.0035)          # thin steel
    tr = rng.uniform(0.006, 0.009)            # plastic rings: a second height
    blades = sg.Polygon([(-0.01, -wb / 2), (lb, -0.0012), (lb + 0.004, 0.0), (lb, 0.0012), (-0.01, wb / 2)])
    metal = blades.union(sg.Point(0, 0).buffer(0.006, quad_segs=6))
    rings = []
    dy = rng.uniform(0.011, 0.016)
    for side, scale in ((-1, 1.0), (1, rng.uniform(1.0, 1.35))):   # one finger ring often larger
        ro = rng.uniform(0.010, 0.013) * scale
        band = rng.uniform(0.0035, 0.005)
        cx = -rng.uniform(0.028, 0.038) - ro
        c = sg.Point(cx, side * dy).buffer(ro, quad_segs=12)
        hole = sg.Point(cx, side * dy).buffer(ro - band, quad_segs=12)
        shank = _bar([(-0.004, 0.0), (cx + 0.7 * ro, side * dy * 0.8)], 0.0042)
        rings.append(c.union(shank).difference(hole))
    # the blades sit at the rings' mid-height (moulded rings around the steel), clear of the table: with
    # blade tips on the table, MuJoCo's box-mesh contact let some of these long, thin hulls sink in
    blade = _slab(metal, (tr - tb) / 2, (tr + tb) / 2)
    return _assemble([("metal", blade)] + [("handle", _slab(r, 0.0, tr)) for r in rings])


def _gen_clamp(rng):
    ro = rng.uniform(0.032, 0.041)            # C frame outer radius (graspable across: <= 82 mm)
    band = rng.uniform(0.009, 0.013)
    tf = rng.uniform(0.012, 0.017)            # frame thickness
    half_gap = np.radians(rng.uniform(35.0, 50.0))   # half the opening of the C, towards +x
    ring = sg.Point(0, 0).buffer(ro, quad_segs=16).difference(sg.Point(0, 0).buffer(ro - band, quad_segs=16))
    wedge = sg.Polygon([(0, 0), (2 * ro * np.cos(half_gap), -2 * ro * np.sin(half_gap)),
                        (2 * ro, 0), (2 * ro * np.cos(half_gap), 2 * ro * np.sin(half_gap))])
    rm = ro - band / 2
    jaw = [(rm * np.cos(half_gap), s * rm * np.sin(half_gap)) for s in (-1, 1)]
    frame = ring.difference(wedge)
    for x, y in jaw:  # square bosses at the jaw ends
        frame = frame.union(sg.box(x - band * 0.6, y - band * 0.6, x + band * 0.6, y + band * 0.6))
    z = tf / 2
    rs = rng.uniform(0.0035, min(0.0055, z - 0.001))     # screw, above the table
    ls = rng.uniform(0.025, 0.04)                        # screw length past the lower jaw
    x_s, y_top = jaw[1][0], jaw[1][1] - 0.6 * band - 0.002
    y_end = jaw[0][1] - 0.6 * band - ls
    # (ends overlap the pad and the T bar: no coincident or tangent faces for the boolean union)
    screw = trimesh.creation.cylinder(radius=rs, height=y_top - 0.001 - y_end, sections=16)
    screw.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    screw.apply_translation([x_s, (y_top - 0.001 + y_end) / 2, z])
    pad = trimesh.creation.cylinder(radius=min(1.8 * rs, z - 0.0008), height=0.003, sections=16)  # swivel pad
    pad.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    pad.apply_translation([x_s, y_top - 0.0015, z])
    lt = rng.uniform(0.04, 0.055)                        # T handle through the screw's end
    rt = min(rs * 0.75, z - 0.0008)
    tbar = _cyl_x(rt, lt, x_s - lt / 2, z, sections=12)
    tbar.apply_translation([0.0, y_end + 0.5 * rt, 0.0])
    return _assemble([("body", _slab(frame, 0.0, tf)), ("metal", screw), ("metal", pad), ("handle", tbar)])


def _gen_drill(rng):
    rb = rng.uniform(0.021, 0.026)            # motor housing, lying along x
    lb = rng.uniform(0.12, 0.15)
    body = _cyl_x(rb, lb, 0.0, rb, sections=28)
    rc, lc = rng.uniform(0.5, 0.62) * rb, rng.uniform(0.025, 0.035)   # chuck
    chuck = _cyl_x(rc, lc, lb - 0.002, rb, sections=20)
    rbit, lbit = rng.uniform(0.002, 0.0035), rng.uniform(0.03, 0.055)  # bit: a thin part
    bit = _cyl_x(rbit, lbit, lb + lc - 0.002, rb, sections=12)
    gx, gy = rng.uniform(0.03, 0.036), rng.uniform(0.06, 0.075)       # grip, lying flat
    gz = rng.uniform(0.6, 0.75) * 2 * rb
    xg = 0.42 * lb
    grip = _boxc((gx, gy, gz), (xg, -gy / 2 - 0.5 * rb, gz / 2))
    bx, by = rng.uniform(0.055, 0.07), rng.uniform(0.028, 0.036)      # battery pack at the grip's end
    bz = rng.uniform(0.8, 0.95) * 2 * rb
    yb = -0.5 * rb - gy - by / 2 + 0.004
    battery = _boxc((bx, by, bz), (xg, yb, bz / 2))
    trig = _boxc((0.012, 0.022, 0.55 * gz), (xg + gx / 2 + 0.008, -rb - 0.008, 0.275 * gz))
    return _assemble([("body", body), ("rubber", chuck), ("metal", bit), ("rubber", grip),
                      ("accent", battery), ("accent", trig)])


def _gen_wheel(rng):
    ro = rng.uniform(0.03, 0.041)             # tyre outer radius (diameter <= 82 mm: graspable across)
    hw = rng.uniform(0.02, 0.032)             # tyre width, the wheel lying flat
    tt = rng.uniform(0.008, 0.012)            # tyre thickness
    c = rng.uniform(0.002, 0.004)             # rounded shoulders (a vertical band stays for the plates)
    rr = ro - tt                              # rim
    rh = rng.uniform(0.003, 0.006)            # axle hole
    rhub = rng.uniform(0.009, 0.013)
    hh = hw + rng.uniform(-0.004, 0.004)      # hub proud of or below the tyre
    tw = rng.uniform(0.004, 0.007)            # web between hub and rim, recessed from both faces
    zw = rng.uniform(0.3, 0.5) * hw
    tyre = _revolve([(rr, 0), (ro - c, 0), (ro, c), (ro, hw - c), (ro - c, hw), (rr, hw), (rr, 0)], sections=48)
    hub = _revolve([(rh, 0), (rhub, 0), (rhub, zw), (rr + 0.0005, zw), (rr + 0.0005, zw + tw), (rhub, zw + tw),
                    (rhub, hh), (rh, hh), (rh, 0)], sections=48)
    return _assemble([("rubber", tyre), ("metal", hub)])


_GENERATORS = {
    "box": _gen_box, "cylinder": _gen_cylinder, "bottle": _gen_bottle, "mug": _gen_mug,
    "bowl": _gen_bowl, "hammer": _gen_hammer, "glue_gun": _gen_glue_gun, "spatula": _gen_spatula,
    "l_shape": _gen_l_shape, "torus": _gen_torus, "convex": _gen_convex, "frustum": _gen_frustum,
    "prism": _gen_prism, "screwdriver": _gen_screwdriver, "brush": _gen_brush, "pliers": _gen_pliers,
    "scissors": _gen_scissors, "clamp": _gen_clamp, "drill": _gen_drill, "wheel": _gen_wheel,
}


# ---------------------------------------------------------------- normalisation

def _rng_for(name: str, seed: int) -> np.random.Generator:
    return np.random.default_rng(identity_seed(int(seed), name))


def _unknown(name) -> ValueError:
    return ValueError(f"unknown object {name!r}; list the names with `python -m sim.envs.catalogue library` "
                      f"(sim.envs.objects.OBJECT_NAMES) or pass mesh_dir for your own meshes")


def build_object(name: str, seed: int = 0) -> ObjectSpec:
    """The default object `name` (one of OBJECT_NAMES), deterministic in (name, seed)."""
    if name not in OBJECT_NAMES:
        raise _unknown(name)
    family = name.rsplit("_", 1)[0]
    rng = _rng_for(name, seed)
    mesh = _GENERATORS[family](rng)
    mesh, parts = mesh if isinstance(mesh, tuple) else (mesh, ())
    hue = rng.uniform(0, 1)
    # Saturated, darker than the light tabletop (0.78, 0.74, 0.66): the sensor sees luminance only, and
    # a mid-grey-green object on a beige table would give its outline almost no contrast.
    rgba = tuple(0.06 + 0.4 * np.clip(np.abs(((hue * 6 + np.array([0, 4, 2])) % 6) - 3) - 1, 0, 1)) + (1.0,)
    return finalize(name, family, mesh, DENSITY_KG_M3[family], rgba, parts)


# ---------------------------------------------------------------- user meshes

def _user_mesh_files(path) -> list[Path]:
    p = Path(path)
    if not p.is_dir():
        raise ValueError(f"mesh folder {str(p)!r} does not exist or is not a folder; pass a folder of OBJ/STL files")
    files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise ValueError(f"mesh folder {str(p)!r} holds no {'/'.join(MESH_SUFFIXES)} files; add OBJ/STL meshes in metres")
    return files


def _load_user_mesh(f: Path, density: float) -> ObjectSpec:
    """A user's mesh file -> ObjectSpec in its most probable resting pose.  Every problem is a one-line
    ValueError naming the file: unreadable, empty, non-finite, open, not one solid, flat, or not in metres."""
    try:
        raw = trimesh.load(str(f), force="mesh", process=False)  # as written: processing drops NaN vertices
        m = trimesh.load(str(f), force="mesh")
    except Exception as e:  # noqa: BLE001 - any reader failure is the same user error
        raise ValueError(f"cannot read mesh {str(f)!r} ({type(e).__name__}: {e}); save it as a valid OBJ/STL") from None
    if isinstance(raw, trimesh.Trimesh) and not np.isfinite(raw.vertices).all():
        raise ValueError(f"mesh {str(f)!r} has non-finite vertex coordinates (NaN or infinity); fix or re-export it")
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        if f.stat().st_size == 0:
            raise ValueError(f"mesh {str(f)!r} is empty (0 bytes); save a mesh with faces as OBJ/STL")
        if isinstance(m, trimesh.Trimesh) and len(m.vertices):
            raise ValueError(f"mesh {str(f)!r} has vertices but no faces; save a mesh with faces as OBJ/STL")
        raise ValueError(f"cannot read mesh {str(f)!r} (no vertices or faces found: not a valid "
                         f"{f.suffix.lstrip('.').upper()} file); save it as a valid OBJ/STL")
    m.merge_vertices()
    if not m.is_watertight:
        trimesh.repair.fill_holes(m)
    if not m.is_watertight:
        raise ValueError(f"mesh {str(f)!r} is not watertight; close its holes (e.g. in MeshLab or trimesh fill_holes)")
    if m.body_count > 1:
        raise ValueError(f"mesh {str(f)!r} holds {m.body_count} separate bodies; save one object per file")
    if m.extents.max() > 1.0:
        raise ValueError(f"mesh {str(f)!r} is {m.extents.max():.1f} m wide; meshes must be in metres "
                         f"(scale by 0.001 if it is in millimetres)")
    if not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)
    # A solid of less than 1 mm^3 (a flat or degenerate closed surface) has no stable pose: trimesh's search
    # for one never ends on a zero-volume mesh.
    with np.errstate(invalid="ignore", divide="ignore"):  # trimesh divides by the volume for the centre of mass
        volume = m.volume
    if not abs(volume) >= 1e-9:
        raise ValueError(f"mesh {str(f)!r} encloses no volume ({abs(volume) * 1e9:.3g} mm^3: flat or "
                         "degenerate); give a solid object")
    if m.volume < 0:
        m.invert()
    tfs, probs = trimesh.poses.compute_stable_poses(m)
    m.apply_transform(tfs[int(np.argmax(probs))])  # the most probable resting face down
    # yaw: long side of the footprint's minimum rotated rectangle along x
    rect = np.asarray(sg.MultiPoint(m.convex_hull.vertices[:, :2]).minimum_rotated_rectangle.exterior.coords)
    edges = np.diff(rect[:3], axis=0)
    e = edges[int(np.argmax(np.linalg.norm(edges, axis=1)))]
    m.apply_transform(trimesh.transformations.rotation_matrix(-np.arctan2(e[1], e[0]), [0, 0, 1]))
    return finalize(f.stem, "user", m, density, (0.7, 0.6, 0.5, 1.0))


def load_mesh_folder(path, density_kg_m3: float = DENSITY_KG_M3["user"]) -> dict[str, ObjectSpec]:
    """A folder of OBJ/STL/PLY/OFF meshes (metres) -> {file stem: ObjectSpec}, sorted by name.

    Each mesh is put in its most probable stable pose (trimesh.poses.compute_stable_poses),
    bottom at z = 0, com above the origin; uniform density `density_kg_m3`.
    """
    if not density_kg_m3 > 0:
        raise ValueError(f"density_kg_m3 must be positive, got {density_kg_m3}")
    out = {}
    for f in _user_mesh_files(path):
        if f.stem in OBJECT_NAMES or f.stem in out or is_generated(f.stem):
            raise ValueError(f"user mesh name {f.stem!r} ({f.name}) clashes with another object; rename the file")
        out[f.stem] = _load_user_mesh(f, density_kg_m3)
    return out


def get_object(name: str, seed: int = 0, mesh_dir=None) -> ObjectSpec:
    """A default object by name, a generated one (gen_000042, sim.envs.procedural), or a user mesh (file stem)
    from `mesh_dir`."""
    if name in OBJECT_NAMES:
        return build_object(name, seed)
    if is_generated(name):
        return build_generated(name, seed)
    if mesh_dir is not None:
        for f in _user_mesh_files(mesh_dir):
            if f.stem == name:
                return _load_user_mesh(f, DENSITY_KG_M3["user"])
    raise _unknown(name)


def resolve_objects(names_or_count, mesh_dir=None) -> list[str]:
    """Object selection -> list of names.

    An int or digit string n: the first n of the pool, where the pool is the user meshes
    (if `mesh_dir`) followed by the defaults spread over the families (box_00, cylinder_00, ...,
    prism_00, box_01, ...).  "all": the whole pool.  A list or comma-separated string of names:
    validated (defaults, generated names and user-mesh stems may be mixed), order kept; ``gen:A-B`` stands for
    the generated objects gen_A ... gen_B (sim.envs.procedural).
    """
    user = [f.stem for f in _user_mesh_files(mesh_dir)] if mesh_dir is not None else []
    spread = [f"{fam}_{i:02d}" for i in range(PER_FAMILY) for fam in FAMILIES]
    pool = user + spread
    sel = names_or_count
    if isinstance(sel, str):
        sel = sel.strip()
        if sel.lower() == "all":
            return pool
        if sel.isdigit():
            sel = int(sel)
        else:
            sel = [s.strip() for s in sel.split(",") if s.strip()]
    if isinstance(sel, (int, np.integer)) and not isinstance(sel, bool):
        n = int(sel)
        if not 1 <= n <= len(pool):
            raise ValueError(f"object count must be in 1..{len(pool)}, got {n}; pass a count, names, or 'all'")
        return pool[:n]
    names = [m for n in sel for m in (expand_generated(n) or [n])]  # gen:0-999 -> gen_000000 ... gen_000999
    if not names:
        raise ValueError("no objects selected; pass a count, 'all', or names such as 'box_00,mug_01'")
    for n in names:
        if n not in OBJECT_NAMES and n not in user and not is_generated(n):
            raise _unknown(n)
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate object names in {names}; give each object once")
    return names


# ---------------------------------------------------------------- MuJoCo

def add_object(spec: mujoco.MjSpec, obj: ObjectSpec, pos=(0.0, 0.0, 0.0), name: str = "object",
               yaw_rad: float = 0.0, friction=(1.0, 0.005, 0.0001)) -> mujoco.MjsBody:
    """Add `obj` to `spec` as a free body named `name` at `pos` (its bottom at pos z), rotated by `yaw_rad` about z.

    The mesh asset is passed as vertices/faces (no files); MuJoCo collides its convex hull,
    which is exact for resting on a table.  Mass and inertia are explicit (from the mesh).
    Assets are named f"{name}_mesh", the geom f"{name}_geom", the joint f"{name}_free".
    """
    mesh = spec.add_mesh()
    mesh.name = f"{name}_mesh"
    mesh.uservert = np.asarray(obj.mesh.vertices, dtype=np.float64).ravel().tolist()
    mesh.userface = np.asarray(obj.mesh.faces, dtype=np.int32).ravel().tolist()

    body = spec.worldbody.add_body()
    body.name = name
    body.pos = [float(v) for v in pos]
    body.quat = [np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)]
    j = body.add_freejoint()
    j.name = f"{name}_free"

    # Principal axes of the inertia (a right-handed frame) -> iquat, diagonal inertia.
    w, v = np.linalg.eigh(np.asarray(obj.inertia))
    if np.linalg.det(v) < 0:
        v[:, 0] = -v[:, 0]
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(v).ravel())
    body.explicitinertial = True
    body.mass = float(obj.mass_kg)
    body.ipos = [float(c) for c in obj.com]
    body.iquat = q.tolist()
    body.inertia = [float(c) for c in w]

    g = body.add_geom()
    g.name = f"{name}_geom"
    g.type = mujoco.mjtGeom.mjGEOM_MESH
    g.meshname = mesh.name
    g.rgba = list(obj.rgba)
    g.friction = list(friction)
    return body

