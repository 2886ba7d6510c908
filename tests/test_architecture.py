"""The layout's rules, read from the source (no import is executed):

- no import cycle between calibkit's modules, counting imports inside functions
  (a lazy import hides a cycle from Python, not from a reader);
- dependencies point one way along the data flow (README, "Layout"): a module
  imports only from its own layer or the layers before it;
- only the command layer (calibkit/commands/, calibkit/cli.py) prints or reads
  sys.argv: the library returns values and raises CalibkitError;
- the lens parameters' layout has one owner, calibkit.lens.layout: no module outside
  calibkit/lens/ indexes a parameter vector by position;
- within a layer, one package imports another only along a declared edge (SIDEWAYS);
- modules are imported by name: a dynamic import (importlib, __import__) only in the facade,
  whose string tables of module names count as its imports;
- a command module imports only the standard library (and its own package) at its top;
- jax is loaded at a module's top only by the modules made of jax (JAX_AT_TOP).
"""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "calibkit"

# The data flow, first to last. A top-level module or package of calibkit belongs to one layer.
LAYERS = [
    {"errors", "_jax", "atomic", "jsonable", "errorstats", "poses", "pool", "distribute", "xdg", "lazy",
     "htmlpage", "provenance"},  # infrastructure
    {"lens"},                                                          # the lens model: math and files
    {"boards", "session_folder", "targets", "images", "detect", "frames"},  # targets, sessions, corners, frames
    {"calibration"},
    {"crosscheck", "export", "undistort", "patterns"},                 # consumers of a calibration
    {"laser"},                                                         # the laser's ceiling height
    {"ceiling"},                                                       # ceiling corners (height from laser or tape)
    {"slam"},
    {"report"},                                                        # calibration reports: no stage uses them
    {"synth", "demo"},                                                 # renderers and the end-to-end demo
    {"commands", "cli", "__init__"},                                   # the command layer and the facade
]
LAYER_OF = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _resolve(mod: str, is_pkg: bool, node: ast.ImportFrom) -> list:
    """Absolute calibkit module names an ImportFrom brings in."""
    if node.level:
        base = mod.split(".") if is_pkg else mod.split(".")[:-1]
        base = base[:len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if not target.startswith("calibkit"):
        return []
    out = []
    for alias in node.names:  # `from . import ocam` imports a module; `from .x import f` imports x
        sub = f"{target}.{alias.name}"
        out.append(sub if sub in MODULES else target)
    return out


def _imports(mod: str) -> set:
    path = MODULES[mod]
    tree = ast.parse(path.read_text(), str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            found.update(_resolve(mod, path.name == "__init__.py", node))
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("calibkit"))
    # the facade's tables name modules as strings (calibkit.__init__, lazy_api's packages): imports too
    found.update(n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
                 and "." in n.value and n.value in MODULES)
    # importing a.b.c also runs a and a.b: only the named module counts as the edge
    return {m for m in found if m in MODULES and m != mod}


GRAPH = {m: _imports(m) for m in MODULES}


def _top(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_module_has_a_layer():
    missing = sorted({_top(m) for m in MODULES} - set(LAYER_OF))
    assert not missing, f"add {missing} to LAYERS in this test (and to the README's layout)"


def test_no_import_cycle():
    # Tarjan's strongly connected components over module -> imported module
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in GRAPH:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


# Imports between two packages of one layer, each for a reason: the boards under the session folder, a
# session's boards and targets under the detector, frames (video) detected as images are, the facade's commands (the infrastructure's modules, the
# base every layer stands on, import each other freely)
SIDEWAYS = {("targets", "boards"), ("session_folder", "boards"), ("detect", "boards"), ("detect", "session_folder"),
            ("detect", "images"), ("detect", "targets"), ("frames", "boards"), ("frames", "session_folder"),
            ("frames", "detect"),
            ("frames", "images"), ("demo", "synth"), ("cli", "commands"), ("cli", "__init__"), ("commands", "__init__")}
INFRASTRUCTURE = LAYERS[0]


def test_sideways_imports_are_declared():
    found = {(_top(m), _top(d)) for m, deps in GRAPH.items() for d in deps
             if _top(m) != _top(d) and LAYER_OF[_top(m)] == LAYER_OF[_top(d)] and _top(m) not in INFRASTRUCTURE}
    undeclared = sorted(found - SIDEWAYS)
    assert not undeclared, f"imports across one layer not in SIDEWAYS: {undeclared}"


# the facade imports by name on purpose: cli.py (a command module when its command runs), calibkit/__init__.py
# and lazy.py (names on first use); elsewhere a dynamic import hides an edge from this test
DYNAMIC_IMPORTERS = {"calibkit", "calibkit.cli", "calibkit.lazy"}


def test_modules_are_imported_by_name():
    bad = []
    for m, path in MODULES.items():
        if m in DYNAMIC_IMPORTERS:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            f = node.func if isinstance(node, ast.Call) else None
            if (isinstance(f, ast.Attribute) and f.attr == "import_module") or (isinstance(f, ast.Name) and f.id in (
                    "__import__", "import_module")):
                bad.append(f"{m} line {node.lineno}")
    assert not bad, f"dynamic imports outside the facade: {bad}"


# the modules made of jax, which load it at their top; any other module imports calibkit._jax (or jax) inside
# the function that needs it, so that importing it (the lens model, a command's parser) never loads jax
JAX_AT_TOP = {"calibkit._jax", "calibkit.lens.ocam", "calibkit.slam.observe", "calibkit.slam.ukf",
              "calibkit.slam.experiment", "calibkit.slam.motion", "calibkit.slam.ekf", "calibkit.synth.sequence",
              "calibkit.synth.session", "calibkit.synth.sensor"}


def test_jax_is_loaded_at_the_top_only_where_the_module_is_jax():
    bad = []
    for m, path in MODULES.items():
        if m in JAX_AT_TOP:
            continue
        for node in ast.parse(path.read_text()).body:
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            rel = node.module or "" if isinstance(node, ast.ImportFrom) and node.level else ""
            if any(n.split(".")[0] in ("jax", "jaxopt") for n in names) or rel.split(".")[-1] == "_jax":
                bad.append(f"{m} line {node.lineno}")
    assert not bad, f"jax loaded at a module's top: {bad}"


def test_dependencies_point_one_way():
    wrong = []
    for m, deps in GRAPH.items():
        for d in deps:
            if LAYER_OF[_top(d)] > LAYER_OF[_top(m)]:
                wrong.append(f"{m} imports {d}")
    assert not wrong, "\n".join(sorted(wrong))


def _library_modules():
    return [m for m in MODULES if _top(m) not in ("commands", "cli")]


@pytest.mark.parametrize("mod", _library_modules())
def test_library_never_prints_or_reads_argv(mod):
    tree = ast.parse(MODULES[mod].read_text())
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
            bad.append(f"line {node.lineno}: print()")
        if (isinstance(node, ast.Attribute) and node.attr in ("argv", "exit")
                and isinstance(node.value, ast.Name) and node.value.id == "sys"):
            bad.append(f"line {node.lineno}: sys.{node.attr}")
        # sys.stdout.write / sys.stderr.write (a progress bar may draw on stderr: tqdm(file=sys.stderr))
        if (isinstance(node, ast.Attribute) and node.attr in ("write", "writelines")
                and isinstance(node.value, ast.Attribute) and node.value.attr in ("stdout", "stderr")
                and isinstance(node.value.value, ast.Name) and node.value.value.id == "sys"):
            bad.append(f"line {node.lineno}: sys.{node.value.attr}.{node.attr}")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("exit", "quit"):
            bad.append(f"line {node.lineno}: {node.func.id}()")
    assert not bad, f"{MODULES[mod]}: " + "; ".join(bad)


def test_command_modules_import_only_the_standard_library_at_top():
    # so that building the parser (and --help) never loads jax, OpenCV or matplotlib
    for m in MODULES:
        if _top(m) not in ("commands", "cli"):
            continue
        tree = ast.parse(MODULES[m].read_text())
        for node in tree.body:
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            # the standard library only (any third-party package, calibkit's library by its absolute name too)
            heavy = [n for n in names if n.split(".")[0] not in sys.stdlib_module_names]
            assert not heavy, f"{m} imports {heavy} at module level"
            if isinstance(node, ast.ImportFrom) and node.level:
                target = (node.module or "").split(".")[0]
                assert target in ("common", "commands", ""), f"{m} imports .{node.module} at module level"



# What indexing a parameter vector by position looks like: subscripting a model's vectors
# (x.params, x.stdev) or a name that holds one, or subscripting anything with the polynomial
# order inside arithmetic, a slice or one of several indices (p[order + 2], p[o:o + 5],
# J[..., 0, order]), where o may be any name bound to x.order. A bare x[order] is a dict key
# or a permutation (an argsort), not a position.
LAYOUT_VECTORS = {"params", "stdev", "xi"}


def _order_names(tree) -> set:
    names = {"order"}
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Attribute) and node.value.attr == "order":
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
    return names


def _mentions_order(node, names) -> bool:
    return any((isinstance(n, ast.Name) and n.id in names) or (isinstance(n, ast.Attribute) and n.attr == "order")
               for n in ast.walk(node))


def _positional(index, names) -> bool:
    if isinstance(index, (ast.BinOp, ast.Slice)):
        return _mentions_order(index, names)
    if isinstance(index, ast.Tuple):
        return any(_positional(e, names) or _mentions_order(e, names) for e in index.elts)
    return False


def layout_subscripts(source: str) -> list:
    """'line N: expr' of each subscript in source that indexes a parameter vector by position."""
    tree = ast.parse(source)
    names = _order_names(tree)
    hits = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Subscript):
            continue
        v, index = node.value, node.slice
        vector = ((isinstance(v, ast.Attribute) and v.attr in ("params", "stdev"))
                  or (isinstance(v, ast.Name) and v.id in LAYOUT_VECTORS))
        by_name = isinstance(index, ast.Constant) and isinstance(index.value, str)
        if (vector and not by_name) or _positional(index, names):
            hits.append(f"line {node.lineno}: {ast.unparse(node)}")
    return hits


