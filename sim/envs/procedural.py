"""Procedural objects without limit: ``gen_000042`` is the object drawn from seed 42.

Each draw picks a kind and builds it from parts with trimesh (booleans by manifold3d):

- ``tool``: a lying handle (cylinder, box or tapered), an optional shaft, and a head at a joint angle
  and offset: a box or cylinder head (hammer, mallet), open jaws (wrench, pliers), a ring (ring
  spanner), a thin blade (knife, spatula, scraper) or a ball;
- ``revolved``: a random profile turned about z (bottle, vase, spool), optionally hollowed (cup);
- ``extrusion``: a random outline (star-shaped, or a union of discs and bars) extruded, optionally
  with holes (brackets, plates, cutters);
- ``superquadric``: Barr's superquadric (Barr 1981) with random exponents, its bottom cut flat;
- ``swept``: a round or flat bar swept along a random planar curve lying on the table (hook, S-bar).

A draw is kept when it is one watertight solid of positive volume, rests stably (its centre of mass
at least 2 mm inside its support polygon), fits the wrist camera's view (``GenLimits``) and
has at least ``min_good`` good and one bad grasp by :func:`sim.envs.grasps.grasp_candidates`;
otherwise the next attempt of the same seed is drawn (``SeedSequence([seed, object_seed, attempt])``),
so every seed yields an object, the same one on every machine.  Meshes are put in a canonical vertex
and face order, so the bytes do not depend on the boolean engine's internal order.

Difficulty (:func:`difficulty`): ``1 - share of antipodal lines that are good grasps``, over
surface points drawn uniformly by area (a cube: 1 - 4/6 of its surface has horizontal normals ~ 0.33;
a thin blade: its rim only, ~ 0.9), and the shape complexity of EGAD (Morrison, Corke and Leitner,
"EGAD! an Evolved Grasping Analysis Dataset for diversity and reproducibility in robotic
manipulation", RA-L 2020): the entropy (bits) of the distribution of local curvature over the
surface.  ``python -m sim.envs.catalogue list 0-99 --difficulty 0.5 0.8`` lists the names in a band;
``python -m sim.envs.catalogue figure`` draws docs/figures/procedural_objects.png.
"""
from __future__ import annotations

import dataclasses
import functools
import re

import numpy as np
import shapely.affinity as sa
import shapely.geometry as sg
import shapely.ops as so
import trimesh

from .objspec import ObjectSpec, finalize

__all__ = ["PREFIX", "KINDS", "GenLimits", "GenInfo", "gen_name", "is_generated", "parse_generated",
           "expand_generated", "build_generated", "describe", "generated_info", "difficulty", "shape_complexity",
           "select_generated"]

PREFIX = "gen_"
KINDS = ("tool", "revolved", "extrusion", "superquadric", "swept")
KIND_WEIGHTS = (0.36, 0.18, 0.22, 0.12, 0.12)  # tools and household objects, tools most varied
_NAME = re.compile(r"gen_(\d{6,})")
_RANGE = re.compile(r"gen:(\d+)(?:-(\d+))?")
MAX_ATTEMPTS = 64
# Uniform densities, kg/m^3: wood, plastic and tool averages, typical values as in sim/assets/objects/README.md.
DENSITY_KG_M3 = {"tool": 1100.0, "revolved": 650.0, "extrusion": 700.0, "superquadric": 700.0, "swept": 900.0}


@dataclasses.dataclass(frozen=True)
class GenLimits:
    """What a kept object must satisfy.

    max_radius_m: footprint radius about the com: the camera at 0.32 m sees about +-0.118 m across its
    short image side (180 px / 2 / 243.2 px * 0.32 m, sim/envs/rig.py), the footprint centre at the centre.
    max_height_m: tallest object (the default family bottles reach 0.21 m).
    min_volume_m3 / mass range: a solid you can pick up (the families' masses span 0.005-1.5 kg).
    support_margin_m: the com at least this far inside the support polygon (tests/test_objects.py).
    min_good: good grasps the labeller must find (a margin over the rig's one: episodes draw their own rng).
    """

    max_radius_m: float = 0.115
    max_height_m: float = 0.16
    min_volume_m3: float = 2e-6
    min_mass_kg: float = 0.005
    max_mass_kg: float = 1.5
    support_margin_m: float = 0.002
    min_good: int = 4


