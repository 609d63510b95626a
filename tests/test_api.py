"""Every name a package exports exists (tonic once listed one that did not), and the shared facts agree."""
import importlib

import numpy as np
import pytest

MODULES = ["evgrasp", "evgrasp.events", "evgrasp.camera", "evgrasp.markers", "evgrasp.io", "evgrasp.record",
           "evgrasp.emulator", "evgrasp.tracking", "evgrasp.annotate", "evgrasp.encode", "evgrasp.metrics",
           "evgrasp.dataset", "evgrasp.detect", "evgrasp.generation", "sim.envs",
           "evgrasp.timebase", "evgrasp.seeding", "evgrasp.scene", "sim.envs.leds", "sim.envs.parts",
           "sim.envs.objspec"]


@pytest.mark.parametrize("name", MODULES)
def test_all_names_exist(name):
    m = importlib.import_module(name)
    for n in getattr(m, "__all__", []):
        assert hasattr(m, n), f"{name}.__all__ lists {n!r}, which does not exist"


def test_camera_model_matches_the_davis240():
    from evgrasp.camera import DAVIS240, project

    K = DAVIS240.K
    assert (DAVIS240.width, DAVIS240.height) == (240, 180)
    assert K[0, 0] == pytest.approx(4.5e-3 / 18.5e-6)  # focal length over pixel pitch
    # A point on the optical axis lands on the principal point, the image centre in OpenCV's convention.
    uv, z = project(np.array([0.0, 0.0, 2.0]), np.eye(4), K)
    assert tuple(uv) == (119.5, 89.5) and z == 2.0
    with pytest.raises(ValueError, match="resolution"):
        type(DAVIS240)(width=0)


def test_grasp_parameters_round_trip():
    from evgrasp.markers import corners_to_grasp, grasp_to_corners

    g = np.array([[50.0, 40.0, 30.0, 12.0, 170.0], [10.0, 20.0, 8.0, 4.0, 0.0]])
    np.testing.assert_allclose(corners_to_grasp(grasp_to_corners(g)), g, atol=1e-9)
    c = grasp_to_corners(np.array([0.0, 0.0, 10.0, 4.0, 0.0]))  # opening along +x
    np.testing.assert_allclose(c[2] - c[0], [10.0, 0.0])  # auxiliary edge 1 -> 3
    np.testing.assert_allclose(c[1] - c[0], [0.0, 4.0])  # grasping edge 1 -> 2


def _import_graph(root):
    """{module: modules of evgrasp/sim it imports anywhere in its source (lazy imports too)}, package -> own
    submodule edges left out (a package re-exporting its modules is not a cycle)."""
    import ast
    files = {".".join(p.relative_to(root).with_suffix("").parts).removesuffix(".__init__"): p
             for top in ("evgrasp", "sim") for p in (root / top).rglob("*.py")}
    graph = {}
    for mod, path in files.items():
        pkg = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = ".".join(pkg[:len(pkg) - node.level + 1] + [node.module or ""]).strip(".") if node.level \
                    else node.module
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for n in names:
                while n and n not in files:
                    n = n.rpartition(".")[0]
                if n and n != mod and not n.startswith(mod + "."):
                    deps.add(n)
        graph[mod] = deps
    return graph


def test_no_import_cycles():
    from pathlib import Path
    graph = _import_graph(Path(__file__).resolve().parents[1])
    assert "evgrasp.io" in graph["evgrasp.record"]  # the graph is read from the sources
    state, path = {}, []

    def visit(m):
        state[m] = "open"
        path.append(m)
        for d in sorted(graph.get(m, ())):
            assert state.get(d) != "open", "import cycle: " + " -> ".join(path[path.index(d):] + [d])
            if d not in state:
                visit(d)
        path.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)
    # a hand-made cycle is found (the check can fail)
    graph.update({"a": {"b"}, "b": {"a"}})
    state.clear()
    with pytest.raises(AssertionError, match="import cycle"):
        visit("a")


def test_constraints_pin_the_byte_libraries():
    """constraints.txt (what `make install` installs) pins exactly the libraries the episodes' bytes depend on,
    each to one version, and names no other."""
    from pathlib import Path

    from evgrasp.seeding import BYTE_LIBRARIES

    lines = (Path(__file__).resolve().parent.parent / "constraints.txt").read_text().splitlines()
    pins = dict(line.split("==") for line in lines if line.strip() and not line.startswith("#"))
    assert sorted(pins) == sorted(BYTE_LIBRARIES)
    assert all(v.strip() and v.replace(".", "").isalnum() for v in pins.values()), pins
