"""Web-server memory under load: RSS before and after opening and closing many websocket clients.

Starts the web app on the demo scene in this process (port 0), opens a tab with the tests' real viser
websocket client (tests/viser_ws.py), waits until the page's state arrived, closes it, and repeats.
Prints one JSON object: RSS [MB] after a warm-up, right after the clients, settled (once the server's
own release after the last disconnect ran) and after a forced ``gc.collect`` + ``malloc_trim`` (which
tells memory the allocator keeps from memory still referenced), the per-client state viser still holds,
and the growth against the target (< 50 MB over 500 clients). ``BENCH_NO_FIX=1`` turns the server's
memory release off (app/ui/memory.py) for the "before" figure.

Usage: ``python bench/bench_clients.py [CLIENTS]`` (default 500).
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.ui.memory import RELEASE_DELAY_S
from app.ui.server import start
from tests.viser_ws import WsTab

TARGET_GROWTH_MB = 50.0
WARM_UP_CLIENTS = 10


def rss_mb() -> float:
    """Resident set size of this process [MB]."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def malloc_trim() -> None:
    """Give glibc's free heap pages back to the system (no-op elsewhere)."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def one_client(server, port: int) -> None:
    """Open a tab, wait until the server counts it and its state arrived, close it, wait until it is gone."""
    before = set(server.get_clients())
    tab = WsTab(port)
    tab.wait_for(lambda: len(set(server.get_clients()) - before) > 0 and len(tab.messages) > 50, timeout_s=20.0)
    tab.close()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and set(server.get_clients()) - before:
        time.sleep(0.01)


def main(clients: int = 500) -> dict[str, float | int | bool]:
    """Run the bench; returns (and prints) the figures."""
    if os.environ.get("BENCH_NO_FIX"):  # the defaults, for the "before" figure
        from app.ui import memory

        memory.limit_allocator_retention = lambda: False
        memory.schedule_release = lambda *_: None
    server, app = start("demo", port=0, report_root=Path(tempfile.mkdtemp(prefix="uvbot-bench-")))
    port = server.get_port()
    try:
        for t in threading.enumerate():  # the app's warm-up (compiling, a small plan) is not the clients' memory
            if t.name == "uvbot-warm":
                t.join()
        for _ in range(WARM_UP_CLIENTS):
            one_client(server, port)
        gc.collect()
        malloc_trim()
        before = rss_mb()
        t0 = time.perf_counter()
        for _ in range(clients):
            one_client(server, port)
        elapsed = time.perf_counter() - t0
        after = rss_mb()
        time.sleep(RELEASE_DELAY_S + 1.0)  # the server's own release after the last disconnect
        settled = rss_mb()
        gc.collect()
        malloc_trim()
        trimmed = rss_mb()
        handler = server._websock_server  # viser's per-client state: what it still holds once every tab closed
        out = {
            "clients": clients,
            "seconds": round(elapsed, 1),
            "rss_before_mb": round(before, 1),
            "rss_after_mb": round(after, 1),
            "rss_settled_mb": round(settled, 1),
            "rss_after_trim_mb": round(trimmed, 1),
            "growth_mb": round(after - before, 1),
            "growth_settled_mb": round(settled - before, 1),
            "growth_after_trim_mb": round(trimmed - before, 1),
            "clients_left": len(server.get_clients()),
            "viser_client_states_left": len(handler._client_state_from_id),
            "viser_cursors_left": len(handler._broadcast_buffer.generator_cursors),
            "target_growth_mb": TARGET_GROWTH_MB,
            "met": (settled - before) < TARGET_GROWTH_MB,
        }
    finally:
        app.close()
        server.stop()
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 500)
