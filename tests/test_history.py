"""The job history on SQLite and on a real PostgreSQL: the same tests, the same code (SQLAlchemy Core)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import sqlalchemy as sa

from app.exceptions import InputError
from app.history import SCHEMA_VERSION, JobEvent, JobHistory, data_dir, database_url, reports_dir, sign_off
from app.history.schema import migrate
from tests.pg_cluster import pg_bin_dir, throwaway_cluster


@pytest.fixture(scope="session")
def postgres_url() -> Iterator[str]:
    """A throwaway PostgreSQL cluster on a free local port (skipped where PostgreSQL is not installed)."""
    bin_dir = pg_bin_dir()
    if bin_dir is None:
        if os.environ.get("CI"):
            pytest.fail("CI must have PostgreSQL (.ci/run installs Debian's postgresql)")
        pytest.skip(
            "PostgreSQL is not installed (apt-get install postgresql): the PostgreSQL history tests are skipped"
        )
    with throwaway_cluster(bin_dir) as url:
        yield url


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """An empty history database: a SQLite file, or a fresh database in the throwaway PostgreSQL cluster."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'history.sqlite3'}"
        return
    base = request.getfixturevalue("postgres_url")
    name = f"uvbot_{abs(hash(request.node.nodeid)) % 10**9}"
    admin = sa.create_engine(database_url(base), isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f"DROP DATABASE IF EXISTS {name}"))
        conn.execute(sa.text(f"CREATE DATABASE {name}"))
    yield base.rsplit("/", 1)[0] + f"/{name}"
    with admin.connect() as conn:
        conn.execute(sa.text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
    admin.dispose()


def _fields(surface: str = "ward 3, bed table 2", **kw) -> dict:
    return {
        "surface": surface, "robot": "sim", "pathogen": "Ebola Sudan (seed paper)", "k_m2_per_j": 0.0867,
        "reduction_percent": 99.9, "required_dose_j_per_m2": 79.67, "lamp": "seed-flashlight", "height_m": 0.3,
        "plan": {"speed_m_per_s": 0.2}, "verdict": "pass", "figures": {"min_dose_j_per_m2": 84.2},
        "lamp_on_s": 60.0, **kw,
    }  # fmt: skip


def test_jobs_events_and_decision_round_trip(db_url: str) -> None:
    """A job with its events and decision reads back field for field, newest first; filters by surface and date."""
    h = JobHistory(db_url)
    assert h.version == SCHEMA_VERSION
    events = [
        JobEvent(kind="start", detail="job started", robot_time_s=0.0),
        JobEvent(
            kind="interruption", detail="person in the area", robot_time_s=12.5, data={"lamp_off_latency_s": 0.01}
        ),
        JobEvent(kind="resume", detail="resumed", robot_time_s=12.6),
    ]
    a = h.add_job(_fields(), events)
    b = h.add_job(_fields("ward 4, sink", verdict="fail"))
    h.update_job(a, operator="A. Supervisor", decision="approved", report_dir="/data/r1", files_sha256={"x": "ab"})
    job = h.job(a)
    assert job["surface"] == "ward 3, bed table 2"
    assert job["required_dose_j_per_m2"] == pytest.approx(79.67)
    assert job["figures"] == {"min_dose_j_per_m2": 84.2}
    assert job["decision"] == "approved"
    assert job["operator"] == "A. Supervisor"
    assert job["files_sha256"] == {"x": "ab"}
    assert [e["kind"] for e in job["events"]] == ["start", "interruption", "resume"]
    assert job["events"][1]["data"] == {"lamp_off_latency_s": 0.01}
    assert job["events"][1]["robot_time_s"] == pytest.approx(12.5)
    assert [r["id"] for r in h.jobs()] == [b, a]
    assert [r["id"] for r in h.jobs(surface="WARD 4, SINK")] == [b]
    assert h.jobs(since_utc="2999-01-01") == []
    assert len(h.jobs(since_utc="2000-01-01")) == 2
    with pytest.raises(InputError, match="job 999"):
        h.job(999)
    with pytest.raises(InputError, match="unknown job field"):
        h.add_job(_fields(colour="red"))
    h.close()


def test_lamp_hours_add_up_per_lamp(db_url: str) -> None:
    """Each job adds its lamp-on time to its lamp's counter; a job records the hours its lamp had before it."""
    h = JobHistory(db_url)
    h.add_job(_fields(lamp_on_s=1800.0))
    second = h.add_job(_fields(lamp_on_s=900.0))
    h.add_job(_fields(lamp="other lamp", lamp_on_s=3600.0))
    assert h.lamp_hours("seed-flashlight") == pytest.approx(0.75, rel=1e-12)
    assert h.lamp_hours("other lamp") == pytest.approx(1.0, rel=1e-12)
    assert h.job(second)["lamp_hours_at_start"] == pytest.approx(0.5, rel=1e-12)
    h.set_lamp_hours("seed-flashlight", 0.0)  # a new lamp fitted
    assert h.lamp_hours("seed-flashlight") == 0.0
    h.close()


def test_history_survives_a_restart(db_url: str) -> None:
    """Jobs written by one process's history are there when the app opens it again (a new engine)."""
    first = JobHistory(db_url)
    job_id = first.add_job(_fields(), [JobEvent(kind="start", detail="job started")])
    first.close()
    again = JobHistory(db_url)
    assert [r["id"] for r in again.jobs()] == [job_id]
    assert again.job(job_id)["events"][0]["detail"] == "job started"
    assert again.lamp_hours("seed-flashlight") == pytest.approx(60.0 / 3600.0)
    again.close()


def test_a_version_1_history_is_migrated_and_keeps_its_jobs(db_url: str) -> None:
    """A database at schema version 1 (no lamp-hours yet) is brought to the current version; its jobs stay."""
    engine = sa.create_engine(database_url(db_url))
    assert migrate(engine, to_version=1) == 1
    with engine.begin() as conn:
        conn.execute(sa.text(
            "INSERT INTO jobs (created_utc, surface, robot, k_m2_per_j, reduction_percent, required_dose_j_per_m2,"
            " lamp, plan) VALUES ('2026-01-01T00:00:00.000000+00:00', 'old table', 'sim', 0.1, 90, 23.0, 'L', '{}')"
        ))  # fmt: skip
    engine.dispose()
    h = JobHistory(db_url)
    assert h.version == SCHEMA_VERSION == 2
    (old,) = h.jobs()
    assert old["surface"] == "old table"
    assert old["lamp_on_s"] is None
    h.add_job(_fields(lamp="L", lamp_on_s=36.0))
    assert h.lamp_hours("L") == pytest.approx(0.01)
    h.close()


def test_default_locations_are_the_data_dir_never_tmp(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Without overrides the history and the reports live in the platform's user data dir, not in /tmp."""
    monkeypatch.delenv("UVBOT_DATA_DIR", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "home" / ".local" / "share"))
    import platformdirs

    expected = Path(platformdirs.user_data_dir("uvbot", appauthor=False))
    assert data_dir() == expected
    assert reports_dir() == expected / "reports"
    monkeypatch.delenv("XDG_DATA_HOME")
    monkeypatch.setenv("HOME", "/home/nurse")
    assert str(reports_dir()).startswith("/home/nurse/.local/share/uvbot")
    assert not str(reports_dir()).startswith("/tmp")
    monkeypatch.setenv("UVBOT_DATA_DIR", str(tmp_path / "elsewhere"))
    assert database_url() == f"sqlite:///{tmp_path / 'elsewhere' / 'history.sqlite3'}"
    assert database_url("postgresql://u@h/db") == "postgresql+psycopg://u@h/db"


def test_sign_off_rules() -> None:
    """Approving needs an operator; approving a FAIL needs a written reason; the decision says 'despite FAIL'."""
    at = "2026-01-01T00:00:00+00:00"
    with pytest.raises(InputError, match="operator"):
        sign_off("approved", run_verdict="pass", operator="  ", reason=None, at_utc=at)
    with pytest.raises(InputError, match="written reason"):
        sign_off("approved", run_verdict="fail", operator="A. Supervisor", reason="ok", at_utc=at)
    s = sign_off("approved", run_verdict="fail", operator="A. Supervisor", reason="edge of the table re-wiped by hand",
                 at_utc=at)  # fmt: skip
    assert s.decision == "approved despite FAIL"
    assert s.approved
    assert sign_off("rejected", run_verdict="fail", operator="B", reason=None, at_utc=at).decision == "rejected"
    with pytest.raises(InputError, match="unknown"):
        sign_off("maybe", run_verdict="pass", operator="B", reason=None, at_utc=at)


def test_bad_database_url_is_one_clear_error(tmp_path: Path) -> None:
    """A URL SQLAlchemy cannot use, or a server that is not there, is an InputError naming it."""
    with pytest.raises(InputError, match="not usable"):
        JobHistory("nonsense://x")
    with pytest.raises(InputError, match="cannot open"):
        JobHistory("postgresql://nobody@127.0.0.1:1/none")
