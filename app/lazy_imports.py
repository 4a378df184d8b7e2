"""Open3D without its Plotly viewer at import: ``open3d.visualization.draw_plotly`` loads when first called.

``import open3d`` imports ``open3d.visualization``, which imports its Plotly viewer (``draw_plotly``), which
imports Dash and Plotly: 0.3–0.5 s of CPU in every process that touches a point cloud, for a viewer uvbot never
opens. :func:`defer_open3d_plotly` (run by ``app/__init__.py``, before any module of the app imports Open3D)
puts a stand-in for that one module in ``sys.modules``: its three functions, and any other name asked of it,
load the real module and hand over to it. Nothing else of Open3D changes; a process that imported Open3D
before the app is left as it is.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
import types
from collections.abc import Callable
from typing import Any

OPEN3D_PLOTLY = "open3d.visualization.draw_plotly"
_FUNCTIONS = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")
"""What ``open3d/visualization/__init__.py`` imports from the module."""


def _real_module(stand_in: types.ModuleType) -> types.ModuleType:
    """The real ``draw_plotly`` module, loaded now (in place of the stand-in) if it was not yet."""
    mod = sys.modules.get(OPEN3D_PLOTLY)
    if mod is not None and mod is not stand_in:
        return mod
    import open3d.visualization as vis

    spec = importlib.machinery.PathFinder.find_spec(OPEN3D_PLOTLY, list(vis.__path__))
    if spec is None or spec.loader is None:
        raise ImportError(f"{OPEN3D_PLOTLY} not found", name=OPEN3D_PLOTLY)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[OPEN3D_PLOTLY] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        sys.modules[OPEN3D_PLOTLY] = stand_in
        raise
    return mod


def _handing_over(stand_in: types.ModuleType, name: str) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        return getattr(_real_module(stand_in), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"open3d.visualization.{name}, loaded on first call (app/lazy_imports.py)."
    return call


def defer_open3d_plotly() -> bool:
    """Put the stand-in for Open3D's Plotly viewer in ``sys.modules``; False if Open3D was imported already."""
    if "open3d" in sys.modules or OPEN3D_PLOTLY in sys.modules:
        return False
    if importlib.util.find_spec("open3d") is None:
        return False
    stand_in = types.ModuleType(OPEN3D_PLOTLY, "Stand-in: the real module loads on first use (app/lazy_imports.py).")
    for name in _FUNCTIONS:
        setattr(stand_in, name, _handing_over(stand_in, name))

    def module_getattr(name: str) -> Any:
        if name.startswith("__"):  # the import system's own questions (__path__, ...): a plain module's answers
            raise AttributeError(name)
        return getattr(_real_module(stand_in), name)

    stand_in.__getattr__ = module_getattr  # type: ignore[method-assign]  # PEP 562
    sys.modules[OPEN3D_PLOTLY] = stand_in
    return True
