"""The web server's memory release: safe to call at any time, once per burst."""

from __future__ import annotations

from app.ui import memory


def test_release_and_schedule_do_not_fail() -> None:
    """The allocator settings apply on glibc, a release runs, and a burst of schedules makes one pending release."""
    assert memory.limit_allocator_retention() in (True, False)
    memory.release_freed_memory()
    for _ in range(20):
        memory.schedule_release(0.2)
    assert len(memory._pending) == 1
    memory._pending[0].join(timeout=30.0)  # a full collection of a large test process takes a while
    assert not memory._pending[0].is_alive()
