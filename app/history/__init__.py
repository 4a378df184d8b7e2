"""The durable job history (SQLAlchemy: SQLite by default, PostgreSQL on request) and where data lives."""

from __future__ import annotations

from app.history.decision import APPROVED, APPROVED_DESPITE_FAIL, REJECTED, SignOff, sign_off
from app.history.paths import data_dir, database_url, reports_dir
from app.history.record import add_sign_off, job_block, job_fields, record_decision, record_run
from app.history.schema import SCHEMA_VERSION
from app.history.store import JobHistory
from app.job.events import JobEvent

__all__ = [
    "APPROVED",
    "APPROVED_DESPITE_FAIL",
    "REJECTED",
    "SCHEMA_VERSION",
    "JobEvent",
    "JobHistory",
    "SignOff",
    "add_sign_off",
    "data_dir",
    "database_url",
    "job_block",
    "job_fields",
    "record_decision",
    "record_run",
    "reports_dir",
    "sign_off",
]
