"""The command line's history side: ``uvbot history``, ``uvbot verify``, and the plan command's safety options."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.exceptions import InputError
from app.history.paths import reports_dir
from app.history.record import job_block, record_run
from app.history.store import JobHistory
from app.io.manifest import check_folder, read_manifest
from app.job.interlocks import DEFAULT_MAX_LAMP_ON_S, InterlockGuard, InterlockParams, SimulatedIntrusion
from app.job.ros_scene import watch_area

if TYPE_CHECKING:
    from app.ros.backend import RosFetch


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{value} s: must be ≥ 0")
    return value


def add_db_arg(p: argparse.ArgumentParser) -> None:
    """``--db URL`` (default: $UVBOT_DB, else SQLite in the data directory)."""
    p.add_argument("--db", default=None, help="history database URL, e.g. postgresql://user@host/db"
                   " (default: $UVBOT_DB, else SQLite in the user's data directory)")  # fmt: skip


def add_plan_args(p: argparse.ArgumentParser) -> None:
    """The plan command's options for the history, the report folder and the interlocks."""
    p.add_argument("--surface", default=None, help="the surface's name for the history, e.g. 'ward 3, bed table 2'")
    p.add_argument("--reports", type=Path, default=None,
                   help="parent of new report folders without --out (default: the data directory)")  # fmt: skip
    add_db_arg(p)
    p.add_argument("--arming-delay", type=_seconds, default=None,
                   help="countdown before the lamp comes on [s] (default 10, or $UVBOT_ARMING_DELAY)")  # fmt: skip
    p.add_argument("--max-lamp-on", type=_seconds, default=DEFAULT_MAX_LAMP_ON_S,
                   help="most lamp-on time of the job [s] (default 1800)")  # fmt: skip
    p.add_argument("--intrusion-at", type=_seconds, default=None,
                   help="with --execute on the simulator: a person walks in at this robot time [s]")  # fmt: skip
    p.add_argument("--intrusion-for", type=_seconds, default=5.0,
                   help="how long the simulated person stays in the area [s] (default 5)")  # fmt: skip


def guard_for(args: argparse.Namespace, backend: RosFetch | None = None) -> InterlockGuard:
    """The interlocks of a CLI run: the countdown, the lamp-on limit, a simulated person; resumes by itself.

    On a robot on ROS (``backend``), its presence topic and base laser report to the guard's area monitor.
    """
    kw: dict[str, Any] = {"max_lamp_on_s": args.max_lamp_on, "auto_resume": True}
    if args.arming_delay is not None:
        kw["arming_delay_s"] = args.arming_delay
    sources = () if args.intrusion_at is None else (SimulatedIntrusion(args.intrusion_at, args.intrusion_for),)
    guard = InterlockGuard(InterlockParams(**kw), sources=sources)
    watch_area(backend, guard.monitor)
    return guard


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-")[:40] or "job"


def report_dir_for(args: argparse.Namespace) -> Path:
    """``--out``, else a new folder ``<reports>/<UTC time>_<surface>`` (never /tmp unless asked)."""
    if args.out is not None:
        return Path(args.out)
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%S_%fZ")
    return (args.reports or reports_dir()) / f"{stamp}_{_slug(args.surface or 'job')}"


def annotate(report: dict[str, Any], args: argparse.Namespace, execution: Any, history: JobHistory) -> dict[str, Any]:
    """The report with its ``job`` block (surface, robot, events, lamp hours) for a CLI run."""
    guard = execution.interlocks if execution is not None else None
    lamp = report["lamp"]["name"]
    return {
        **report,
        "job": job_block(
            surface=args.surface or "unnamed surface",
            robot=execution.backend.name if execution is not None else "none (planned only)",
            events=list(guard.events) if guard is not None else [],
            lamp_on_s=guard.lamp_on_s if guard is not None else 0.0,
            lamp_hours_before=history.lamp_hours(lamp),
            arming_delay_s=guard.params.arming_delay_s if guard is not None else None,
        ),
    }


def record(history: JobHistory, report: dict[str, Any], out: Path) -> int:
    """Record an executed CLI run (not yet approved) with its report folder's hashes."""
    return record_run(history, report, out)


