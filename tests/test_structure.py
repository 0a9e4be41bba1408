"""The code's structure, checked over its syntax trees (``ast``): imports go only downward
through the layers of docs/ARCHITECTURE.md, in no circle (function-level imports included),
the model and the package import no renderer library, every module is placed in a layer
(here and in docs/ARCHITECTURE.md), and no function is longer than 150 lines (nested helpers
counted in their parent)."""
from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mi_shellnoise", "realtime", "validation")
MAX_FUNCTION_LINES = 150

# Layers, lowest first: a module imports modules of its own layer or lower ones only. A
# module is placed by the longest pattern that matches its dotted name (``pkg.*``: every
# module of the package, the package itself included).
LAYERS = {
    "foundation": ["mi_shellnoise", "mi_shellnoise.files", "mi_shellnoise.layout",
                   "mi_shellnoise.morton", "mi_shellnoise.camera", "mi_shellnoise.candidates",
                   "mi_shellnoise.imageio", "mi_shellnoise.preview", "mi_shellnoise.farm",
                   "mi_shellnoise.extras", "mi_shellnoise.settings", "mi_shellnoise.memory",
                   "mi_shellnoise.progress"],
    "model": ["mi_shellnoise.model.*", "mi_shellnoise.resources"],
    "scene": ["mi_shellnoise.checks", "mi_shellnoise.scene", "mi_shellnoise.catalog",
              "mi_shellnoise.regions",
              "mi_shellnoise.shot",
              "mi_shellnoise.gaussian_file", "mi_shellnoise.kernel_preview",
              "mi_shellnoise.curves"],
    "renderers": ["mi_shellnoise.mitsuba.*", "realtime.*"],
    "applications": ["mi_shellnoise.viewer.*", "validation.*"],
    "commands": ["mi_shellnoise.commands.*", "mi_shellnoise.__main__", "realtime.cli",
                 "realtime.bench", "validation.cli", "validation.pixel",
                 "mi_shellnoise.viewer", "mi_shellnoise.viewer.bench"],
}
RANK = {name: i for i, name in enumerate(LAYERS)}
# third-party libraries a layer may not import, even inside a function
FORBIDDEN = {"foundation": ("mitsuba", "drjit", "moderngl"),
             "model": ("mitsuba", "drjit", "moderngl"),
             "scene": ("mitsuba", "drjit", "moderngl")}


def modules() -> dict:
    """{dotted name: path} of every module of the packages."""
    out = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


MODULES = modules()


def layer_of(mod: str) -> str | None:
    best, best_len = None, -1
    for layer, patterns in LAYERS.items():
        for pat in patterns:
            if pat.endswith(".*"):
                base = pat[:-2]
                hit = mod == base or mod.startswith(base + ".")
                n = len(base)
            else:
                hit, n = mod == pat, len(pat) + 1000      # an exact name wins
            if hit and n > best_len:
                best, best_len = layer, n
    return best


def _resolve(name: str) -> str | None:
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in MODULES:
            return ".".join(parts[:k])
    return None


