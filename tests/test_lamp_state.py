"""Tests for lamp pose sources: a timed path and live-pushed poses, read as lamp_state(t)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.exceptions import InputError
from app.lamp_path import LampPath
from app.sensors.lamp_state import LampPoseFeed, lamp_state_from_path


def test_lamp_state_from_path() -> None:
    """A two-sample path is interpolated linearly, lit inside it and dark after its end."""
    path = LampPath(
        times_s=np.array([0.0, 2.0]),
        positions_m=np.array([[0.0, 0, 1], [2, 0, 1]]),
        axes=np.array([[0.0, 0, -1], [0, 0, -1]]),
    )
    state = lamp_state_from_path(path)
    p, a, on = state(0.5)
    np.testing.assert_allclose(p, [0.5, 0, 1])
    np.testing.assert_allclose(a, [0, 0, -1])
    assert on
    assert not state(2.5)[2]


def test_feed_interpolates_and_holds() -> None:
    """Between pushes the pose is interpolated (axis renormalised); dark before the first; held after the last."""
    feed = LampPoseFeed()
    assert math.isnan(feed.latest_time_s())
    assert not feed(0.0)[2]
    feed.push(1.0, [0, 0, 1], [0, 0, -1], True)
    feed.push(2.0, [1, 0, 1], [1, 0, 0], False)
    p, a, on = feed(1.5)
    np.testing.assert_allclose(p, [0.5, 0, 1])
    np.testing.assert_allclose(a, np.array([0.5, 0, -0.5]) / math.sqrt(0.5))
    assert on
    p, _, on = feed(3.0)
    np.testing.assert_allclose(p, [1, 0, 1])
    assert not on
    assert feed.latest_time_s() == 2.0
    with pytest.raises(InputError, match="older than the last one"):
        feed.push(1.5, [0, 0, 1], [0, 0, -1], True)


def test_feed_forgets_old_poses() -> None:
    """Only the last keep_s seconds are kept: a time before them reads as dark."""
    feed = LampPoseFeed(keep_s=1.0)
    for k in range(50):
        feed.push(0.1 * k, [0, 0, 1], [0, 0, -1], True)
    assert not feed(1.0)[2]
    assert feed(4.0)[2]