@pytest.mark.parametrize("snippet", [
    "q = s @ A.T + model.params[o:o + 2]",
    "o = model.order\nc = model.params[o + 2]",
    "o = m.order\ne = A[o + 4]",
    "J[..., 0, order] = 1.0",
    "J[:, :, :order] = 0.0",
    "S[:, 2 + order:4 + order] = 0.0",
    "a0 = float(params[0])",
    "sd = model.stdev[3]",
    "c = xi[-2]",
])
def test_layout_check_finds_positional_indexing(snippet):
    assert layout_subscripts(snippet), snippet


@pytest.mark.parametrize("snippet", [
    "flat = flat[order]",              # an argsort permutation
    "fits[order] = full",              # a dict keyed by the order
    "row = doc['params']",
    "x = p[:, 2] + q[0]",
    "ks = [rho ** k for k in range(2, order + 1)]",
])
def test_layout_check_lets_other_indexing_pass(snippet):
    assert not layout_subscripts(snippet), snippet


@pytest.mark.parametrize("mod", [m for m in MODULES if _top(m) != "lens"])
def test_only_lens_indexes_the_parameter_layout(mod):
    hits = layout_subscripts(MODULES[mod].read_text())
    assert not hits, (f"{MODULES[mod]} indexes the lens parameters by position: " + "; ".join(hits)
                      + " (use calibkit.lens.layout's accessors and Index)")


