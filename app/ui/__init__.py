"""The supervisor web app on viser: scene, corner editor, menu, heat map, sensor panel, one shared session."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # what __getattr__ hands out, for type checkers
    from app.ui.server import UvApp, serve, start
    from app.ui.session import Session

__all__ = ["Session", "UvApp", "serve", "start"]


def __getattr__(name: str) -> Any:
    """Import the app lazily: ``app.io.report`` uses ``app.ui.heatmap`` without pulling in viser's server."""
    if name in ("UvApp", "serve", "start"):
        from app.ui import server

        return getattr(server, name)
    if name == "Session":
        from app.ui.session import Session

        return Session
    raise AttributeError(f"module 'app.ui' has no attribute {name!r}")
