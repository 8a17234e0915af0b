"""The package's layout is its data flow: every import goes down the layers
(or stays within one), there is no import cycle, no module imports another
module's private names, and ``import smofinder`` imports nothing heavy."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "smofinder"

#: The data flow, bottom first: a module may import its own layer and the ones below.
LAYERS = [
    {"smofinder.core"},
    {"smofinder.formats"},
    {"smofinder.kinematics"},
    {"smofinder.motions"},
    {"smofinder.feature"},
    {"smofinder.index"},
    {"smofinder.query"},
    {"smofinder.pipeline"},
    {"smofinder.service"},
    {"smofinder.render", "smofinder.demo", "smofinder.warmup"},
    {"smofinder.web"},
    {"smofinder.cli", "smofinder.cli_options"},
]


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


MODULES = _modules()


def _layer(module: str) -> int:
    for i, layer in enumerate(LAYERS):
        if any(module == top or module.startswith(top + ".") for top in layer):
            return i
    raise AssertionError(f"{module} is in no layer of tests/unit/test_layout.py: add it where it belongs")


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _imports(module: str) -> list[tuple[str, list[str], int]]:
    """``(imported module, names taken from it, line)`` of every runtime import
    of ``module`` (function-level ones too; ``if TYPE_CHECKING:`` blocks aside)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []

    def visit(node):
        if isinstance(node, ast.If) and _is_type_checking(node):
            return
        if isinstance(node, ast.Import):
            found.extend((a.name, [], node.lineno) for a in node.names if a.name.startswith("smofinder"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([node.module] if node.module else []))
            if base.startswith("smofinder"):
                names = [a.name for a in node.names]
                submodules = [f"{base}.{n}" for n in names if f"{base}.{n}" in MODULES]
                found.append((base, [n for n in names if f"{base}.{n}" not in MODULES], node.lineno))
                found.extend((s, [], node.lineno) for s in submodules)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _graph() -> dict[str, set[str]]:
    return {m: {imp for imp, _, _ in _imports(m) if imp in MODULES and not MODULES[imp].name == "__init__.py"}
            for m in MODULES}


def test_every_import_goes_down_the_data_flow():
    wrong = []
    for m in MODULES:
        if m == "smofinder":
            continue  # the public API's lazy table names every layer
        for imp, _, line in _imports(m):
            if imp in MODULES and _layer(imp) > _layer(m):
                wrong.append(f"{MODULES[m].relative_to(PACKAGE.parent)}:{line}: {m} imports {imp}, a later layer")
    assert not wrong, "\n".join(wrong)


def test_no_import_cycle():
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def walk(m, stack):
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycles.append(" -> ".join(stack[stack.index(n):] + [n]))
            elif n not in state:
                walk(n, stack + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            walk(m, [m])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_no_module_imports_another_modules_private_names():
    private = [f"{MODULES[m].relative_to(PACKAGE.parent)}:{line}: {name} from {imp}"
               for m in MODULES for imp, names, line in _imports(m) for name in names
               if name.startswith("_") and not name.startswith("__")]
    assert not private, "\n".join(private)


def test_the_layout_test_sees_every_kind_of_import(tmp_path):
    """The walker finds relative, absolute, submodule and function-level imports (it can fail)."""
    assert ("smofinder.feature.distance", ["sq_distance"]) in [i[:2] for i in _imports("smofinder.index.mtree_search")]
    assert any(imp == "smofinder.web" for imp, _, _ in _imports("smofinder.cli"))  # inside serve_cmd
    assert any(imp == "smofinder.web.api" for imp, _, _ in _imports("smofinder.web"))  # from .api import …
    assert any(imp == "smofinder.kinematics.mapping" for imp, _, _ in _imports("smofinder.motions.load"))  # from pkg import mod
    assert _layer("smofinder.formats.asf") < _layer("smofinder.kinematics.asf") < _layer("smofinder.cli")


def test_import_smofinder_imports_nothing_heavy():
    code = ("import sys, smofinder; heavy = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('numpy', 'numba', 'h5py', 'joblib', 'PIL', 'dask', 'fastdtw', 'bench') or m.startswith("
            "('smofinder.web', 'smofinder.render', 'smofinder.pipeline', 'smofinder.service'))); print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_the_public_api_resolves_every_name():
    code = "import smofinder; print(all(getattr(smofinder, n) is not None for n in smofinder.__all__), len(smofinder.__all__))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[0] == "True", out.stderr
