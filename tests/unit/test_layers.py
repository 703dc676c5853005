"""The folders are layers: a module imports only from its own package or from a package of a lower layer, and no
modules import each other in a circle (function-level imports count too: they tie the code the same way).

`LAYERS` is the one statement of the layering; docs/architecture.md §1 draws it.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# package -> layer; a package may import only packages of a strictly lower layer (and itself)
LAYERS = {
    "core": 0,          # messages, topics, conventions, the component contract, clock, transport, MCAP log
    "canbus": 1,        # bit timing, the segment model, the rigcan interface and hub, the lockstep bus
    "devices": 1,       # what sim/ and drivers/ share of a device: EPOS2 object dictionary and EDS, ATI protocol
    "plants": 1,        # the MJCF plants and their physical values, loaded by sim/ and control/ alike
    "executors": 2,     # deterministic and real-time executors
    "control": 2,       # the thesis's laws behind one interface, transport-free
    "sim": 3,           # the simulated world: plants, environments, the emulated devices
    "drivers": 3,       # the CAN side: CANopen master, EPOS2 axis, ATI host, the driver component
    "services": 4,      # controller services, human-operator emulator, recorder
    "experiments": 5,   # the thesis's cases, the fast path, the chapter studies, reports
    "rig": 6,           # the application: scenarios, assembly, launcher, CLI, benchmarks
}


def modules(root: Path = ROOT, packages=tuple(LAYERS)) -> dict[str, Path]:
    out = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = path
    return out


def imports_of(path: Path, module: str, known: set[str]) -> list[tuple[int, str]]:
    """(line, imported module) for every import in the file that names a module of the project."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")[: len(module.split(".")) - node.level + (1 if is_pkg else 0)]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name:
                found.append((node.lineno, name))
    return found


def graph(root: Path = ROOT, layer_of=None) -> dict[str, list[tuple[int, str]]]:
    mods = modules(root, tuple(layer_of or LAYERS))
    known = set(mods)
    return {m: imports_of(p, m, known) for m, p in mods.items()}


def upward_imports(root: Path = ROOT, layer_of=None) -> list[str]:
    """Every import that points to a package of the same or a higher layer than the importer's (other than its own)."""
    layer_of = layer_of or LAYERS
    bad = []
    for mod, deps in graph(root, layer_of).items():
        src = mod.split(".")[0]
        for line, dep in deps:
            dst = dep.split(".")[0]
            if dst != src and layer_of[dst] >= layer_of[src]:
                bad.append(f"{mod}:{line} imports {dep} (layer {layer_of[src]} -> {layer_of[dst]})")
    return bad


def cycles(root: Path = ROOT, layer_of=None) -> list[list[str]]:
    """Strongly connected groups of more than one module (Tarjan)."""
    g = {m: sorted({d for _, d in deps if d != m}) for m, deps in graph(root, layer_of).items()}
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_every_top_level_package_has_a_layer():
    pkgs = {p.parent.name for p in ROOT.glob("*/__init__.py")} - {"tests"}
    assert pkgs == set(LAYERS), f"packages without a layer: {pkgs - set(LAYERS)}; layers without a package: {set(LAYERS) - pkgs}"


def test_imports_point_only_down():
    bad = upward_imports()
    assert not bad, "imports that point up a layer or across one:\n" + "\n".join(bad)


def test_no_import_cycles():
    found = cycles()
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_the_checker_sees_a_violation(tmp_path):
    """The checker itself: an upward import and a cycle in a throw-away tree are reported."""
    for pkg in ("core", "sim"):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "core" / "a.py").write_text("from sim import b\n")
    (tmp_path / "sim" / "b.py").write_text("def f():\n    from core import a\n")
    layers = {"core": 0, "sim": 1}
    assert upward_imports(tmp_path, layers) == ["core.a:1 imports sim.b (layer 0 -> 1)"]
    assert cycles(tmp_path, layers) == [["core.a", "sim.b"]]
