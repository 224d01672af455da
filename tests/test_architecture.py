"""The layering rules of architecture.md, checked on the source: imports only point down."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "navapp"
GUI_AND_RENDERING = ("PySide6", "vtk", "vtkmodules", "navapp.ui", "navapp.scene")
UPPER_FLOORS = ("navapp.ui", "navapp.cli", "navapp.commands")

#: module (file or package under navapp/) -> top-level names it may not import
FORBIDDEN = {
    "geometry.py": GUI_AND_RENDERING + UPPER_FLOORS,
    "errors.py": GUI_AND_RENDERING + UPPER_FLOORS,
    "sequence.py": GUI_AND_RENDERING + UPPER_FLOORS,
    "planning.py": GUI_AND_RENDERING + UPPER_FLOORS,
    "session.py": GUI_AND_RENDERING + UPPER_FLOORS,
    "scanner.py": GUI_AND_RENDERING + UPPER_FLOORS,
    "scanner": GUI_AND_RENDERING + UPPER_FLOORS,
    "guidance.py": GUI_AND_RENDERING + UPPER_FLOORS + ("navapp.session", "navapp.imaging"),
    "igtl": GUI_AND_RENDERING
    + UPPER_FLOORS
    + ("navapp.robot", "navapp.tracking", "navapp.imaging"),
    "imaging": GUI_AND_RENDERING + UPPER_FLOORS,
    "robot": GUI_AND_RENDERING + UPPER_FLOORS + ("navapp.tracking",),
    "tracking": GUI_AND_RENDERING + UPPER_FLOORS,
    "scene": ("PySide6", "navapp.ui", *UPPER_FLOORS),
    "ui": ("navapp.cli", "navapp.commands"),
}


def imported_modules(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def files_of(entry: str) -> list[Path]:
    target = PACKAGE / entry
    if target.is_dir():
        return sorted(target.rglob("*.py"))
    return [target] if target.exists() else []


@pytest.mark.parametrize("entry", sorted(FORBIDDEN))
def test_floor_does_not_import_upward(entry):
    violations = []
    for path in files_of(entry):
        for lineno, name in imported_modules(path):
            for banned in FORBIDDEN[entry]:
                if name == banned or name.startswith(banned + "."):
                    violations.append(f"{path.relative_to(PACKAGE.parent)}:{lineno} imports {name}")
    assert not violations, "\n".join(violations)


def test_engine_import_does_not_load_qt_or_vtk():
    """Importing the engine floors in a fresh interpreter pulls in neither Qt nor VTK."""
    engine = [
        f"navapp.{p.stem}" if p.is_file() else f"navapp.{p.name}"
        for p in sorted(PACKAGE.iterdir())
        if (
            p.suffix == ".py"
            and p.stem in {"geometry", "sequence", "planning", "session", "scanner"}
        )
        or (p.is_dir() and p.name in {"igtl", "imaging", "robot", "tracking", "scanner"})
    ]
    code = (
        "import importlib, sys\n"
        f"for m in {engine!r}: importlib.import_module(m)\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('PySide6', 'vtk', 'vtkmodules'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"engine imports loaded: {out.stdout.strip()}"


def test_ruff_finds_no_lint_errors():
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    if not Path(ruff).exists():
        pytest.skip("ruff not installed")
    root = PACKAGE.parent
    out = subprocess.run(
        [ruff, "check", "--no-cache", "navapp", "tests", "benchmarks"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_import_linter_contracts_are_kept():
    """The pyproject's import-linter contracts (indirect imports included) hold."""
    lint = Path(sys.executable).with_name("lint-imports")
    if not lint.exists():
        pytest.skip("import-linter not installed")
    out = subprocess.run(
        [str(lint), "--no-cache"], cwd=PACKAGE.parent, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "broken" in out.stdout and " 0 broken" in out.stdout