def add_history_parsers(sub: Any) -> None:
    """``uvbot history`` and ``uvbot verify``."""
    h = sub.add_parser("history", help="list the recorded jobs")
    add_db_arg(h)
    h.add_argument("--json", action="store_true", help="print JSON")
    h.add_argument("--surface", default=None, help="only this surface (exact name, any case)")
    h.add_argument("--since", default=None, help="only jobs from this UTC date or time on (YYYY-MM-DD[THH:MM])")
    h.add_argument("--job", type=int, default=None, help="one job in full, with its events")
    v = sub.add_parser("verify", help="check that a report folder is exactly what was recorded (SHA-256)")
    add_db_arg(v)
    v.add_argument("report_dir", type=Path)


def _since(text: str | None) -> str | None:
    if text is None:
        return None
    try:
        t = dt.datetime.fromisoformat(text)
    except ValueError:
        raise InputError(f"--since {text!r} is not a date (YYYY-MM-DD) or date and time (YYYY-MM-DDTHH:MM)") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.timezone.utc)
    return t.astimezone(dt.timezone.utc).isoformat(timespec="microseconds")


def run_history(args: argparse.Namespace) -> int:
    """Print the history (newest first)."""
    history = JobHistory(args.db)
    try:
        if args.job is not None:
            print(json.dumps(history.job(args.job), indent=2, default=str))
            return 0
        rows = history.jobs(surface=args.surface, since_utc=_since(args.since))
    finally:
        history.close()
    if args.json:
        print(json.dumps(rows, default=str))
        return 0
    head = f"{'job':>4}  {'created (UTC)':<19}  {'surface':<24} {'verdict':<7} {'min J/m²':>8}"
    print(f"{head}  {'decision':<22} operator")
    for r in rows:
        fig = r.get("figures") or {}
        print(f"{r['id']:>4}  {r['created_utc'][:19]:<19}  {r['surface'][:24]:<24} {(r['verdict'] or '—').upper():<7}"
              f" {fig.get('min_dose_j_per_m2') or 0:>8.1f}  {r['decision'] or 'not approved':<22}"
              f" {r['operator'] or '—'}")  # fmt: skip
    print(f"{len(rows)} job(s)")
    return 0


def run_verify(args: argparse.Namespace) -> int:
    """Recompute a report folder's hashes: 0 when it is exactly what was recorded, 1 naming what differs."""
    folder = Path(args.report_dir)
    if not (folder / "report.json").is_file():
        raise InputError(f"{folder} is not a report folder (no report.json)")
    history = JobHistory(args.db)
    try:
        job = history.job_for_report(folder)
    finally:
        history.close()
    if job is not None and job.get("files_sha256"):
        expected, source = job["files_sha256"], f"job {job['id']} of the history"
    else:
        expected, source = read_manifest(folder), f"the folder's own {folder / 'SHA256SUMS'} (not in the history)"
        if expected is None:
            raise InputError(f"{folder}: no record in the history and no SHA256SUMS to check against")
    check = check_folder(folder, expected)
    if check.ok:
        print(f"OK: {folder} is exactly as recorded in {source} ({len(expected)} files)")
        return 0
    for name in check.changed:
        print(f"CHANGED: {folder / name} differs from {source}")
    for name in check.missing:
        print(f"MISSING: {folder / name} (recorded in {source})")
    for name in check.extra:
        print(f"EXTRA: {folder / name} is not in {source}")
    return 1


def add_serve_args(s: argparse.ArgumentParser) -> None:
    """The web app's options for the history, the report folders and the arming countdown."""
    s.add_argument("--reports", type=Path, default=None, help="parent of report folders (default: the data directory)")
    add_db_arg(s)
    s.add_argument("--arming-delay", type=_seconds, default=None,
                   help="countdown before the lamp comes on [s] (default 10, or $UVBOT_ARMING_DELAY)")  # fmt: skip


def write_and_record(
    args: argparse.Namespace, plan: Any, result: Any, execution: Any, report: dict[str, Any]
) -> tuple[dict[str, Any], Path, str | None]:
    """Write a CLI run's report folder (certificate included) and record an executed run in the history.

    Returns:
        (the report as written, its folder, a line saying where it was recorded or None if not executed).
    """
    from app.io.report import write_report

    history, out = JobHistory(args.db), report_dir_for(args)
    try:
        report = write_report(out, plan, result, annotate(report, args, execution, history), images=True)
        if execution is None:
            return report, out, None
        job_id = record(history, report, out)
        return (
            report,
            out,
            f"history        job {job_id} in {history.safe_url} (not approved: sign it off in the web app)",
        )
    finally:
        history.close()