@dataclasses.dataclass(frozen=True)
class GenInfo:
    """How a generated object was drawn: its kind, parts, the attempt kept, and its difficulty measures."""

    name: str
    seed: int
    kind: str
    parts: tuple
    attempt: int
    difficulty: float
    complexity_bits: float


# ---------------------------------------------------------------- names

def gen_name(seed: int) -> str:
    """gen_000042 for seed 42."""
    if int(seed) < 0:
        raise ValueError(f"generated-object seeds are >= 0, got {seed}")
    return f"{PREFIX}{int(seed):06d}"


def is_generated(name) -> bool:
    return isinstance(name, str) and _NAME.fullmatch(name) is not None


def parse_generated(name: str) -> int:
    """gen_000042 -> 42."""
    m = _NAME.fullmatch(name) if isinstance(name, str) else None
    if m is None:
        raise ValueError(f"{name!r} is not a generated-object name; write gen_000042 (six or more digits)")
    return int(m.group(1))


MAX_RANGE = 1_000_000  # names one gen:A-B may expand to (a list of them is built)


def expand_generated(spec: str) -> list[str] | None:
    """'gen:0-999' -> [gen_000000, ..., gen_000999] (inclusive), 'gen:42' -> [gen_000042]; None if not that spelling."""
    if not isinstance(spec, str) or not spec.startswith("gen:"):
        return None
    m = _RANGE.fullmatch(spec.strip())
    if m is None:
        raise ValueError(f"bad generated-object range {spec!r}; write gen:A-B (inclusive seeds, e.g. gen:0-999) "
                         "or gen:N")
    a = int(m.group(1))
    b = int(m.group(2)) if m.group(2) is not None else a
    if b < a:
        raise ValueError(f"generated-object range {spec!r} is empty; write gen:A-B with A <= B")
    if b - a + 1 > MAX_RANGE:
        raise ValueError(f"generated-object range {spec!r} names {b - a + 1:,} objects; a run takes at most "
                         f"{MAX_RANGE:,}: split the range")
    return [gen_name(i) for i in range(a, b + 1)]


# ---------------------------------------------------------------- parts (each lying with its bottom at z = 0)

def _cyl_x(r, length, x0=0.0, sections=24):
    m = trimesh.creation.cylinder(radius=r, height=length, sections=sections)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    m.apply_translation([x0 + length / 2, 0.0, r])
    return m


def _frustum_x(r0, r1, length, x0=0.0, sections=24):
    m = trimesh.creation.revolve([(0, 0), (r0, 0), (r1, length), (0, length)], sections=sections)
    if m.volume < 0:
        m.invert()
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    m.apply_translation([x0, 0.0, max(r0, r1)])
    return m


def _box(extents, centre):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def _extrude(poly, height):
    poly = sg.polygon.orient(poly, 1.0)
    return trimesh.creation.extrude_polygon(poly, height)


def _place(mesh, x, y, yaw):
    """Turn about z by yaw and move by (x, y)."""
    m = mesh.copy()
    m.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    m.apply_translation([x, y, 0.0])
    return m


def _union(parts):
    return trimesh.boolean.union(parts, engine="manifold") if len(parts) > 1 else parts[0]


def _outline_star(rng, r_mean, n):
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = r_mean * rng.uniform(0.55, 1.0, n)
    return sg.Polygon(np.c_[r * np.cos(ang), r * np.sin(ang)]).buffer(0)


def _outline_blobs(rng, size):
    shapes = []
    for _ in range(int(rng.integers(2, 5))):
        c = rng.uniform(-0.5, 0.5, 2) * size
        if rng.random() < 0.5:
            shapes.append(sg.Point(*c).buffer(rng.uniform(0.12, 0.3) * size, 16))
        else:
            bar = sg.box(-0.5, -0.5, 0.5, 0.5)
            bar = sa.scale(bar, rng.uniform(0.4, 1.0) * size, rng.uniform(0.1, 0.3) * size)
            shapes.append(sa.translate(sa.rotate(bar, rng.uniform(0, 180)), *c))
    return so.unary_union(shapes)


def _largest(poly):
    if isinstance(poly, sg.MultiPolygon):
        poly = max(poly.geoms, key=lambda p: p.area)
    return poly


# ---------------------------------------------------------------- kinds: rng -> (mesh, parts)

