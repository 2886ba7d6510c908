"""The layout's rules, read from the source (no import is executed):

- no import cycle between calibkit's modules, counting imports inside functions
  (a lazy import hides a cycle from Python, not from a reader);
- dependencies point one way along the data flow (README, "Layout"): a module
  imports only from its own layer or the layers before it;
- only the command layer (calibkit/commands/, calibkit/cli.py) prints or reads
  sys.argv: the library returns values and raises CalibkitError.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "calibkit"

# The data flow, first to last. A top-level module or package of calibkit belongs to one layer.
LAYERS = [
    {"errors", "_jax", "atomic", "jsonable", "errorstats", "poses", "pool", "distribute", "xdg", "lazy"},  # infrastructure
    {"lens"},                                                          # the lens model: math and files
    {"boards", "targets", "images", "detect", "frames"},               # sessions, targets, corners, video frames
    {"calibration"},
    {"crosscheck", "export", "undistort", "report", "patterns"},       # consumers of a calibration
    {"laser"},                                                         # the laser's ceiling height
    {"ceiling"},                                                       # ceiling corners (height from laser or tape)
    {"slam"},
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
        if (isinstance(node, ast.Attribute) and node.attr == "argv" and isinstance(node.value, ast.Name)
                and node.value.id == "sys"):
            bad.append(f"line {node.lineno}: sys.argv")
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
            heavy = [n for n in names if n.split(".")[0] in ("jax", "numpy", "cv2", "matplotlib", "scipy", "mrcal")]
            assert not heavy, f"{m} imports {heavy} at module level"
            if isinstance(node, ast.ImportFrom) and node.level:
                target = (node.module or "").split(".")[0]
                assert target in ("common", "commands", ""), f"{m} imports .{node.module} at module level"

