"""What ``uvbot plan`` is doing, as a progress bar on a terminal (rich); nothing at all when it is off.

The bar is drawn on stdout only when stdout is a terminal and the output is not JSON, and it is
transient: when a step ends its line goes, so what stays on the screen is the summary alone.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from typing import IO, Any

import numpy as np

POLL_S = 0.1
"""How often the bar reads a running execution's state [s] (10 Hz, as the web app's heat map)."""


class CliProgress:
    """Steps (loading, planning, writing) with a spinner and elapsed time; an execution with its robot time."""

    def __init__(self, *, enabled: bool, file: IO[str] | None = None) -> None:
        """A progress display on ``file`` (stdout by default) when ``enabled``; otherwise every call does nothing."""
        self.enabled = enabled
        self._progress: Any = None
        if enabled:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                SpinnerColumn(),
                TextColumn("{task.description}"),
                BarColumn(),
                TimeElapsedColumn(),
                console=Console(file=file),
                transient=True,
            )

    def __enter__(self) -> CliProgress:
        """Start drawing."""
        if self._progress is not None:
            self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop drawing and clear the bar."""
        self.close()

    def close(self) -> None:
        """Stop drawing and clear the bar (before the summary is printed); idempotent."""
        if self._progress is not None:
            self._progress.stop()
            self._progress = None

    @contextlib.contextmanager
    def step(self, description: str) -> Iterator[None]:
        """A step of unknown length (a pulsing bar) while the body runs."""
        if self._progress is None:
            yield
            return
        task = self._progress.add_task(description, total=None)
        try:
            yield
        finally:
            self._progress.remove_task(task)

    def watch(self, execution: Any, *, planned_s: float, required_dose_j_per_m2: float) -> None:
        """Follow a running ``JobExecution`` until it ends: robot time / planned time, lamp on or off, dose minimum.

        The dose minimum is taken over the region's cells of the executed plane-grid map so far.
        """
        if self._progress is None:
            return
        inside = execution.plan.predicted.grid.region_mask
        task = self._progress.add_task("executing", total=max(planned_s, 1e-9))
        try:
            while True:
                running = execution.running
                state = execution.state
                _, _, lamp_on = execution.lamp_state_at(state.robot_time_s)
                dose = np.asarray(execution.dose_j_per_m2)[inside]
                d_min = float(dose.min()) if dose.size else 0.0
                self._progress.update(
                    task,
                    completed=min(state.robot_time_s, planned_s),
                    description=(
                        f"executing {state.robot_time_s:5.1f} / {planned_s:.1f} s · lamp {'on ' if lamp_on else 'off'}"
                        f" · dose min {d_min:5.1f} / {required_dose_j_per_m2:.1f} J/m²"
                    ),
                )
                if not running:
                    break
                time.sleep(POLL_S)
        finally:
            self._progress.remove_task(task)
