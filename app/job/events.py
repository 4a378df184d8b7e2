"""What happens during a job, as it goes into the report, the certificate and the history."""

from __future__ import annotations

import dataclasses
import datetime as dt
from typing import Any


def now_utc() -> str:
    """Now, ISO 8601 in UTC with microseconds (one fixed format, so text order is time order)."""
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="microseconds")


@dataclasses.dataclass(frozen=True, kw_only=True)
class JobEvent:
    """One thing that happened during a job (start, stop, fault, interruption and its cause, resume …)."""

    kind: str
    """"arming", "start", "stop", "fault", "interruption", "resume", "lamp_limit", "cancelled", "end", "decision"."""
    detail: str
    """In plain words, for the history and the certificate."""
    at_utc: str = dataclasses.field(default_factory=now_utc)
    """Wall clock, ISO 8601 UTC."""
    robot_time_s: float | None = None
    """Robot time since the job's start when it happened [s] (None outside the run)."""
    data: dict[str, Any] | None = None
    """Figures worth keeping (e.g. the lamp-off latency [s])."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dataclasses.asdict(self)