def test_no_private_name_crosses_a_module():
    """A name another module needs is public, with a docstring: no `from m import _name` between modules
    (a module's own names, and dunders, aside)."""
    crossing = []
    for mod, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom):
                continue
            private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
            if private and any(t != mod for t in _resolve(mod, path.name == "__init__.py", node)):
                crossing.append(f"{mod}: from {'.' * node.level}{node.module or ''} import {', '.join(private)}")
    assert not crossing, crossing


def test_the_facade_lists_its_api_and_types_it():
    """dir(calibkit) holds every public name, each resolves to its module's object, and the
    type checker's imports (TYPE_CHECKING) name the same objects as the lazy table."""
    import calibkit
    import importlib
    assert set(calibkit.__all__) <= set(dir(calibkit))
    for name, (mod, attr) in calibkit._API.items():
        assert getattr(calibkit, name) is getattr(importlib.import_module(mod), attr)
    tree = ast.parse(MODULES["calibkit"].read_text())
    typed = {a.asname or a.name for n in ast.walk(tree) if isinstance(n, ast.If) and getattr(n.test, "id", "") ==
             "TYPE_CHECKING" for s in n.body if isinstance(s, ast.ImportFrom) for a in s.names}
    assert typed == set(calibkit.__all__)
    assert (ROOT / "py.typed").is_file()
