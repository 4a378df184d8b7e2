"""The layers hold: app/dose and app/planning are pure (no viser, no serial, no file I/O)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE = ("dose", "planning")
FORBIDDEN_MODULES = ("viser", "serial", "app.ui", "app.io", "app.robot", "open3d", "pathlib")
FORBIDDEN_CALLS = ("open",)


def _py_files() -> list[Path]:
    return [p for pkg in PURE for p in sorted((ROOT / "app" / pkg).glob("*.py"))]


@pytest.mark.parametrize("path", _py_files(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_pure_core_imports(path: Path) -> None:
    """A pure-core module imports no UI, serial, robot or file-I/O module and calls no open()."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        for name in names:
            assert not any(name == m or name.startswith(m + ".") for m in FORBIDDEN_MODULES), (
                f"{path.name} imports {name}"
            )
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            assert node.func.id not in FORBIDDEN_CALLS, f"{path.name} calls {node.func.id}()"


def test_ui_does_no_dose_maths() -> None:
    """app/ui never builds its own accumulator or irradiance: it shows what the core computed."""
    for path in sorted((ROOT / "app" / "ui").glob("*.py")):
        text = path.read_text()
        for name in ("irradiance_w_per_m2", "DoseAccumulator(", "perpendicular_irradiance"):
            assert name not in text, f"{path.name} uses {name}"
