"""The durable job history (SQLAlchemy: SQLite by default, PostgreSQL on request) and where data lives.

The names below load with the module that defines them, on first use: ``uvbot``'s argument parser imports
``app.history.commands`` on every start, and SQLAlchemy (with the job's modules that the store and the
records use) costs more than a second to import; only the commands that open the history need it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.history.decision import APPROVED, APPROVED_DESPITE_FAIL, REJECTED, SignOff, sign_off
    from app.history.paths import data_dir, database_url, reports_dir
    from app.history.record import add_sign_off, job_block, job_fields, record_decision, record_run
    from app.history.schema import SCHEMA_VERSION
    from app.history.store import JobHistory
    from app.job.events import JobEvent

_HOME: dict[str, str] = {
    "APPROVED": "app.history.decision",
    "APPROVED_DESPITE_FAIL": "app.history.decision",
    "REJECTED": "app.history.decision",
    "SignOff": "app.history.decision",
    "sign_off": "app.history.decision",
    "data_dir": "app.history.paths",
    "database_url": "app.history.paths",
    "reports_dir": "app.history.paths",
    "add_sign_off": "app.history.record",
    "job_block": "app.history.record",
    "job_fields": "app.history.record",
    "record_decision": "app.history.record",
    "record_run": "app.history.record",
    "SCHEMA_VERSION": "app.history.schema",
    "JobHistory": "app.history.store",
    "JobEvent": "app.job.events",
}
"""{public name: the module that defines it}."""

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


def __getattr__(name: str) -> Any:
    """A public name, imported from its module on first use (PEP 562)."""
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
