"""The package's layering (docs/architecture.md): no import cycles, lazy imports
included; the reference stays independent of the renderer; the marcher reaches
media only through the emission–absorption interface."""

import ast
import pathlib

import numpy as np
import pytest

PACKAGE = pathlib.Path(__file__).resolve().parent.parent / "mitvol"


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, pathlib.Path]:
    return {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _imports(name: str, path: pathlib.Path, known) -> set[str]:
    """Every mitvol module ``name`` imports, at any depth of its code (function-level,
    lazy imports too): ``from .x import y`` counts as importing ``x`` (and ``x.y``
    where that is a module)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                root = ".".join(base + ([node.module] if node.module else []))
            else:
                root = node.module or ""
            targets = [root] + [f"{root}.{a.name}" for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:       # an attribute: its module
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _cycles(graph) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def _ancestors(graph):
    """Drop the edges from a module to its own package (``from . import x`` in a
    package's submodule reaches the package's __init__, which is not a cycle of
    code unless __init__ imports the submodule back — those edges stay)."""
    return {m: {t for t in ts if not m.startswith(t + ".") or t == "mitvol"} for m, ts in graph.items()}


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    graph = import_graph()
    assert "mitvol.integrators.raymarch" in graph and graph["mitvol.integrators.raymarch"]
    cycles = _cycles(_ancestors(graph))
    assert cycles == [], f"import cycles: {cycles}"


def test_no_cycles_between_subpackages():
    # Layers, not only modules: io/props -> datasets -> io was a loop no module-level
    # cycle shows (datasets imports the io package, not props).
    graph = import_graph()

    def unit(name):
        return ".".join(name.split(".")[:2])

    layers = {}
    for module, targets in graph.items():
        for target in targets:
            if unit(target) not in (unit(module), "mitvol"):
                layers.setdefault(unit(module), set()).add(unit(target))
    cycles = _cycles(layers)
    assert cycles == [], f"cycles between subpackages: {cycles}"


def test_the_integrator_reaches_media_through_the_interface_only():
    graph = import_graph()
    marcher = {m for m in graph if m.startswith("mitvol.integrators")}
    reached = set().union(*(graph[m] for m in marcher))
    media = {m for m in reached if m.startswith("mitvol.media")}
    assert media == {"mitvol.media"}, media


def test_the_reference_imports_only_numpy():
    graph = import_graph()
    reference = {m for m in graph if m == "mitvol.reference" or m.startswith("mitvol.reference.")}
    assert reference
    for m in reference:
        assert all(t.startswith("mitvol.reference") for t in graph[m]), (m, graph[m])


# ---------------------------------------------------------------------- the interface, on both kinds of media


@pytest.fixture
def media():
    import mitsuba as mi

    from mitvol.io.scene_dict import classified_volume
    from mitvol.media import EAMedium, as_ea_medium

    rng = np.random.default_rng(4)
    data = rng.uniform(0.0, 2.0, (11, 13, 17)).astype(np.float32)     # z, y, x: not multiples of 8
    tf = {"type": "piecewise", "colour": "0 1 1 1, 0.3 1 0 0, 1 0 0 1", "opacity": "0 0, 0.6 2, 1 3"}
    classified = mi.load_dict(classified_volume(data, tf, value_range=(0.0, 2.0)))
    T = mi.ScalarTransform4f
    heterogeneous = mi.load_dict({
        "type": "cube", "bsdf": {"type": "null"},
        "interior": {"type": "heterogeneous", "scale": 3.0, "albedo": 0.0,
                     "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(data[..., None]),
                                 "to_world": T().translate([-1, -1, -1]).scale(2)}}})
    out = {}
    for name, shape, scale, lo, hi in (("classified", classified, 1.0, 0.0, 2.0),
                                       ("heterogeneous", heterogeneous, 3.0, 0.0, 1.0)):
        medium = as_ea_medium(shape.interior_medium())
        assert isinstance(medium, EAMedium)
        out[name] = (medium, data, scale, lo, hi)
    return out


def _trilinear(data, p):
    """Texel-centred, edge-clamped trilinear interpolation of ``data`` (z, y, x) at
    local points ``p`` ∈ [-1, 1]³ (x, y, z), float64."""
    nz, ny, nx = data.shape
    g = (p + 1.0) * 0.5 * np.array([nx, ny, nz]) - 0.5
    i0 = np.floor(g).astype(int)
    f = g - i0
    out = np.zeros(len(p))
    for corner in range(8):
        bits = np.array([(corner >> k) & 1 for k in range(3)])
        idx = np.clip(i0 + bits, 0, np.array([nx, ny, nz]) - 1)
        w = np.prod(np.where(bits, f, 1.0 - f), axis=1)
        out += w * data[idx[:, 2], idx[:, 1], idx[:, 0]]
    return out


@pytest.mark.parametrize("kind", ["classified", "heterogeneous"])
def test_value_and_its_brick_ranges(media, kind):
    import mitsuba as mi

    medium, data, scale, lo, hi = media[kind]
    p = np.random.default_rng(5).uniform(-1, 1, (4000, 3))
    got = np.array(medium.eval_value(mi.Point3f(p.T.astype(np.float32))), np.float64)
    want = _trilinear(data.astype(np.float64), p.astype(np.float32).astype(np.float64))
    want = (want - lo) / (hi - lo) if kind == "classified" else scale * want
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)

    low, high = medium.value_ranges(np.eye(4))
    nz, ny, nx = data.shape
    assert low.shape == high.shape == (2, 2, 3)
    voxel = (p + 1.0) * 0.5 * np.array([nx, ny, nz])
    brick = np.minimum((voxel // 8).astype(int), np.array(low.shape[::-1]) - 1)
    b = (brick[:, 2], brick[:, 1], brick[:, 0])
    assert np.all(low[b] <= got + 1e-5) and np.all(got <= high[b] + 1e-5)


def test_gradient_of_a_linear_field_is_exact():
    import mitsuba as mi

    from mitvol.io.scene_dict import classified_volume
    from mitvol.media import as_ea_medium

    nz, ny, nx = 9, 10, 12
    z, y, x = np.meshgrid(*[(np.arange(n) + 0.5) / n * 2 - 1 for n in (nz, ny, nx)], indexing="ij")
    data = (0.3 * x - 0.2 * y + 0.5 * z + 2.0).astype(np.float32)       # v = a·p + 2
    medium = as_ea_medium(mi.load_dict(classified_volume(data, value_range=(1.0, 3.0))).interior_medium())
    p = np.random.default_rng(6).uniform(-0.6, 0.6, (200, 3)).astype(np.float32)
    u, g = medium.eval_value_gradient(mi.Point3f(p.T))
    np.testing.assert_allclose(np.array(g).T, np.broadcast_to([0.15, -0.1, 0.25], (200, 3)), atol=1e-4)
    np.testing.assert_allclose(np.array(u), (0.3 * p[:, 0] - 0.2 * p[:, 1] + 0.5 * p[:, 2] + 1.0) / 2.0,
                               atol=1e-5)


def test_breakpoints_and_bricks(media):
    medium, data, *_ = media["classified"]
    np.testing.assert_allclose(medium.breakpoints(), [0.0, 0.3, 0.6, 1.0])
    assert media["heterogeneous"][0].breakpoints().size == 0
    for kind in ("classified", "heterogeneous"):
        m = media[kind][0]
        brick = m.read_brick((1, 0, 2), halo=1)[..., 0]
        np.testing.assert_array_equal(brick, data[7:11, 0:9, 15:17])
        assert m.read_brick((0, 1, 1), halo=0).shape[:3] == (8, 5, 8)


def test_the_voxels_as_values_for_the_tolerance_bound(media):
    # value_voxels(): the grid's voxels as values of eval_value, u = (x - lo)/(hi - lo) for
    # classified, σ = scale·x for Mitsuba's grid; value_version() changes with the range
    import mitsuba as mi

    for kind in ("classified", "heterogeneous"):
        medium, data, scale, lo, hi = media[kind]
        want = (data - lo) / (hi - lo) if kind == "classified" else scale * data.astype(np.float64)
        got = medium.value_voxels()
        assert got.dtype == np.float64 and got.shape == data.shape + (1,)
        np.testing.assert_allclose(got[..., 0], want, rtol=1e-7)
        assert medium.linear_between_breakpoints
        assert medium.value_version() == medium.value_version()
    medium = media["classified"][0]
    before = medium.value_version()
    params = mi.traverse(medium)
    params["range_max"] = 4.0
    params.update()
    assert medium.value_version() != before
    np.testing.assert_allclose(medium.value_voxels()[..., 0], media["classified"][1] / 4.0, rtol=1e-7)


def test_opacity_as_alpha_is_not_linear_between_breakpoints():
    import mitsuba as mi

    from mitvol.io.scene_dict import classified_volume
    from mitvol.media import as_ea_medium

    tf = {"type": "piecewise", "colour": "0 1 1 1, 1 0 0 1", "opacity": "0 0, 1 0.9", "opacity_unit": "alpha",
          "unit_distance": 0.05}
    data = np.linspace(0, 1, 27, dtype=np.float32).reshape(3, 3, 3)
    medium = as_ea_medium(mi.load_dict(classified_volume(data, tf, value_range=(0, 1))).interior_medium())
    assert not medium.linear_between_breakpoints
    # between the control points σ is -ln(1 - α)/Δt₀ of the linear α, not the chord of σ
    σ, _ = medium.classify_value(mi.Float([0.5]))
    assert float(σ[0]) == pytest.approx(-np.log1p(-0.45) / 0.05, rel=1e-5)