def _head(rng, kind, x_end, z_max):
    """A head at the handle's end (x = x_end), lying on the table, its own frame before the joint."""
    if kind == "box":
        hx, hy = rng.uniform(0.018, 0.035), rng.uniform(0.05, 0.1)
        hz = rng.uniform(0.018, min(0.04, z_max))
        return _box((hx, hy, hz), (x_end + hx / 2, 0, hz / 2))
    if kind == "cylinder":
        r, length = rng.uniform(0.012, 0.025), rng.uniform(0.05, 0.09)
        m = trimesh.creation.cylinder(radius=r, height=length, sections=24)
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
        m.apply_translation([x_end + r, 0, r])
        return m
    if kind == "jaw":
        w, depth, gap = rng.uniform(0.035, 0.06), rng.uniform(0.03, 0.05), rng.uniform(0.012, 0.025)
        outer = sg.box(0, -w / 2, depth, w / 2)
        slot = sg.box(depth * rng.uniform(0.3, 0.5), -gap / 2, depth + 0.01, gap / 2)
        return _extrude(sa.translate(outer.difference(slot), x_end - 0.004, 0), rng.uniform(0.006, 0.015))
    if kind == "ring":
        ro = rng.uniform(0.016, 0.03)
        ri = ro * rng.uniform(0.45, 0.7)
        ring = sg.Point(ro, 0).buffer(ro, 32).difference(sg.Point(ro, 0).buffer(ri, 32))
        return _extrude(sa.translate(ring, x_end - 0.004, 0), rng.uniform(0.006, 0.014))
    if kind == "blade":
        length, w0, w1 = rng.uniform(0.05, 0.1), rng.uniform(0.015, 0.03), rng.uniform(0.01, 0.06)
        tip = rng.uniform(0.0, 0.4)
        pts = [(0, -w0 / 2), (length * (1 - tip), -w1 / 2), (length, rng.uniform(-0.3, 0.3) * w1),
               (length * (1 - tip * rng.uniform(0, 1)), w1 / 2), (0, w0 / 2)]
        blade = sg.Polygon(pts).buffer(0)
        return _extrude(sa.translate(_largest(blade), x_end - 0.005, 0), rng.uniform(0.002, 0.005))
    r = rng.uniform(0.015, 0.028)  # ball
    m = trimesh.creation.icosphere(subdivisions=2, radius=r)
    m.apply_translation([x_end + 0.7 * r, 0, r])
    return m


def _gen_tool(rng):
    style = str(rng.choice(["cylinder", "box", "tapered"]))
    r = rng.uniform(0.007, 0.016)
    length = rng.uniform(0.07, 0.15)
    if style == "cylinder":
        handle = _cyl_x(r, length)
    elif style == "box":
        handle = _box((length, 2 * r * rng.uniform(0.8, 1.6), 2 * r), (length / 2, 0, r))
    else:
        handle = _frustum_x(r, r * rng.uniform(0.5, 0.9), length)
    parts, meshes, x = [f"handle:{style}"], [handle], length - 0.003
    if rng.random() < 0.45:
        rs = rng.uniform(0.003, min(0.007, r))
        ls = rng.uniform(0.03, 0.08)
        meshes.append(_cyl_x(rs, ls + 0.006, x - 0.003))
        parts.append("shaft")
        x += ls
    head = str(rng.choice(["box", "cylinder", "jaw", "ring", "blade", "ball"]))
    h = _head(rng, head, 0.0, 0.04)
    joint = rng.uniform(-0.5, 0.5) if head in ("jaw", "ring", "blade") else rng.uniform(-0.15, 0.15)
    meshes.append(_place(h, x, rng.uniform(-0.3, 0.3) * r, joint))
    parts.append(f"head:{head}")
    if rng.random() < 0.3:  # a second head at the other end (double-ended spanner, hammer with a claw)
        other = str(rng.choice(["jaw", "ring", "box"]))
        meshes.append(_place(_head(rng, other, 0.0, 0.04), 0.003, 0.0, np.pi + rng.uniform(-0.4, 0.4)))
        parts.append(f"head:{other}")
    return _union(meshes), tuple(parts)


