"""Shared fixtures: the ../shared data folder (skipped cleanly when absent) and the seed lamp."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


@pytest.fixture
def shared_dir() -> Path:
    """The ../shared folder of real measurements; the test is skipped when it is absent."""
    if not (SHARED / "data").is_dir():
        pytest.skip("../shared is absent (users don't have it; CI does)")
    return SHARED
