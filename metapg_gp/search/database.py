"""How the SQLite files of a run directory are opened: the run store's (``run.sqlite``) and
the tuning's Optuna study, alike.

Connections are in autocommit mode (``isolation_level`` None; a writer opens its own
transactions). A writer uses the WAL journal with ``synchronous=NORMAL``: a commit survives a
killed process without an fsync, and readers never block the driver. A reader opens the file
read-only and writes nothing beside it: as immutable when there is no write-ahead log (no
writer, nothing unmerged: a committed result, a finished run), else read-only through the
log, and as immutable where the directory cannot be written (WAL needs its ``-shm`` file).
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

TIMEOUT_S = 30.0  # how long a connection waits for another one's lock


def connect(path: str | Path, *, readonly: bool = False) -> sqlite3.Connection:
    """A connection to ``path`` (or ``":memory:"``), journal mode untouched.

    Args:
        path: The database file.
        readonly: Open for reading only.
    """
    path = str(path)
    if path == ":memory:" or not readonly:
        return sqlite3.connect(path, timeout=TIMEOUT_S, isolation_level=None)
    uri = Path(path).resolve().as_uri()
    if not Path(path + "-wal").exists():  # no writer, nothing unmerged: touch nothing at all
        return sqlite3.connect(f"{uri}?immutable=1", uri=True, isolation_level=None)
    db = sqlite3.connect(f"{uri}?mode=ro", uri=True, timeout=TIMEOUT_S, isolation_level=None)
    try:
        db.execute("SELECT name FROM sqlite_master LIMIT 1").fetchall()
        return db
    except sqlite3.OperationalError:  # WAL in a directory we cannot write: no -shm file
        db.close()
        return sqlite3.connect(f"{uri}?immutable=1", uri=True, isolation_level=None)


def use_wal(db: sqlite3.Connection) -> None:
    """Switch a writer's connection to the WAL journal with ``synchronous=NORMAL``."""
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA synchronous=NORMAL")


def connect_sqlite(path: str | Path, *, readonly: bool = False) -> sqlite3.Connection:
    """A connection to a SQLite database of a run directory: read-only (see :func:`connect`),
    or writable in WAL mode (:func:`use_wal`).

    Args:
        path: The database file.
        readonly: Open for reading only.
    """
    db = connect(path, readonly=readonly)
    if not readonly:
        use_wal(db)
    return db


__all__ = ["TIMEOUT_S", "connect", "connect_sqlite", "use_wal"]
