"""A supervisor station's records: each run into the history when it ends, each sign-off as a report folder."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from app.exceptions import InputError
from app.history.decision import SignOff, sign_off
from app.history.record import add_sign_off, job_block, record_decision, record_run
from app.history.store import JobHistory
from app.io.report import build_report, write_report_folder
from app.job.events import now_utc

log = logging.getLogger(__name__)


class Station:
    """Records runs and decisions of one web app (or any front end) in a history, and writes the signed folders."""

    def __init__(self, history: JobHistory | None, report_root: Path) -> None:
        """``history``: where jobs are recorded (None: not recorded); ``report_root``: parent of report folders."""
        self.history = history
        self.report_root = Path(report_root)

    def lamp_hours(self, lamp: str) -> float:
        """The lamp's hours counter [h] (0 without a history)."""
        return 0.0 if self.history is None else self.history.lamp_hours(lamp)

    def run_report(self, plan: Any, result: Any, execution: Any, *, surface: str) -> dict[str, Any]:
        """The report of a finished run with its job block (surface, robot, interlock events, lamp time)."""
        guard = getattr(execution, "interlocks", None)
        report = build_report(plan, result)
        report["job"] = job_block(
            surface=surface.strip() or "unnamed surface",
            robot=execution.backend.name,
            events=list(guard.events) if guard is not None else [],
            lamp_on_s=guard.lamp_on_s if guard is not None else 0.0,
            lamp_hours_before=self.lamp_hours(plan.lamp.name),
            arming_delay_s=guard.params.arming_delay_s if guard is not None else None,
        )
        return report

    def record_run(self, report: dict[str, Any]) -> int | None:
        """Record a finished run (not decided yet); its job id (None without a history)."""
        return None if self.history is None else record_run(self.history, report)

    def sign(
        self,
        plan: Any,
        result: Any,
        run_report: dict[str, Any],
        job_id: int | None,
        verdict: str,
        *,
        operator: str | None,
        reason: str | None,
    ) -> tuple[SignOff, Path]:
        """Check the decision, write the signed report folder (certificate included), record it.

        Raises:
            InputError: no operator, an unknown decision, a FAIL approved without a reason.
        """
        decision = sign_off(verdict, run_verdict=run_report["verdict"], operator=operator, reason=reason,
                            at_utc=now_utc())  # fmt: skip
        report = build_report(plan, result, supervisor=verdict, note=decision.reason)
        report["job"] = run_report.get("job", {})
        report = add_sign_off(report, decision)
        out = write_report_folder(self.report_root, plan, result, report)
        if self.history is not None:
            if job_id is None:
                job_id = record_run(self.history, report, out)
            record_decision(self.history, job_id, decision, out)
        return decision, out

    def jobs(self, *, limit: int = 15) -> list[dict[str, Any]]:
        """The latest recorded jobs, newest first (none without a history)."""
        return [] if self.history is None else self.history.jobs(limit=limit)

    def job(self, job_id: int) -> dict[str, Any]:
        """One recorded job with its events."""
        if self.history is None:
            raise InputError("this station keeps no history")
        return self.history.job(job_id)

    def job_file(self, job_id: int, name: str) -> bytes | None:
        """A file of the job's report folder (``certificate.pdf``, ``heatmap.png``); None when it has none."""
        folder = self.job(job_id).get("report_dir")
        path = Path(folder) / name if folder else None
        return path.read_bytes() if path is not None and path.is_file() else None
