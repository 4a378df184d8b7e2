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
    """``start(scene_spec, port=0, **options)`` on 127.0.0.1; the app and its server are closed on exit.

    The app is handed over once its world model is built (the shadow occluder, which the warm-up started): the
    first app of a test session finds the disk cache empty (a temporary data dir) and builds the demo's in about
    a minute, which the UI tests' timeouts are not about.
    """
    with warnings.catch_warnings():  # guv-calcs sets a pandas option that pandas 3 deprecates (on first load only)
        warnings.filterwarnings("ignore", message=".*mode.chained_assignment.*")
        server, app = start(scene_spec, host="127.0.0.1", port=0, **options)
    try:
        _ = app.scene.occluder  # the warm-up's build, shared (app.job.scene._BUILD_LOCK)
        yield server, app
    finally:
        app.close()
        server.stop()