def imports(mod: str) -> list:
    """[(imported project module or third-party top-level name, line)] of a module, every
    ``import`` and ``from ... import`` anywhere in it (functions included)."""
    path = MODULES[mod]
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                out.append((_resolve(a.name) or a.name.split(".")[0], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[:len(pkg.split(".")) - (node.level - 1)]
                full = ".".join(base + ([node.module] if node.module else []))
            else:
                full = node.module
            for a in node.names:
                target = _resolve(f"{full}.{a.name}") or _resolve(full) or full.split(".")[0]
                out.append((target, node.lineno))
    return [(t, line) for t, line in out if t != mod]


GRAPH = {m: imports(m) for m in MODULES}


def test_every_module_is_in_a_layer():
    missing = [m for m in MODULES if layer_of(m) is None]
    assert not missing, missing


def test_nothing_imports_a_higher_layer():
    up = []
    for m, deps in GRAPH.items():
        for d, line in deps:
            if d in MODULES and RANK[layer_of(d)] > RANK[layer_of(m)]:
                up.append(f"{MODULES[m].relative_to(ROOT)}:{line}: {m} ({layer_of(m)}) "
                          f"imports {d} ({layer_of(d)})")
    assert not up, "\n".join(up)


def test_no_import_circles():
    """No strongly connected set of modules in the import graph (Tarjan)."""
    index, low, stack, on, circles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w, _ in GRAPH[v]:
            if w not in MODULES:
                continue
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
                circles.append(sorted(comp))
    sys.setrecursionlimit(10000)
    for v in MODULES:
        if v not in index:
            visit(v)
    assert not circles, circles


def test_lower_layers_import_no_renderer_library():
    """The foundation, the model and the scene modules import neither Mitsuba nor Dr.Jit nor
    OpenGL, anywhere (so ``import mi_shellnoise`` and the numpy model need none of them)."""
    bad = []
    for m, deps in GRAPH.items():
        for lib in FORBIDDEN.get(layer_of(m), ()):
            bad += [f"{m}:{line} imports {lib}" for d, line in deps if d == lib]
    assert not bad, bad


def test_import_mi_shellnoise_loads_no_renderer():
    """What the package, the model and the scene modules import at run time (not only what
    their text says): no Mitsuba, Dr.Jit or OpenGL, and no libLLVM set up."""
    code = ("import os, sys; import mi_shellnoise, mi_shellnoise.scene, mi_shellnoise.model.shell, "
            "mi_shellnoise.model.oracle, mi_shellnoise.gaussian_file, mi_shellnoise.shot; "
            "bad = [m for m in ('mitsuba', 'drjit', 'moderngl') if m in sys.modules]; "
            "bad += ['DRJIT_LIBLLVM_PATH'] if 'DRJIT_LIBLLVM_PATH' in os.environ else []; "
            "print(*bad); sys.exit(1 if bad else 0)")
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       env=env)
    assert r.returncode == 0, r.stdout + r.stderr


def architecture_layers() -> dict:
    """{layer: set of module paths} as docs/ARCHITECTURE.md's "### layer" sections name them:
    a backticked ``dir/`` sets the folder of the bare file names after it."""
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    text = text[text.index("## Layers"):text.index("## From scene file to pixel")] + "##"
    out = {}
    for m in re.finditer(r"^### (\w+)\n(.*?)(?=^##)", text, re.S | re.M):
        folder, names = "", set()
        for tok in re.findall(r"`([\w/.]+)`", m.group(2)):
            if tok.endswith("/"):
                folder = tok
            elif tok.endswith(".py"):
                names.add(tok if "/" in tok else folder + tok)
        out[m.group(1)] = names
    return out


def test_architecture_places_every_module():
    """docs/ARCHITECTURE.md names every module in the layer this test gives it, and no
    module that does not exist."""
    doc = architecture_layers()
    assert set(doc) == set(LAYERS), sorted(doc)
    wrong = []
    for m, path in MODULES.items():
        rel = path.relative_to(ROOT).as_posix()
        if rel not in doc[layer_of(m)]:
            where = [k for k, v in doc.items() if rel in v]
            wrong.append(f"{rel}: {layer_of(m)}, docs say {where or 'nothing'}")
    named = set().union(*doc.values())
    wrong += [f"{n}: no such module" for n in named if not (ROOT / n).exists()]
    assert not wrong, "\n".join(wrong)


def _long_functions(path: Path):
    """'file:line name: n lines' of each function of the file, not nested in another
    function, longer than ``MAX_FUNCTION_LINES`` (from its ``def`` to its last line)."""
    tree = ast.parse(path.read_text())
    name = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path

    def walk(node, inside):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = child.end_lineno - child.lineno + 1
                if not inside and n > MAX_FUNCTION_LINES:
                    yield f"{name}:{child.lineno} {child.name}: {n} lines"
                yield from walk(child, True)
            else:
                yield from walk(child, inside)
    yield from walk(tree, False)


def test_no_function_over_150_lines():
    """No function (decorators excluded, its nested functions counted in it) of the packages
    is longer than 150 lines."""
    long = [f for p in MODULES.values() for f in _long_functions(p)]
    assert not long, "\n".join(long)


@pytest.mark.parametrize("source, expect", [
    ("def f():\n" + "    x = 1\n" * 149, 0),
    ("def f():\n" + "    x = 1\n" * 150, 1),
    ("class C:\n    def f(self):\n        def g():\n" + "            x = 1\n" * 150, 1),
])
def test_the_length_rule_counts_nested_helpers(tmp_path, source, expect):
    p = tmp_path / "probe.py"
    p.write_text(source)
    assert len(list(_long_functions(p))) == expect
