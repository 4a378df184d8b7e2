"""The supervisor's decision on a run: who decided, what, and why a FAIL was approved anyway."""

from __future__ import annotations

import dataclasses

from app.exceptions import InputError

APPROVED = "approved"
REJECTED = "rejected"
APPROVED_DESPITE_FAIL = "approved despite FAIL"
MIN_REASON_CHARS = 10
"""A reason shorter than this is not a reason ("ok", "fine")."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class SignOff:
    """A checked decision, as it goes on the certificate and into the history."""

    decision: str
    """APPROVED, REJECTED or APPROVED_DESPITE_FAIL."""
    operator: str
    """The supervisor's name."""
    reason: str = ""
    """Why (required for APPROVED_DESPITE_FAIL)."""
    at_utc: str = ""
    """When (ISO 8601 UTC)."""

    @property
    def approved(self) -> bool:
        """True for an approval, with or without a FAIL."""
        return self.decision != REJECTED


def sign_off(verdict: str, *, run_verdict: str, operator: str | None, reason: str | None, at_utc: str) -> SignOff:
    """Check a decision ("approved"/"rejected") on a run whose verdict is ``run_verdict`` ("pass"/"fail").

    Raises:
        InputError: an unknown decision, no operator name, or a FAIL approved without a written reason.
    """
    if verdict not in (APPROVED, REJECTED):
        raise InputError(f"decision {verdict!r} unknown; use {APPROVED!r} or {REJECTED!r}")
    name = (operator or "").strip()
    if not name:
        raise InputError("a decision needs the operator's name: enter it first")
    why = (reason or "").strip()
    if verdict == APPROVED and run_verdict != "pass":
        if len(why) < MIN_REASON_CHARS:
            raise InputError(
                f"this run FAILED: approving it needs a written reason of at least {MIN_REASON_CHARS} characters"
                f" (got {len(why)}); it goes on the certificate and into the history"
            )
        return SignOff(decision=APPROVED_DESPITE_FAIL, operator=name, reason=why, at_utc=at_utc)
    return SignOff(decision=verdict, operator=name, reason=why, at_utc=at_utc)
