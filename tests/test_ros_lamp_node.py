"""The robot-side lamp node: off by itself 0.5 s after the last command, a relay over pyserial, Python 2.7 syntax."""

from __future__ import annotations

import ast
from pathlib import Path

import serial

from app.ros import lamp_node
from app.ros.lamp_node import RELAY_OFF, RELAY_ON, LampWatchdog, SerialRelay

SOURCE = Path(lamp_node.__file__)


class Clock:
    """A hand-driven clock [s]."""

    def __init__(self) -> None:
        """Start at 100 s."""
        self.t = 100.0

    def __call__(self) -> float:
        """Now [s]."""
        return self.t


def test_lamp_goes_off_by_itself_after_half_a_second():
    """True holds the lamp on for 0.5 s; without a new command it is off after that; False is off at once."""
    clock = Clock()
    w = LampWatchdog(clock=clock)
    assert not w.is_on()
    w.command(True)
    clock.t += 0.49
    assert w.is_on()
    w.command(True)  # a command every 0.49 s keeps it on
    clock.t += 0.49
    assert w.is_on()
    clock.t += 0.02  # 0.51 s since the last command
    assert not w.is_on()
    w.command(True)
    w.command(False)
    assert not w.is_on()


def test_serial_relay_writes_one_frame_per_switch():
    """The relay frames go out on a change only (pyserial's loop:// port reads back what was written)."""
    relay = SerialRelay("loop://")
    relay.set(True)
    relay.set(True)
    relay.set(False)
    port: serial.Serial = relay.port
    assert port.read(8) == bytes.fromhex(RELAY_ON) + bytes.fromhex(RELAY_OFF)
    relay.close()


# What Python 2.7 cannot parse, as ast nodes of Python 3 (the node keeps to the subset without them).
PY3_ONLY_NODES = (ast.JoinedStr, ast.AnnAssign, ast.AsyncFunctionDef, ast.AsyncFor, ast.AsyncWith, ast.Await,
                  ast.Nonlocal, ast.NamedExpr, ast.YieldFrom, ast.MatchAs, ast.Match)  # fmt: skip


def test_lamp_node_keeps_to_python27_syntax():
    """Python 2.7 parses the node: it keeps to the subset without Python 3's syntax.

    No f-strings, annotations, keyword- or positional-only arguments, async, nonlocal, walrus, yield from, match,
    ``raise from``, starred targets, bare super(); print_function from __future__.
    """
    tree = ast.parse(SOURCE.read_text())
    bad = [type(n).__name__ for n in ast.walk(tree) if isinstance(n, PY3_ONLY_NODES)]
    for n in ast.walk(tree):
        if isinstance(n, ast.FunctionDef):
            a = n.args
            if n.returns is not None or any(x.annotation is not None for x in [*a.args, *a.kwonlyargs]):
                bad.append(f"annotation in {n.name}")
            if a.kwonlyargs or a.posonlyargs:
                bad.append(f"keyword-only or positional-only arguments in {n.name}")
        if isinstance(n, ast.Raise) and n.cause is not None:
            bad.append("raise ... from")
        if isinstance(n, ast.Starred) and isinstance(n.ctx, ast.Store):
            bad.append("starred assignment")
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "super" and not n.args:
            bad.append("super() without arguments")
    assert bad == []
    future = [n for n in tree.body if isinstance(n, ast.ImportFrom) and n.module == "__future__"]
    assert future
    assert {"print_function", "division"} <= {a.name for a in future[0].names}
    assert all(isinstance(b, ast.Name) and b.id == "object" for c in ast.walk(tree) if isinstance(c, ast.ClassDef)
               for b in c.bases)  # new-style classes on 2.7  # fmt: skip