def _gen_revolved(rng):
    n = int(rng.integers(3, 7))
    h = rng.uniform(0.03, 0.15)
    z = np.sort(rng.uniform(0, h, n - 2))
    z = np.concatenate([[0.0], z, [h]])
    r = rng.uniform(0.012, 0.04, n)
    r[0] = rng.uniform(0.015, 0.05)  # a base that may be wider than the gripper, with a narrower body
    prof = [(0.0, 0.0)] + [(float(a), float(b)) for a, b in zip(r, z)] + [(0.0, h)]
    solid = trimesh.creation.revolve(prof, sections=40)
    if solid.volume < 0:
        solid.invert()
    parts = [f"profile:{n}"]
    if rng.random() < 0.35 and r.min() > 0.014:  # hollow: a cup or a pot
        t = rng.uniform(0.003, 0.006)
        tb = rng.uniform(0.004, 0.01)
        inner = trimesh.creation.revolve([(0.0, tb)] + [(float(a - t), float(max(b, tb))) for a, b in zip(r, z)][1:]
                                         + [(0.0, h + 0.01)], sections=40)
        if inner.volume < 0:
            inner.invert()
        solid = trimesh.boolean.difference([solid, inner], engine="manifold")
        parts.append("hollow")
    return solid, tuple(parts)


def _gen_extrusion(rng):
    if rng.random() < 0.5:
        poly, parts = _outline_star(rng, rng.uniform(0.025, 0.07), int(rng.integers(5, 12))), ["outline:star"]
    else:
        poly, parts = _outline_blobs(rng, rng.uniform(0.06, 0.16)), ["outline:blobs"]
    poly = _largest(poly.buffer(rng.uniform(0.0, 0.004)))
    for _ in range(int(rng.integers(0, 3))):  # holes
        c = sg.Point(*rng.uniform(-0.03, 0.03, 2))
        hole = c.buffer(rng.uniform(0.004, 0.012), 16)
        if poly.buffer(-0.004).contains(hole):
            poly = poly.difference(hole)
            parts.append("hole")
    return _extrude(_largest(poly), rng.uniform(0.004, 0.07)), tuple(parts)


def _gen_superquadric(rng):
    a = rng.uniform(0.02, 0.06, 3) * [1.0, 0.8, 1.0]
    e1, e2 = rng.uniform(0.25, 1.8, 2)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    u = sphere.vertices
    f = (np.abs(u[:, 0] / a[0]) ** (2 / e2) + np.abs(u[:, 1] / a[1]) ** (2 / e2)) ** (e2 / e1) \
        + np.abs(u[:, 2] / a[2]) ** (2 / e1)
    m = trimesh.Trimesh(u * f[:, None] ** (-e1 / 2), sphere.faces, process=False)
    m.apply_translation([0, 0, a[2]])
    return m, (f"superquadric:{e1:.2f},{e2:.2f}",)


def _gen_swept(rng):
    n = int(rng.integers(3, 6))
    length = rng.uniform(0.08, 0.2)
    x = np.linspace(0, length, n)
    y = np.cumsum(rng.uniform(-0.5, 0.5, n)) * length / n
    curve = sg.LineString(np.c_[x, y - y.mean()])
    r = rng.uniform(0.005, 0.013)
    if rng.random() < 0.5:  # a flat bar: the curve buffered and extruded
        return _extrude(_largest(curve.buffer(r, 8)), rng.uniform(0.004, 2 * r)), ("bar:flat",)
    dense = np.array([curve.interpolate(t, normalized=True).coords[0] for t in np.linspace(0, 1, 6 * n)])
    path = np.c_[dense, np.full(len(dense), r)]
    m = trimesh.creation.sweep_polygon(sg.Point(0, 0).buffer(r, 6), path)
    if m.volume < 0:
        m.invert()
    return m, ("bar:round",)


_KINDS = {"tool": _gen_tool, "revolved": _gen_revolved, "extrusion": _gen_extrusion,
          "superquadric": _gen_superquadric, "swept": _gen_swept}


# ---------------------------------------------------------------- checks and canonical form

def _cut(mesh, z_cut):
    """Cut the bottom flat at z_cut and lower it to z = 0: a lying cylinder then rests on a strip, a
    superquadric on a face (a support polygon of positive area)."""
    big = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    big.apply_translation([0, 0, 1.0 + z_cut])
    out = trimesh.boolean.intersection([mesh, big], engine="manifold")
    v = out.vertices - [0.0, 0.0, z_cut]
    v[np.abs(v[:, 2]) < 1e-7, 2] = 0.0  # the cut face exactly at z = 0 (the engine leaves ~1e-10)
    return trimesh.Trimesh(v, out.faces, process=False)


