"""Keeping the web server's memory flat while tabs come and go: garbage cycles and glibc, not leaked objects.

Each new tab makes viser serialise the whole scene for it (the point cloud, the robot's meshes, the heat
map: tens of MB of msgpack and zstd buffers) and a closed tab's buffers stay in reference cycles (its
asyncio tasks, their frames) until the collector's next full pass, which on this heap comes rarely; what
is then freed, glibc's heap keeps. Measured with ``bench/bench_clients.py`` (500 tabs opened and closed,
demo scene): RSS +590 MB with the defaults, of which a forced ``gc.collect`` + ``malloc_trim`` gave back
all but 74 MB; tracemalloc found no Python object of ours or viser's left behind, and viser drops its
per-client state on disconnect (its client map and message cursors are empty afterwards). So nothing to
fix in viser or in our per-tab state (we keep none); the work-around is here: a full collection and a
trim shortly after each burst of disconnects, and a fixed mmap threshold so that large buffers go back to
the system when freed. With it: +21 MB settled over 500 tabs (44–58 MB right after the last one).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import threading

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 1 << 20
"""Allocations from this size on are mmapped, so freeing them returns the memory (and the threshold
stays fixed instead of growing with each freed buffer) [B]."""
TRIM_THRESHOLD_BYTES = 8 << 20
"""Free memory at the heap's top beyond this is given back at once [B]."""


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        lib = ctypes.CDLL(name or "libc.so.6")
        lib.mallopt  # noqa: B018 - glibc only
        lib.malloc_trim  # noqa: B018
    except (OSError, AttributeError):
        return None
    return lib


_LIBC = _libc()
_trim_lock = threading.Lock()
_schedule_lock = threading.Lock()
_pending: list[threading.Timer] = []
RELEASE_DELAY_S = 1.0
"""A release runs this long after the first disconnect of a burst, once for the burst: a full collection
of the server's heap takes ~0.5 s (holding the GIL), too long to run on every disconnect [s]."""


def limit_allocator_retention() -> bool:
    """Fix glibc's mmap and trim thresholds for this process; False where the allocator is not glibc's."""
    if _LIBC is None:
        return False
    ok = _LIBC.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    return _LIBC.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1 and ok


def release_freed_memory() -> None:
    """Collect cyclic garbage, then give the heap's free pages back to the system (``malloc_trim``).

    A closed websocket's buffers hang in reference cycles (its asyncio tasks and their frames) until the
    collector's next full pass, so the trim alone finds little to give back. One pass at a time; a call
    while one runs is dropped (the running one frees that memory too).
    """
    if not _trim_lock.acquire(blocking=False):
        return
    try:
        gc.collect()
        if _LIBC is not None:
            _LIBC.malloc_trim(0)
    finally:
        _trim_lock.release()


def schedule_release(delay_s: float = RELEASE_DELAY_S) -> None:
    """Run :func:`release_freed_memory` ``delay_s`` from now in a daemon thread, unless one is pending."""
    with _schedule_lock:
        if _pending and _pending[0].is_alive():
            return
        timer = threading.Timer(delay_s, release_freed_memory)
        timer.daemon = True
        _pending[:] = [timer]
        timer.start()
