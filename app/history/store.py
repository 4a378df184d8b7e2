"""The job history: every disinfection job, its events, the decision and the report's hashes, in one database."""

from __future__ import annotations

import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import exc as sa_exc

from app.exceptions import InputError
from app.history.paths import database_url
from app.history.schema import SCHEMA_VERSION, events, jobs, lamps, migrate, now_utc
from app.job.events import JobEvent

JOB_FIELDS = tuple(c.name for c in jobs.columns if c.name != "id")


class JobHistory:
    """A history database (SQLite file or PostgreSQL), migrated to the current schema when opened."""

    def __init__(self, url: str | None = None) -> None:
        """Open (creating or migrating) the history at ``url`` (default: ``database_url()``)."""
        self.url = database_url(url)
        try:
            self.engine = sa.create_engine(self.url, future=True, pool_pre_ping=True)
            self.version = migrate(self.engine)
        except sa_exc.ArgumentError as exc:
            raise InputError(f"history database URL {url!r} is not usable: {exc}") from None
        except sa_exc.OperationalError as exc:
            raise InputError(f"cannot open the history database {self.safe_url}: {exc.orig}") from None
        if self.version != SCHEMA_VERSION:
            raise InputError(f"history schema version {self.version}; this uvbot reads {SCHEMA_VERSION}")
        self._lock = threading.Lock()

    @property
    def safe_url(self) -> str:
        """The URL without its password."""
        return sa.make_url(self.url).render_as_string(hide_password=True)

    def close(self) -> None:
        """Release the connections."""
        self.engine.dispose()

    # ---- writing ------------------------------------------------------------------------------
    def add_job(self, fields: dict[str, Any], job_events: Sequence[JobEvent] = ()) -> int:
        """Insert a job (``fields``: columns of ``jobs``) with its events; adds its lamp-on time to its lamp."""
        unknown = set(fields) - set(JOB_FIELDS)
        if unknown:
            raise InputError(f"unknown job field(s) {sorted(unknown)}; known: {list(JOB_FIELDS)}")
        row = {"created_utc": now_utc(), **fields}
        with self._lock, self.engine.begin() as conn:
            lamp_s = self._lamp_seconds(conn, row["lamp"])
            row.setdefault("lamp_hours_at_start", lamp_s / 3600.0)
            job_id = int(conn.execute(jobs.insert().values(**row)).inserted_primary_key[0])  # type: ignore[index]
            self._insert_events(conn, job_id, list(job_events), first_seq=0)
            on_s = float(row.get("lamp_on_s") or 0.0)
            if on_s > 0:
                self._add_lamp_seconds(conn, row["lamp"], lamp_s, on_s)
        return job_id

    def add_events(self, job_id: int, job_events: Sequence[JobEvent]) -> None:
        """Append events to a job."""
        with self._lock, self.engine.begin() as conn:
            seq = conn.execute(sa.select(sa.func.count()).where(events.c.job_id == job_id)).scalar() or 0
            self._insert_events(conn, job_id, job_events, first_seq=int(seq))

    def update_job(self, job_id: int, **fields: Any) -> None:
        """Set columns of a recorded job (the decision, the report folder and its hashes)."""
        unknown = set(fields) - set(JOB_FIELDS)
        if unknown:
            raise InputError(f"unknown job field(s) {sorted(unknown)}; known: {list(JOB_FIELDS)}")
        with self._lock, self.engine.begin() as conn:
            n = conn.execute(jobs.update().where(jobs.c.id == job_id).values(**fields)).rowcount
        if n != 1:
            raise InputError(f"job {job_id} is not in the history {self.safe_url}")

    def set_lamp_hours(self, lamp: str, hours: float) -> None:
        """Set a lamp's counter (a new lamp: 0; a used one: the hours it already has)."""
        if not hours >= 0:
            raise InputError(f"lamp hours must be ≥ 0; got {hours}")
        with self._lock, self.engine.begin() as conn:
            conn.execute(lamps.delete().where(lamps.c.name == lamp))
            conn.execute(lamps.insert().values(name=lamp, lamp_on_s=hours * 3600.0, updated_utc=now_utc()))

    def _insert_events(
        self, conn: sa.Connection, job_id: int, job_events: Sequence[JobEvent], *, first_seq: int
    ) -> None:
        if job_events:
            conn.execute(
                events.insert(),
                [{"job_id": job_id, "seq": first_seq + i, **e.to_dict()} for i, e in enumerate(job_events)],
            )

    def _lamp_seconds(self, conn: sa.Connection, lamp: str) -> float:
        got = conn.execute(sa.select(lamps.c.lamp_on_s).where(lamps.c.name == lamp)).scalar()
        return float(got or 0.0)

    def _add_lamp_seconds(self, conn: sa.Connection, lamp: str, have_s: float, add_s: float) -> None:
        if conn.execute(sa.select(lamps.c.name).where(lamps.c.name == lamp)).first() is None:
            conn.execute(lamps.insert().values(name=lamp, lamp_on_s=add_s, updated_utc=now_utc()))
        else:  # an increment in SQL, so two stations adding at once both count
            conn.execute(
                lamps.update()
                .where(lamps.c.name == lamp)
                .values(lamp_on_s=lamps.c.lamp_on_s + add_s, updated_utc=now_utc())
            )

    # ---- reading ------------------------------------------------------------------------------
    def jobs(self, *, surface: str | None = None, since_utc: str | None = None, limit: int | None = None) -> list[dict]:
        """Recorded jobs, newest first (``surface``: exact name, case-insensitive; ``since_utc``: ISO date/time)."""
        q = sa.select(jobs).order_by(jobs.c.id.desc())
        if surface is not None:
            q = q.where(sa.func.lower(jobs.c.surface) == surface.lower())
        if since_utc is not None:
            q = q.where(jobs.c.created_utc >= since_utc)
        if limit is not None:
            q = q.limit(limit)
        with self.engine.connect() as conn:
            return [dict(r._mapping) for r in conn.execute(q)]

    def job(self, job_id: int) -> dict[str, Any]:
        """One job with its events (``events``: list of dicts in order)."""
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(jobs).where(jobs.c.id == job_id)).first()
            if row is None:
                raise InputError(f"job {job_id} is not in the history {self.safe_url}")
            evs = conn.execute(sa.select(events).where(events.c.job_id == job_id).order_by(events.c.seq)).all()
        out = dict(row._mapping)
        out["events"] = [{k: v for k, v in e._mapping.items() if k not in ("id", "job_id")} for e in evs]
        return out

    def job_for_report(self, report_dir: Path) -> dict[str, Any] | None:
        """The job whose report folder this is (matched on the resolved path, then on the folder's name)."""
        path = str(Path(report_dir).resolve())
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(jobs.c.id).where(jobs.c.report_dir == path).order_by(jobs.c.id.desc())).first()
            if row is None:
                name = Path(report_dir).resolve().name
                row = conn.execute(
                    sa.select(jobs.c.id).where(jobs.c.report_dir.like(f"%{name}")).order_by(jobs.c.id.desc())
                ).first()
        return None if row is None else self.job(int(row[0]))

    def lamp_hours(self, lamp: str) -> float:
        """The lamp's lamp-on hours counter [h]."""
        with self.engine.connect() as conn:
            return self._lamp_seconds(conn, lamp) / 3600.0
