"""Where the history and the report folders live: the user's data directory (platformdirs), never /tmp."""

from __future__ import annotations

import os
from pathlib import Path

DATA_DIR_ENV = "UVBOT_DATA_DIR"
"""Overrides the data directory (tests point it at a temporary folder)."""
DB_ENV = "UVBOT_DB"
"""A database URL (``postgresql://user@host/db``, ``sqlite:///file.db``) used when no ``--db`` is given."""
APP_NAME = "uvbot"


def data_dir() -> Path:
    """The app's data directory: ``$UVBOT_DATA_DIR``, else the platform's user data dir (~/.local/share/uvbot)."""
    override = os.environ.get(DATA_DIR_ENV)
    if override:
        return Path(override).expanduser()
    from platformdirs import user_data_path

    return user_data_path(APP_NAME, appauthor=False)


def reports_dir() -> Path:
    """The default parent of report folders: ``<data dir>/reports``."""
    return data_dir() / "reports"


def database_url(url: str | None = None) -> str:
    """The history's database URL: ``url``, else ``$UVBOT_DB``, else SQLite at ``<data dir>/history.sqlite3``.

    ``postgresql://`` without a driver gets psycopg (version 3), the driver this project installs.
    """
    url = url or os.environ.get(DB_ENV) or ""
    if not url:
        path = data_dir() / "history.sqlite3"
        path.parent.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{path}"
    if url.startswith("postgresql://") or url.startswith("postgres://"):
        url = "postgresql+psycopg://" + url.split("://", 1)[1]
    return url
