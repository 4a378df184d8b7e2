"""Checking the web app's address before viser starts: viser hangs on a bad one.

viser's server thread retries the next port on any OSError, 1000 times, and signals "ready" only once
bound: an unresolvable host (``no.such.host.invalid``) or an address of another machine never binds, so
``ViserServer()`` waits for ever; a port ≥ 65536 raises OverflowError in that thread and the same wait
follows. A port that is merely in use is moved on by viser; :func:`moved_port_note` says so.
"""

from __future__ import annotations

import errno
import socket

from app.exceptions import InputError


def check_listen_address(host: str, port: int) -> None:
    """Refuse a host or port the web app cannot listen on, naming the value.

    Port 0 lets the system pick a free port; a port in use is allowed (the next free one is taken).

    Raises:
        InputError: port outside 0–65535, a host name that does not resolve, or an address not of this machine.
    """
    if not (isinstance(port, int) and 0 <= port <= 65535):
        raise InputError(f"--port {port} is not allowed: a TCP port is 0–65535 (0: any free port; default 8080)")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise InputError(
            f"--host {host!r} does not resolve ({exc}): give an address of this machine, e.g. 127.0.0.1 or 0.0.0.0"
        ) from None
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        try:
            s.bind((addr[0], 0))  # the address, on any port: is it one of this machine's?
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise InputError(
                    f"--host {host!r} ({addr[0]}) is not an address of this machine ({exc.strerror}):"
                    " give 127.0.0.1 (this machine only) or 0.0.0.0 (every interface)"
                ) from None


def moved_port_note(asked: int, bound: int) -> str | None:
    """The line to print when viser moved off a port in use (None when it got the port asked for)."""
    if asked in (0, bound):
        return None
    return f"uvbot serve: port {asked} is in use; serving on port {bound} instead"
