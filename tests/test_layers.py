"""The layers go one way: perception -> concepts -> bayes; I/O and drawing stay at the edges."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RANK = {"perception": 0, "concepts": 1, "bayes": 2}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0], node.lineno


MODULES = sorted(p for pkg in RANK for p in (ROOT / pkg).glob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_no_module_imports_a_higher_layer(path):
    own = RANK[path.parent.name]
    bad = [(m, line) for m, line in _imports(path) if m in RANK and RANK[m] > own]
    assert not bad, f"{path.relative_to(ROOT)} imports a higher layer: {bad}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_heavy_packages_are_imported_lazily(path):
    """pymc, arviz and matplotlib never at module level (start-up time, `classify` without PyMC)."""
    tree = ast.parse(path.read_text())
    top = []
    for node in tree.body:
        if isinstance(node, ast.Import):
            top += [a.name.split(".")[0] for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            top.append(node.module.split(".")[0])
    assert not {"pymc", "arviz", "matplotlib", "pytensor"} & set(top), path.name


def test_only_the_noise_module_uses_pymc_and_arviz():
    users = {p.name for p in MODULES for m, _ in _imports(p) if m in ("pymc", "arviz")}
    assert users <= {"noise.py"}, users


def _top_level_imports(path: Path) -> set:
    """Modules a file imports at module level (absolute names; relative ones as '.name')."""
    out = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(("." if node.level else "") + node.module.split(".")[0])
    return out


def test_numba_stays_behind_the_kernel_modules():
    """numba is imported by perception/jit.py alone, and jit only by the *_kernels modules
    (at module level); everything else imports kernels inside functions, so importing
    perception.fep or the CLI does not import numba."""
    numba_users = {p.name for p in MODULES if "numba" in _top_level_imports(p)}
    assert numba_users <= {"jit.py"}, numba_users
    jit_users = {p.name for p in MODULES if ".jit" in _top_level_imports(p)}
    assert all(n.endswith("_kernels.py") for n in jit_users), jit_users
    kernel_importers = {p.name for p in MODULES for m in _top_level_imports(p)
                        if m.endswith("_kernels") and not p.name.endswith("_kernels.py")}
    assert not kernel_importers, kernel_importers


def test_no_kernel_calls_itself():
    """numba's cache cannot reload a recursive function (the loading process crashes)."""
    for path in (ROOT / "perception").glob("*_kernels.py"):
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.FunctionDef):
                called = {c.func.id for c in ast.walk(node)
                          if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)}
                assert node.name not in called, f"{path.name}: {node.name} is recursive"
