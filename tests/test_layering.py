"""The dependency rule of DESIGN.md, checked by parsing imports (not by importing)."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(module, is_top_level) for every import in a file; top level = not inside a function."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: list[tuple[str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                out.extend((a.name, not in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                out.append((child.module, not in_function))
            visit(child, inside)

    visit(tree, False)
    return out


def _root(mod: str) -> str:
    return mod.split(".")[0]


def test_simimap_never_imports_the_simulator():
    for path in (ROOT / "simimap").rglob("*.py"):
        rel = path.relative_to(ROOT).as_posix()
        for mod, top in _imports(path):
            if _root(mod) in {"sim", "mujoco", "gymnasium"}:
                assert rel == "simimap/cli.py" and not top, f"{rel} imports {mod} (only the CLI may, lazily)"


def test_only_odometry_imports_kiss_icp_and_only_similarity_imports_torch():
    for path in (ROOT / "simimap").rglob("*.py"):
        rel = path.relative_to(ROOT).as_posix()
        for mod, _ in _imports(path):
            if _root(mod) == "kiss_icp":
                assert rel == "simimap/odometry.py", f"{rel} imports kiss_icp"
            if _root(mod) == "torch":
                assert rel.startswith("simimap/similarity/"), f"{rel} imports torch"


def test_sim_does_not_import_the_application_layer():
    for path in (ROOT / "sim").rglob("*.py"):
        for mod, _ in _imports(path):
            assert not mod.startswith(("simimap.cli", "benchmarks")), f"{path} imports {mod}"


@pytest.mark.parametrize(
    ("imports", "must_not_load"),
    [
        # the core types and geometry stay light
        ("simimap, simimap.types, simimap.geo", ("torch", "mujoco", "kiss_icp")),
        # `simimap replay` must not need MuJoCo: its modules import neither sim nor mujoco
        ("simimap.experiment, simimap.logio, simimap.cli", ("sim", "mujoco", "gymnasium")),
    ],
)
def test_importing_does_not_load(imports: str, must_not_load: tuple[str, ...]) -> None:
    code = f"import sys, {imports}; print(sorted(m for m in {must_not_load!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
