"""A real supervisor app (viser server + session) on a loopback port for the UI and browser tests."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from typing import Any

import viser

from app.ui.server import UvApp, start


@contextlib.contextmanager
def running_app(scene_spec: str = "demo", **options: Any) -> Iterator[tuple[viser.ViserServer, UvApp]]:
    """``start(scene_spec, port=0, **options)`` on 127.0.0.1; the app and its server are closed on exit."""
    with warnings.catch_warnings():  # guv-calcs sets a pandas option that pandas 3 deprecates (on first load only)
        warnings.filterwarnings("ignore", message=".*mode.chained_assignment.*")
        server, app = start(scene_spec, host="127.0.0.1", port=0, **options)
    try:
        yield server, app
    finally:
        app.close()
        server.stop()
