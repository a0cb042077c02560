"""Package boundaries: pdem never imports mpi4py; decomposition never imports pdem; no dead
definitions."""
import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def imported_modules(package: str):
    for path in (ROOT / package).rglob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    yield path, alias.name
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                yield path, node.module


def test_pdem_never_imports_mpi4py():
    offenders = [(str(p), m) for p, m in imported_modules("pdem") if m.split(".")[0] == "mpi4py"]
    assert not offenders


def test_decomposition_never_imports_pdem():
    offenders = [(str(p), m) for p, m in imported_modules("decomposition") if m.split(".")[0] == "pdem"]
    assert not offenders


def test_serial_run_does_not_load_mpi4py(tmp_path):
    code = ("import sys; from pdem.app.cli import main; rc = main(['run', 'two-spheres', '--steps', '3', "
            "'--no-frames', '--out', 'o']); print('mpi4py' in sys.modules); sys.exit(rc)")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "OMPI_", "PMIX_", "MPI_"))}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                         env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_kernels_run_without_jit(tmp_path):
    """Every kernel also runs as plain Python (NUMBA_DISABLE_JIT=1) and gives the same physics."""
    results = []
    for flag in ("1", "0"):
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        out = subprocess.run([sys.executable, "-m", "pdem", "run", "two-spheres", "--steps", "400",
                              "--no-frames", "--out", f"o{flag}"], capture_output=True, text=True,
                             cwd=tmp_path, env=env, timeout=300)
        assert out.returncode == 0, out.stderr
        last = (tmp_path / f"o{flag}" / "diagnostics.csv").read_text().splitlines()[-1].split(",")
        results.append(float(last[7]))  # total kinetic energy after the impact
    assert results[0] == results[1] or abs(results[0] - results[1]) <= 1e-12 * abs(results[1])


def _definitions_and_uses():
    """(definitions, used names): every function, class, method and module-level constant
    defined in pdem/, decomposition/ and scripts/, and every name the code base (tests included)
    refers to, as a name, an attribute or a string (getattr, __all__, plugin tables)."""
    defined, used = [], set()
    files = [p for d in ("pdem", "decomposition", "scripts", "tests") for p in (ROOT / d).rglob("*.py")]
    for path in files:
        tree = ast.parse(path.read_text(), filename=str(path))
        mine = path.parts[len(ROOT.parts)] != "tests"
        for node in ast.walk(tree):
            if isinstance(node, ast.Name):
                used.add(node.id)
            elif isinstance(node, ast.Attribute):
                used.add(node.attr)
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                used.update(node.value.replace(".", " ").replace(":", " ").split())
            elif isinstance(node, ast.alias):
                used.add(node.name.split(".")[-1])
        if not mine:
            continue
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                defined.append((path, node.name))
                if isinstance(node, ast.ClassDef):
                    defined += [(path, f.name) for f in node.body if isinstance(f, ast.FunctionDef)]
            elif isinstance(node, ast.Assign):
                defined += [(path, t.id) for t in node.targets if isinstance(t, ast.Name)]
    return defined, used


def test_no_dead_definitions():
    """Nothing is defined that no code, script or test refers to (dunders aside). A name
    that is referred to only from a path that can never run is not caught here."""
    defined, used = _definitions_and_uses()
    dead = [f"{p.relative_to(ROOT)}: {name}" for p, name in defined
            if name not in used and not (name.startswith("__") and name.endswith("__"))]
    assert not dead, dead


# Layers of pdem, lowest first; a module may import its own layer and the layers below.
# pdem.io is a leaf beside them: it imports nothing else of pdem, and anything may import it.
LAYERS = ["core", "scene", "model", "engine", "analysis", "app"]


def _pdem_import_graph():
    """{module: {imported pdem module, ...}} over every module of pdem (lazy imports inside
    functions included: a cycle through them is still a cycle), resolved to modules (an
    ``from pdem.x import name`` of a submodule counts as that submodule)."""
    modules = {}
    for path in (ROOT / "pdem").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        modules[name] = path
    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            deps.update(t for t in targets if t in modules and t != name)
        graph[name] = deps
    return graph


def _layer(module: str):
    """The layer (subpackage) of a pdem module; None for pdem itself and pdem.__main__."""
    if module in ("pdem", "pdem.__main__"):
        return None
    return module.split(".")[1]


def test_layers_depend_downwards_only():
    """core <- scene <- model <- engine <- analysis <- app; io imports no other pdem layer;
    only ``python -m pdem`` (pdem.__main__) imports the app layer from outside it."""
    bad = []
    for module, deps in _pdem_import_graph().items():
        mine = _layer(module)
        for dep in deps:
            theirs = _layer(dep)
            if theirs is None or theirs == mine:
                continue
            if mine == "io":
                bad.append(f"{module} -> {dep} (pdem.io is a leaf)")
            elif theirs == "io":
                continue
            elif mine is None:
                if module != "pdem.__main__" or theirs != "app":
                    bad.append(f"{module} -> {dep}")
            elif theirs not in LAYERS or mine not in LAYERS:
                bad.append(f"{module} -> {dep} (unknown layer)")
            elif LAYERS.index(theirs) > LAYERS.index(mine):
                bad.append(f"{module} -> {dep} (upward: {mine} imports {theirs})")
    assert not bad, bad


def test_no_import_cycles():
    """No module of pdem reaches itself through its imports (lazy ones included)."""
    graph = _pdem_import_graph()
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        stack.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == "open":
                cycles.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep, stack)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, [" -> ".join(c) for c in cycles]


def test_layer_checks_catch_violations(monkeypatch):
    """The two checks above fail on an upward import and on a cycle (so they can fail)."""
    real = _pdem_import_graph()
    fake = {k: set(v) for k, v in real.items()}
    fake["pdem.core.materials"].add("pdem.app.cli")
    monkeypatch.setattr(sys.modules[__name__], "_pdem_import_graph", lambda: fake)
    with pytest.raises(AssertionError, match="upward"):
        test_layers_depend_downwards_only()
    with pytest.raises(AssertionError, match="pdem.core.materials"):
        test_no_import_cycles()


def test_modules_stay_small():
    """No module of pdem, decomposition or scripts is over 500 lines unless its docstring says
    why (``Longer than 500 lines because ...``)."""
    long = []
    for d in ("pdem", "decomposition", "scripts"):
        for path in (ROOT / d).rglob("*.py"):
            text = path.read_text()
            if text.count("\n") > 500 and "Longer than 500 lines because" not in text[:4000]:
                long.append(f"{path.relative_to(ROOT)} ({text.count(chr(10))} lines)")
    assert not long, long


def test_readme_map_matches_the_tree():
    """README's "How the code is organised" names every module of every layer, and only those
    (a name ending in * stands for the modules it starts; private modules, _name, aside)."""
    import fnmatch
    import re
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## How the code is organised"):]
    section = section[:section.index("\n## ", 3)]
    rows = re.findall(r"^\| `pdem\.(\w+)` \| ([^|]+) \|", section, re.M)
    assert {layer for layer, _ in rows} == set(LAYERS) | {"io"}
    for layer, cell in rows:
        named = [n for n in re.findall(r"`([\w*]+)(?:\.toml)?`", cell) if "/" not in n]
        present = {p.stem for p in (ROOT / "pdem" / layer).glob("*.py")
                   if not p.stem.startswith("_")}
        covered = {m for m in present if any(fnmatch.fnmatch(m, n) for n in named)}
        assert covered == present, (layer, sorted(present - covered))
        for n in named:
            assert any(fnmatch.fnmatch(m, n) for m in present), (layer, n)
