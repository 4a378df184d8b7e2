"""The history's tables (SQLAlchemy Core) and its versioned migrations, the same on SQLite and PostgreSQL.

``schema_version`` holds one row per applied migration. Opening a database applies the missing steps in
order, each in its own transaction, so an old history file is brought up to date and keeps its jobs.
"""

from __future__ import annotations

from collections.abc import Callable

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from app.job.events import now_utc

SCHEMA_VERSION = 2
"""The schema this code reads and writes."""

metadata = sa.MetaData()

schema_version = sa.Table(
    "schema_version",
    metadata,
    sa.Column("version", sa.Integer, primary_key=True),
    sa.Column("applied_utc", sa.String(40), nullable=False),
)

jobs = sa.Table(
    "jobs",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("created_utc", sa.String(40), nullable=False, index=True),
    sa.Column("surface", sa.String(200), nullable=False, index=True),
    sa.Column("robot", sa.String(300), nullable=False),
    sa.Column("pathogen", sa.String(300)),
    sa.Column("k_m2_per_j", sa.Float, nullable=False),
    sa.Column("reduction_percent", sa.Float, nullable=False),
    sa.Column("required_dose_j_per_m2", sa.Float, nullable=False),
    sa.Column("lamp", sa.String(300), nullable=False),
    sa.Column("lamp_hours_at_start", sa.Float),
    sa.Column("height_m", sa.Float),
    sa.Column("plan", sa.JSON, nullable=False),
    sa.Column("started_utc", sa.String(40)),
    sa.Column("ended_utc", sa.String(40)),
    sa.Column("duration_s", sa.Float),
    sa.Column("verdict", sa.String(10)),
    sa.Column("figures", sa.JSON),
    sa.Column("operator", sa.String(200)),
    sa.Column("decision", sa.String(40)),
    sa.Column("decision_reason", sa.Text),
    sa.Column("decided_utc", sa.String(40)),
    sa.Column("report_dir", sa.Text),
    sa.Column("files_sha256", sa.JSON),
    # version 2
    sa.Column("lamp_on_s", sa.Float),
)

events = sa.Table(
    "events",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("job_id", sa.Integer, sa.ForeignKey("jobs.id", ondelete="CASCADE"), nullable=False, index=True),
    sa.Column("seq", sa.Integer, nullable=False),
    sa.Column("at_utc", sa.String(40), nullable=False),
    sa.Column("robot_time_s", sa.Float),
    sa.Column("kind", sa.String(40), nullable=False),
    sa.Column("detail", sa.Text, nullable=False),
    sa.Column("data", sa.JSON),
)

lamps = sa.Table(
    "lamps",
    metadata,
    sa.Column("name", sa.String(300), primary_key=True),
    sa.Column("lamp_on_s", sa.Float, nullable=False),
    sa.Column("updated_utc", sa.String(40), nullable=False),
)


def _v1(conn: Connection) -> None:
    """Jobs and their events (without the lamp-on time: that came with version 2)."""
    v1 = sa.MetaData()
    cols = [c._copy() for c in jobs.columns if c.name != "lamp_on_s"]
    sa.Table("jobs", v1, *cols)
    sa.Table("events", v1, *[c._copy() for c in events.columns])
    v1.create_all(conn)


def _v2(conn: Connection) -> None:
    """The lamp-hours counter: each job's lamp-on time and one running total per lamp."""
    conn.execute(sa.text("ALTER TABLE jobs ADD COLUMN lamp_on_s FLOAT"))
    lamps.create(conn)


MIGRATIONS: dict[int, Callable[[Connection], None]] = {1: _v1, 2: _v2}
"""Version → the step that brings the previous version to it."""


def current_version(conn: Connection) -> int:
    """The highest applied migration (0 for an empty database)."""
    if not sa.inspect(conn).has_table("schema_version"):
        return 0
    return int(conn.execute(sa.select(sa.func.max(schema_version.c.version))).scalar() or 0)


def migrate(engine: sa.Engine, *, to_version: int = SCHEMA_VERSION) -> int:
    """Apply the missing migrations up to ``to_version``, each in one transaction; returns the version reached."""
    with engine.begin() as conn:
        schema_version.create(conn, checkfirst=True)
    while True:
        with engine.begin() as conn:
            have = current_version(conn)
            if have >= to_version:
                return have
            MIGRATIONS[have + 1](conn)
            conn.execute(schema_version.insert().values(version=have + 1, applied_utc=now_utc()))
