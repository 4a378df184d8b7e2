"""Shared fixtures: the ../shared data folder (skipped cleanly when absent), and a robot fault to inject."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (derandomized), so a suite that passed passes again and a
# certificate-grade CI run is reproducible; `--hypothesis-profile explore` draws fresh random examples.
settings.register_profile("repro", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=1000)
settings.load_profile("repro")

from tests.ros_rig import ros_rig  # noqa: E402, F401 (the real ROS rig, one per session; after the hypothesis profile)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


@pytest.fixture(scope="session", autouse=True)
def uvbot_data_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Every test's history and report folders are in a temporary data dir, never the user's; arming 0.2 s.

    The UV-C arming countdown is short (0.2 s instead of 10 s) unless a test sets it. Session-scoped so
    that it is in place before module-scoped fixtures start an app (a function-scoped
    one would come after them).
    """
    path = tmp_path_factory.mktemp("uvbot-data")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("UVBOT_DATA_DIR", str(path))
        mp.delenv("UVBOT_DB", raising=False)
        mp.setenv("UVBOT_ARMING_DELAY", "0.2")
        yield path


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test that uses ``shared_dir`` (directly or through another fixture) ``shared``.

    So ``-m "not shared"`` deselects exactly the tests that read ../shared; a marker added by the fixture
    itself would come too late for ``-m``.
    """
    for item in items:
        if "shared_dir" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.shared)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The ../shared folder of real measurements; the test is skipped when it is absent.

    Every test that reads ../shared takes it through this fixture (and is marked ``shared`` for that).
    """
    if not (SHARED / "data").is_dir():
        pytest.skip("../shared is absent (users don't have it; CI does)")
    return SHARED


@pytest.fixture
def robot_fault(monkeypatch: pytest.MonkeyPatch) -> Callable[[str], None]:
    """``robot_fault(message)``: the simulated robot's next run raises ``message`` after 20 lamp-on batches.

    The run is real up to there (the lagging simulator, its joint-state batches, the accumulators); only
    the driver's failure is injected, as a RuntimeError from the joint-state callback.
    """
    import app.job.execution

    real = app.job.execution.execute_robot

    def arm(message: str) -> None:
        def faulty(plan, backend, *, on_samples, **kwargs):
            lit = [0]

            def relay(times_s, positions_m, axes, lamp_on, state):
                on_samples(times_s, positions_m, axes, lamp_on, state)
                lit[0] += bool(np.any(lamp_on))
                if lit[0] == 20:
                    raise RuntimeError(message)

            return real(plan, backend, on_samples=relay, **kwargs)

        monkeypatch.setattr(app.job.execution, "execute_robot", faulty)

    return arm