def _canonical(mesh) -> trimesh.Trimesh:
    """The same solid in a fixed vertex order (lexicographic) and face order, each face rotated to start
    at its smallest index: bytes independent of the order a boolean engine produced."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]))
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    f = inv[f]
    k = np.argmin(f, axis=1)
    f = np.stack([f[np.arange(len(f)), (k + j) % 3] for j in range(3)], axis=1)
    f = f[np.lexsort((f[:, 2], f[:, 1], f[:, 0]))]
    return trimesh.Trimesh(v[order], f, process=False)


def _check(mesh, limits: GenLimits):
    """None if the mesh may be kept, else why not (a short string)."""
    if len(mesh.faces) == 0 or not mesh.is_watertight:
        return "not watertight"
    if mesh.body_count != 1:
        return "several bodies"
    if not mesh.volume >= limits.min_volume_m3:
        return "too small"
    com = mesh.center_mass
    rad = np.linalg.norm(mesh.vertices[:, :2] - com[:2], axis=1).max()
    if rad > limits.max_radius_m or mesh.extents[2] > limits.max_height_m:
        return "outside the view"
    bottom = mesh.vertices[mesh.vertices[:, 2] < mesh.bounds[0, 2] + 1e-6, :2]
    support = sg.MultiPoint([tuple(p) for p in bottom]).convex_hull
    if not support.buffer(-limits.support_margin_m).contains(sg.Point(com[0], com[1])):
        return "unstable"
    return None


def _colour(rng):
    """A saturated colour darker than the light tabletop (the sensor sees luminance only; see objects.py)."""
    import colorsys
    return colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.6, 0.9), rng.uniform(0.3, 0.55)) + (1.0,)


def _rng(seed, object_seed, attempt, *stream) -> np.random.Generator:
    """The draw of one attempt (stream 1: its grasp check, 2: its difficulty measures); no global state."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(object_seed), int(attempt), *stream]))


def _draw(seed: int, object_seed: int, limits: GenLimits):
    from .grasps import grasp_candidates

    name = gen_name(seed)
    for attempt in range(MAX_ATTEMPTS):
        rng = _rng(seed, object_seed, attempt)
        kind = str(rng.choice(KINDS, p=KIND_WEIGHTS))
        try:
            mesh, parts = _KINDS[kind](rng)
        except (ValueError, IndexError, RuntimeError):  # a degenerate outline or boolean: draw again
            continue
        mesh = mesh.copy()
        mesh.merge_vertices()
        if not mesh.is_watertight or mesh.volume <= 0:
            continue
        mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
        z_cut = rng.uniform(0.1, 0.25) * mesh.extents[2] if kind == "superquadric" else rng.uniform(8e-4, 1.5e-3)
        mesh = _cut(mesh, z_cut)
        if kind in ("tool", "swept", "extrusion") or rng.random() < 0.5:  # a random heading on the table
            mesh.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 0, 1]))
        mesh = _canonical(mesh)
        if _check(mesh, limits) is not None:
            continue
        rgba = _colour(rng)
        obj = finalize(name, "gen", mesh, DENSITY_KG_M3[kind], rgba)
        obj = dataclasses.replace(obj, mesh=_canonical(obj.mesh))
        if not limits.min_mass_kg <= obj.mass_kg <= limits.max_mass_kg:
            continue
        g = grasp_candidates(obj, _rng(seed, object_seed, attempt, 1))
        if int(g.good.sum()) >= limits.min_good and int((~g.good).sum()) >= 1:
            return obj, kind, parts, attempt
    # seeds 0-199 needed at most 3 redraws
    raise RuntimeError(f"no valid object in {MAX_ATTEMPTS} attempts for seed {seed}; report this seed")


@functools.lru_cache(maxsize=32)
def _cached(seed: int, object_seed: int, limits: GenLimits):
    return _draw(seed, object_seed, limits)


def build_generated(name: str, seed: int = 0, limits: GenLimits = GenLimits()) -> ObjectSpec:
    """The generated object `name` (gen_000042), deterministic in (name, seed); family "gen"."""
    return _cached(parse_generated(name), int(seed), limits)[0]


