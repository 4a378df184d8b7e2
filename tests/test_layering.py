"""The layers hold, read from the real imports (``ast``; lazy and TYPE_CHECKING imports included).

Dependency order, lowest first (a module imports only from its own layer or below, and no two modules import
each other, directly or round a circle):

    exceptions, compiled, geometry, lamp_path, signals, lazy_imports, cancel, background  <  dose  <  world, formats
    <  planning  <  robot, sensors, ros  <  job  <  io, history  <  ui, cli (and its progress bar, cli_progress)

app/dose is pure maths (no viser, serial, robot, open3d or file I/O); app/planning is pure too but may use
Open3D's geometry (normals of the real surface's points), never its file readers.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
APP = ROOT / "app"

LAYERS: dict[str, int] = {
    "app": 0,
    "app.exceptions": 0,
    "app.compiled": 0,
    "app.geometry": 0,
    "app.lamp_path": 0,
    "app.signals": 0,
    "app.cancel": 0,
    "app.background": 0,
    "app.lazy_imports": 0,
    "app.dose": 1,
    "app.world": 2,
    "app.formats": 2,
    "app.planning": 3,
    "app.robot": 4,
    "app.sensors": 4,
    "app.ros": 4,
    "app.job": 5,
    "app.io": 6,
    "app.history": 6,
    "app.ui": 7,
    "app.cli": 7,
    "app.cli_progress": 7,
    "app.__main__": 7,
}
PURE: dict[str, tuple[str, ...]] = {
    "dose": ("viser", "serial", "app.ui", "app.io", "app.robot", "open3d", "pathlib"),
    "planning": ("viser", "serial", "app.ui", "app.io", "app.robot", "open3d.io", "pathlib"),
}
FORBIDDEN_CALLS = ("open",)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every app module this file imports, anywhere in it (``from app.x import y`` counts app.x.y if a module)."""
    mod = _module_name(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "app"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            if name.split(".")[0] != "app":
                continue
            out.add(name)
            for a in node.names:  # ``from app.job import plan`` imports the module app.job.plan
                if _module_path(f"{name}.{a.name}") is not None:
                    out.add(f"{name}.{a.name}")
    out.discard(mod)
    return out


def _module_path(name: str) -> Path | None:
    p = ROOT.joinpath(*name.split("."))
    for cand in (p.with_suffix(".py"), p / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def _layer(name: str) -> int:
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        key = ".".join(parts[:k])
        if key in LAYERS:
            return LAYERS[key]
    raise AssertionError(f"{name} is in no layer: add it to LAYERS (and to the order in this file's docstring)")


def _graph() -> dict[str, set[str]]:
    files = sorted(APP.rglob("*.py"))
    return {_module_name(p): {i for i in _imports(p) if _module_path(i) is not None} for p in files}


def test_every_import_goes_down_or_sideways() -> None:
    """No module imports from a layer above its own."""
    upward = [
        f"{m} (layer {_layer(m)}) imports {d} (layer {_layer(d)})"
        for m, deps in _graph().items()
        for d in sorted(deps)
        if _layer(d) > _layer(m)
    ]
    assert not upward, "\n".join(upward)


def test_no_import_cycles() -> None:
    """The module import graph is acyclic (a package's __init__ re-exporting its own modules excepted)."""
    graph = _graph()
    for m in graph:  # an __init__ that re-exports its package's modules is not part of a circle
        graph[m] = {d for d in graph[m] if not (d.startswith(m + ".") and _module_path(m).name == "__init__.py")}  # type: ignore[union-attr]
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycle = [*stack[stack.index(d) :], d]
                raise AssertionError("import cycle: " + " → ".join(cycle))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_rules_see_a_violation() -> None:
    """The checker itself: a lazy import from a higher layer inside a function is found."""
    tree_src = "def f():\n    from app.ui.server import serve\n"
    tmp = APP / "dose" / "_layering_probe.py"
    tmp.write_text(tree_src)
    try:
        deps = _imports(tmp)
        assert "app.ui.server" in deps
        assert _layer("app.ui.server") > _layer("app.dose._layering_probe")
    finally:
        tmp.unlink()


def _pure_files() -> list[Path]:
    return [p for pkg in PURE for p in sorted((APP / pkg).glob("*.py"))]


@pytest.mark.parametrize("path", _pure_files(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_pure_core_imports(path: Path) -> None:
    """A pure-core module imports no UI, serial, robot or file-I/O module and calls no open()."""
    forbidden = PURE[path.parent.name]
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            assert not any(name == m or name.startswith(m + ".") for m in forbidden), f"{path.name} imports {name}"
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            assert node.func.id not in FORBIDDEN_CALLS, f"{path.name} calls {node.func.id}()"


def test_ui_does_no_dose_maths() -> None:
    """app/ui never builds its own accumulator or irradiance: it shows what the core computed."""
    for path in sorted((APP / "ui").glob("*.py")):
        text = path.read_text()
        for name in ("irradiance_w_per_m2", "DoseAccumulator(", "perpendicular_irradiance"):
            assert name not in text, f"{path.name} uses {name}"
