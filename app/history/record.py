"""From a run's report to the history's job row, and the job's own block of the report (surface, robot, events)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from app.history.decision import SignOff
from app.history.store import JobHistory
from app.io.manifest import folder_sha256
from app.job.events import JobEvent


def job_block(
    *,
    surface: str,
    robot: str,
    events: list[JobEvent],
    lamp_on_s: float,
    lamp_hours_before: float,
    arming_delay_s: float | None = None,
) -> dict[str, Any]:
    """The report's ``job`` block: what the certificate prints besides the plan and the verdict."""
    started = next((e.at_utc for e in events if e.kind == "start"), None)
    ended = next((e.at_utc for e in reversed(events) if e.kind in ("end", "stop", "fault", "lamp_limit", "cancelled")),
                 None)  # fmt: skip
    return {
        "surface": surface,
        "robot": robot,
        "started_utc": started,
        "ended_utc": ended,
        "lamp_on_s": lamp_on_s,
        "lamp_hours_before": lamp_hours_before,
        "arming_delay_s": arming_delay_s,
        "interruptions": sum(e.kind == "interruption" for e in events),
        "events": [e.to_dict() for e in events],
    }


def add_sign_off(report: dict[str, Any], decision: SignOff) -> dict[str, Any]:
    """The report with the supervisor's sign-off (operator, decision, reason, time)."""
    return {
        **report,
        "sign_off": {
            "operator": decision.operator,
            "decision": decision.decision,
            "reason": decision.reason,
            "at_utc": decision.at_utc,
        },
    }


def job_fields(report: dict[str, Any]) -> dict[str, Any]:
    """The history's columns of a run from its report (``build_report`` plus the ``job`` block)."""
    job = report.get("job", {})
    judged = report.get("executed", report.get("predicted", {}))
    pathogen = report.get("pathogen")
    return {
        "surface": job.get("surface") or "unnamed surface",
        "robot": job.get("robot") or "sim",
        "pathogen": None if pathogen is None else pathogen.get("name"),
        "k_m2_per_j": report["k_m2_per_j"],
        "reduction_percent": report["reduction_percent"],
        "required_dose_j_per_m2": report["required_dose_j_per_m2"],
        "lamp": report["lamp"]["name"],
        "height_m": report.get("height_m"),
        "plan": {
            k: report.get(k)
            for k in (
                "speed_rule",
                "speed_m_per_s",
                "lane_spacing_m",
                "path_length_m",
                "planned_duration_s",
                "region_area_m2",
                "parts",
                "base_motion",
                "reachable_fraction",
                "lane_speeds_m_per_s",
            )
        },
        "started_utc": job.get("started_utc"),
        "ended_utc": job.get("ended_utc"),
        "duration_s": judged.get("duration_s"),
        "lamp_on_s": job.get("lamp_on_s"),
        "verdict": report.get("verdict"),
        "figures": {
            k: judged.get(k)
            for k in (
                "min_dose_j_per_m2",
                "mean_dose_j_per_m2",
                "max_dose_j_per_m2",
                "coverage_fraction",
                "failing_area_m2",
                "judged_on",
            )
        }
        | {"verdict_reason": report.get("verdict_reason"), "interruptions": job.get("interruptions", 0)},
    }


def record_run(history: JobHistory, report: dict[str, Any], report_dir: Path | None = None) -> int:
    """Insert a run into the history with its events; with ``report_dir`` also its folder and file hashes."""
    fields = job_fields(report)
    if report_dir is not None:
        fields |= {"report_dir": str(Path(report_dir).resolve()), "files_sha256": folder_sha256(report_dir)}
    events = [JobEvent(**e) for e in report.get("job", {}).get("events", [])]
    return history.add_job(fields, events)


def record_decision(history: JobHistory, job_id: int, decision: SignOff, report_dir: Path) -> None:
    """The decision on a recorded run, with the signed report folder and its hashes."""
    history.update_job(
        job_id,
        operator=decision.operator,
        decision=decision.decision,
        decision_reason=decision.reason or None,
        decided_utc=decision.at_utc,
        report_dir=str(Path(report_dir).resolve()),
        files_sha256=folder_sha256(report_dir),
    )
    history.add_events(
        job_id,
        [JobEvent(kind="decision", detail=f"{decision.decision} by {decision.operator}"
                  + (f": {decision.reason}" if decision.reason else ""), at_utc=decision.at_utc)],
    )  # fmt: skip
