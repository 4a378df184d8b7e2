"""`uvbot plan` shows a progress bar on a terminal (a pty) and nothing extra with --json or on a pipe."""

from __future__ import annotations

import json
import os
import pty
import re
import select
import subprocess
import sys
from pathlib import Path

from app.cli import EXIT_FAIL
from app.cli_progress import CliProgress

CORNERS = "0.6,-0.1,0.72 0.8,-0.1,0.72 0.8,0.1,0.72 0.6,0.1,0.72"
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _args(out: Path, *extra: str) -> list[str]:
    """A short job: a 20 × 20 cm patch of the demo table, planned and executed on the simulated Fetch."""
    return [sys.executable, "-m", "app", "plan", "--scene", "demo", "--corners", CORNERS, "--k", "0.0867",
            "--reduction", "90", "--execute", "--out", str(out), *extra]  # fmt: skip


def _run_on_pty(args: list[str]) -> tuple[int, str]:
    """Run with stdout on a pseudo-terminal (as in a shell); (exit code, everything written to it)."""
    master, slave = pty.openpty()
    env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "140"}
    env.pop("NO_COLOR", None)
    proc = subprocess.Popen(args, stdout=slave, stderr=subprocess.DEVNULL, env=env)
    os.close(slave)
    chunks: list[bytes] = []
    while True:
        ready, _, _ = select.select([master], [], [], 0.2)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    proc.wait(timeout=300)
    os.close(master)
    return proc.returncode, b"".join(chunks).decode("utf-8", errors="replace")


def test_terminal_shows_the_steps_then_the_summary(tmp_path: Path) -> None:
    """On a terminal the bar names planning and executing (lamp, dose minimum), then the summary stays."""
    code, out = _run_on_pty(_args(tmp_path / "run"))
    assert code in (0, EXIT_FAIL), out[-2000:]  # a run that fails a cell exits EXIT_FAIL
    text = ANSI.sub("", out)
    assert "loading the scene" in text
    assert "planning" in text
    assert "executing" in text
    assert re.search(r"lamp (on|off)", text)
    assert "dose min" in text
    assert "verdict        " in text
    summary = text[text.rindex("required dose") :]  # the bar was cleared before the summary, which stays
    assert "━" not in summary
    assert "report         " in summary


def test_json_on_a_terminal_is_the_json_alone(tmp_path: Path) -> None:
    """With --json on a terminal stdout holds one JSON document and no escape sequences."""
    code, out = _run_on_pty(_args(tmp_path / "run", "--json"))
    assert code in (0, EXIT_FAIL), out[-2000:]  # a run that fails a cell exits EXIT_FAIL
    assert "\x1b" not in out
    assert json.loads(out)["verdict"] in ("pass", "fail")


def test_pipe_gets_the_summary_alone(tmp_path: Path) -> None:
    """With stdout on a pipe there is no bar: the summary's lines only, stderr empty."""
    r = subprocess.run(_args(tmp_path / "run"), capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode in (0, EXIT_FAIL), r.stderr
    assert "\x1b" not in r.stdout
    assert "\r" not in r.stdout
    assert r.stdout.startswith("required dose")
    assert "executing" not in r.stdout
    assert r.stderr == ""


def test_disabled_progress_does_nothing() -> None:
    """A disabled progress display runs the steps and draws nothing."""
    ran = []
    with CliProgress(enabled=False) as p, p.step("x"):
        ran.append(1)
    assert ran == [1]
