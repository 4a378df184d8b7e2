"""Open3D imported through the app leaves its Plotly viewer (Dash, Plotly) unloaded until it is called."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout


def test_open3d_through_the_app_skips_dash() -> None:
    out = _run("import sys, app, open3d; print('dash' in sys.modules, 'plotly' in sys.modules)")
    assert out.split() == ["False", "False"]


def test_the_viewer_still_works_when_called() -> None:
    code = (
        "import sys, app, numpy as np, open3d as o3d\n"
        "pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.zeros((3, 3))))\n"
        "fig = o3d.visualization.get_plotly_fig([pc])\n"
        "real = sys.modules['open3d.visualization.draw_plotly']\n"
        "print(type(fig).__name__, 'dash' in sys.modules, hasattr(real, 'get_point_object'))"
    )
    assert _run(code).split() == ["Figure", "True", "True"]


def test_open3d_imported_first_is_left_alone() -> None:
    out = _run("import sys, open3d; import app; print(type(sys.modules['open3d.visualization.draw_plotly']).__name__,"
               " 'dash' in sys.modules)")  # fmt: skip
    assert out.split() == ["module", "True"]