def describe(name: str, seed: int = 0, limits: GenLimits = GenLimits()) -> tuple:
    """(kind, parts, attempt kept) of a generated object, without the difficulty measures."""
    return _cached(parse_generated(name), int(seed), limits)[1:]


@functools.lru_cache(maxsize=1024)
def generated_info(name: str, seed: int = 0, limits: GenLimits = GenLimits()) -> GenInfo:
    """Kind, parts, the attempt kept and the difficulty measures of a generated object (~0.5 s)."""
    obj, kind, parts, attempt = _cached(parse_generated(name), int(seed), limits)
    rng = _rng(parse_generated(name), seed, attempt, 2)
    return GenInfo(name=name, seed=parse_generated(name), kind=kind, parts=parts, attempt=attempt,
                   difficulty=difficulty(obj, rng), complexity_bits=shape_complexity(obj, rng))


# ---------------------------------------------------------------- difficulty

def difficulty(obj: ObjectSpec, rng: np.random.Generator, n_points: int = 400, params=None) -> float:
    """1 - the share of antipodal lines that are good grasps, in [0, 1].

    Surface points drawn uniformly by area (trimesh.sample.sample_surface), each closing the plates along
    the horizontal part of its inward normal at its own height (the antipodal sampling of
    :func:`sim.envs.grasps.grasp_candidates`); points with a near-vertical normal (outside the friction
    cone of horizontal closing) or below the fingers' reach count as failures.
    """
    from .grasps import GraspParams, _classify, evaluate_lines

    params = params or GraspParams()
    pts, fi = trimesh.sample.sample_surface(obj.mesh, int(n_points), seed=rng)
    nrm = obj.mesh.face_normals[fi]
    top = float(obj.mesh.bounds[1, 2])
    sin_cone = np.sin(np.radians(params.cone_deg))
    ok = (np.abs(nrm[:, 2]) < sin_cone) & (pts[:, 2] >= params.min_height_m) & (pts[:, 2] <= top - 1e-3)
    good = 0
    idx = np.flatnonzero(ok)
    for i0 in range(0, len(idx), 64):
        j = idx[i0:i0 + 64]
        ev = evaluate_lines(obj, pts[j, :2], np.arctan2(-nrm[j, 1], -nrm[j, 0]), pts[j, 2], params)
        good += int(_classify(ev, params)[1].sum())
    return float(1.0 - good / len(pts))


def shape_complexity(obj: ObjectSpec, rng: np.random.Generator, n_points: int = 300, radius_m: float = 0.004,
                     bins: int = 16) -> float:
    """EGAD's shape complexity (Morrison et al. 2020): entropy, in bits, of the histogram of local mean
    curvature over the surface.

    Mean curvature measured in a ball of ``radius_m`` about points drawn uniformly by area (Cohen-Steiner
    and Morvan's edge measure: half the sum of edge length x signed dihedral angle over the edges whose
    midpoint lies in the ball), divided by the ball's disc area and binned on a fixed scale of
    +-1/radius: a box or a cylinder (curvature on a few edges) gives little, a free-form shape a lot.
    """
    m = obj.mesh
    pts, _ = trimesh.sample.sample_surface(m, int(n_points), seed=rng)
    e = m.vertices[m.face_adjacency_edges]                       # (E, 2, 3)
    mid, length = e.mean(1), np.linalg.norm(e[:, 1] - e[:, 0], axis=1)
    ang = np.where(m.face_adjacency_convex, 1.0, -1.0) * m.face_adjacency_angles
    near = np.linalg.norm(pts[:, None] - mid[None], axis=-1) <= radius_m   # (P, E)
    h = 0.5 * (near * (length * ang)[None]).sum(1) / (np.pi * radius_m ** 2)
    hist, _ = np.histogram(np.clip(h, -1 / radius_m, 1 / radius_m), bins=bins, range=(-1 / radius_m, 1 / radius_m))
    p = hist[hist > 0] / hist.sum()
    return float(-(p * np.log2(p)).sum())


def select_generated(names, band=(0.0, 1.0), seed: int = 0) -> list[str]:
    """The generated names whose difficulty lies in the band [lo, hi), order kept."""
    lo, hi = band
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError(f"difficulty band must satisfy 0 <= lo < hi <= 1, got {band}")
    return [n for n in names if lo <= generated_info(n, seed).difficulty < hi]
