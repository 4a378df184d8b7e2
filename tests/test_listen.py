"""The web app's address, checked before viser (which hangs on a bad one)."""

from __future__ import annotations

import socket

import pytest

from app.exceptions import InputError
from app.ui.listen import check_listen_address, moved_port_note


@pytest.mark.parametrize(
    ("host", "port", "match"),
    [
        ("127.0.0.1", 70000, "--port 70000"),
        ("127.0.0.1", -1, "--port -1"),
        ("no.such.host.invalid", 8080, "does not resolve"),
        ("192.0.2.1", 8080, "not an address of this machine"),
    ],
)
def test_bad_addresses_are_refused(host: str, port: int, match: str) -> None:
    """A port outside 0–65535, a name that does not resolve, another machine's address: refused by name."""
    with pytest.raises(InputError, match=match):
        check_listen_address(host, port)


def test_a_port_in_use_is_allowed_and_reported() -> None:
    """A taken port passes (viser takes the next one) and the note names both ports."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        check_listen_address("127.0.0.1", port)
    assert moved_port_note(port, port + 1) == f"uvbot serve: port {port} is in use; serving on port {port + 1} instead"
    assert moved_port_note(8080, 8080) is None
    assert moved_port_note(0, 43211) is None
