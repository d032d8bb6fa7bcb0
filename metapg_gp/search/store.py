"""The run store: one SQLite database per run directory (docs/design.md "Store and resume";
its tables: :mod:`~metapg_gp.search.schema`, opened as :mod:`~metapg_gp.search.database`
says).

WAL mode, written by the driver only. It holds the run config, every evaluation keyed by
(fingerprint, env, seeds, budget, evaluator) (:mod:`~metapg_gp.search.keys`) with its graph
JSON, status, scores, per-seed raw scores, wall time and error text (committed as each
evaluation finishes, so a crash loses no finished work), and one checkpoint per finished
generation: the population, the offspring, the Pareto front, the logbook row and the state of
the driver's ``random.Random``.

Every read and write is guarded: a corrupt page, a record with missing fields or a config of
the wrong type surfaces as one :class:`StoreError` line naming the run directory, whenever it
is met, not only when the store is opened. A run directory that cannot be written is opened
read-only for reports (``RunStore.open(..., readonly=True)``) and refused, with that reason,
by commands that write.

A writer refuses to go on when its database file was replaced or deleted under it (``git
stash``, ``checkout`` or ``reset`` of a tracked store does that: git writes a new file, and
SQLite would keep writing to the unlinked one that nobody else sees): before the first write
after that, everything the writer can read is saved beside the file as
``run.rescued-<time>.sqlite`` and the write fails with one :class:`StoreError` line saying so.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from metapg_gp.errors import MetaPGError
from metapg_gp.scoring.records import EvalResult, RecordError
from metapg_gp.search.database import connect, use_wal
from metapg_gp.search.keys import graph_hash
from metapg_gp.search.schema import FORMAT, PACKED, PLAIN_FORMAT, SCHEMA, TABLES, pack, unpack

FILENAME = "run.sqlite"
_WRITES = ("INSERT", "UPDATE", "DELETE", "BEGIN", "VACUUM")  # statements _q guards
CHECKPOINTS = "checkpoints"  # training checkpoints beside the store (scratch, git-ignored)


class StoreError(MetaPGError, ValueError):
    """A missing, corrupt, read-only or foreign run store (printed as one line by the CLI)."""


def rng_state_to_json(state: tuple[Any, ...]) -> str:
    """``random.Random.getstate()`` as JSON."""
    version, internal, gauss = state
    return json.dumps([version, list(internal), gauss])


def rng_state_from_json(text: str) -> tuple[Any, ...]:
    """Inverse of :func:`rng_state_to_json`, for ``random.Random.setstate``.

    Raises:
        StoreError: when the text is not a saved RNG state.
    """
    try:
        version, internal, gauss = json.loads(text)
        return (int(version), tuple(int(x) for x in internal), gauss)
    except (ValueError, TypeError) as exc:
        raise StoreError(f"malformed RNG state in the run store ({exc})") from None


@dataclass(frozen=True, kw_only=True)
class StoredEval:
    """One row of the evaluations table.

    Args:
        key: Cache key (:func:`eval_key`, or ``invalid:<graph hash>``).
        record: The evaluation record.
        graph_json: The first graph evaluated under this key.
        phase: ``train``, ``validate``, ``test`` or another phase name (``reproduce``).
        generation: Generation whose batch first produced it (0 for phases).
        source: ``evaluated``, ``invalid`` (no training) or ``imported`` (from another store).
        created: Unix time of the commit.
    """

    key: str
    record: EvalResult
    graph_json: str
    phase: str
    generation: int
    source: str
    created: float


@dataclass(frozen=True, kw_only=True)
class Member:
    """One individual of a checkpoint: its graph JSON and evaluation key."""

    graph_json: str
    key: str


def _foreign_format(where: str, fmt: Any) -> str:
    """The one line for a store of another format (a newer one, or not ours)."""
    text = str(fmt)
    if text.startswith("metapg-run/") and text[len("metapg-run/"):].isdigit() \
            and int(text[len("metapg-run/"):]) > int(FORMAT.rsplit("/", 1)[1]):
        return (f"{where} was written by a newer metapg-gp (store format {text}; this version "
                f"reads {PLAIN_FORMAT} and {FORMAT}): upgrade metapg-gp to open it; nothing "
                "was changed")
    return f"{where}: unsupported run store format {text!r}; nothing was changed"


def _lock_writer(path: str) -> Any:
    """An exclusive lock on ``path + ".lock"`` held while this process writes the store (two
    writers would interleave generations); released when the store closes or the process
    dies. None for an in-memory store.

    Raises:
        StoreError: another process holds it (one line).
    """
    if path == ":memory:" or path.startswith("file:"):
        return None
    import fcntl

    lock = open(path + ".lock", "a+")  # noqa: SIM115 - held until close()
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock.close()
        raise StoreError(f"{Path(path).parent} is being written by another metapg process; "
                         "wait for it to end (or stop it) before writing this run") from None
    return lock


def _dumps(x: Any) -> str:
    return json.dumps(x, allow_nan=True, sort_keys=True)


class RunStore:
    """SQLite run store of one run directory.

    Args:
        path: The database file, or ``":memory:"``.
        create: Create the tables when missing (False: the file must already be a store).
        readonly: Open for reading only (reports on a directory that cannot be written).
    """

    def __init__(self, path: str | Path, *, create: bool = True, readonly: bool = False) -> None:
        self.path = str(path)
        self.readonly = readonly
        where = self.path
        self._rescued: Path | None = None
        self._file: tuple[int, int] | None = None  # the file written (set once it exists)
        try:
            self.db = connect(self.path, readonly=readonly)
        except sqlite3.Error as exc:
            raise StoreError(f"{where} is not a MetaPG run store ({exc})") from None
        self._lock: Any = None
        try:
            names = {r[0] for r in self.db.execute(
                "SELECT name FROM sqlite_master WHERE type='table'").fetchall()}
            if not create and "meta" not in names:
                raise StoreError(f"{where} is not a MetaPG run store (no meta table)")
            row = (self.db.execute("SELECT value FROM meta WHERE key='format'").fetchone()
                   if "meta" in names else None)
            fmt = FORMAT if row is None else _loads(row[0], where)
            if fmt not in (FORMAT, PLAIN_FORMAT):  # checked before anything is written
                raise StoreError(_foreign_format(where, fmt))
            if not readonly:
                self._lock = _lock_writer(self.path)
                use_wal(self.db)
                if not set(TABLES) <= names:
                    self.db.executescript(SCHEMA)
            elif not set(TABLES) <= names:
                raise StoreError(f"{where} is not a complete MetaPG run store (tables "
                                 f"{sorted(set(TABLES) - names)} missing)")
            if row is None and not readonly:
                self.db.execute("INSERT INTO meta VALUES ('format', ?)", (json.dumps(FORMAT),))
            # Whether this store writes packed columns (metapg_gp.search.schema).
            self.packed = fmt == FORMAT
            self.db.create_function("metapg_repack", 1, self._repack, deterministic=True)
            if not readonly and self.path != ":memory:":
                self._file = _file_id(self.path)
        except StoreError:
            self.close()
            raise
        except sqlite3.Error as exc:
            self.close()
            raise StoreError(f"{where} is not a MetaPG run store ({exc})") from None

    # ------------------------------------------------------------------ guarded access
    def _unpack(self, value: str | bytes | None, where: str) -> str | None:
        try:
            return unpack(value)
        except ValueError as exc:
            raise StoreError(f"{self.path} is corrupt ({where}: {exc})") from None

    def _repack(self, value: str | bytes | None) -> str | bytes | None:
        """A packed column's value as this store writes it (SQL ``metapg_repack``)."""
        return pack(unpack(value), self.packed)

    def _guard_file(self) -> None:
        """Refuse to write when the database file is no longer the one this store opened
        (replaced or deleted: see the module docstring); first save what this connection
        reads (the old file with its write-ahead log) beside it."""
        if _file_id(self.path) == self._file:
            return
        if self._rescued is None:
            path = Path(self.path)
            rescue = path.with_name(f"{path.stem}.rescued-{time.strftime('%Y%m%dT%H%M%S')}"
                                    f"{path.suffix}")
            target = sqlite3.connect(rescue)
            try:
                self.db.backup(target)
            finally:
                target.close()
            self._rescued = rescue
        raise StoreError(f"{self.path} was replaced or deleted while this run wrote it (git "
                         "stash, checkout or reset of a tracked store?); nothing more is "
                         f"written, and everything the run stored is in {self._rescued}: "
                         f"move it to {self.path} and resume")

    def _q(self, sql: str, args: Sequence[Any] = ()) -> sqlite3.Cursor:
        """Run one statement; any database error becomes one :class:`StoreError` line."""
        if (self._file is not None and not self.db.in_transaction
                and sql.lstrip().upper().startswith(_WRITES)):
            self._guard_file()
        try:
            return self.db.execute(sql, tuple(args))
        except sqlite3.OperationalError as exc:
            if self.readonly or "readonly" in str(exc):
                raise StoreError(f"{self.path}: cannot write the run store ({exc}); is the "
                                 "run directory read-only?") from None
            if "disk is full" in str(exc) or "disk I/O error" in str(exc):
                raise StoreError(f"{self.path}: the disk is full ({exc}); the store keeps every "
                                 "evaluation and checkpoint written before this one (a "
                                 "checkpoint is one transaction): free some space, then "
                                 f"metapg resume {self.run_dir}") from None
            raise StoreError(f"{self.path}: run store error ({exc})") from None
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path} is corrupt ({exc}); restore it from a copy or "
                             "start a new run directory") from None

    def _all(self, sql: str, args: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        try:
            return self._q(sql, args).fetchall()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path} is corrupt ({exc})") from None

    def _one(self, sql: str, args: Sequence[Any] = ()) -> tuple[Any, ...] | None:
        try:
            return self._q(sql, args).fetchone()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path} is corrupt ({exc})") from None

    def checkpoint_path(self, key: str) -> str | None:
        """The scratch file where the evaluation of ``key`` checkpoints its training
        (``checkpoints/`` beside the database; :mod:`metapg_gp.train.checkpoint`), so a killed
        run resumes a long training where it stopped; None for a store in memory or opened
        read-only."""
        if self.readonly or self.path == ":memory:" or self.path.startswith("file:"):
            return None
        name = hashlib.sha256(key.encode()).hexdigest()[:32]
        return str(Path(self.path).parent / CHECKPOINTS / f"{name}.pt")

    # ------------------------------------------------------------------ opening
    @classmethod
    def create(cls, run_dir: str | Path, config: dict[str, Any]) -> RunStore:
        """A new store in ``run_dir`` (created if needed) holding ``config``.

        Args:
            run_dir: The run directory.
            config: The run config (JSON-able).

        Raises:
            StoreError: when ``run_dir`` already holds a run or cannot be created.
        """
        run_dir = Path(run_dir)
        if (run_dir / FILENAME).exists():
            raise StoreError(f"run directory {run_dir} already holds a run; continue it with "
                             f"'metapg resume {run_dir}' or pick another --run-dir")
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"cannot create run directory {run_dir}: {exc.strerror}") from None
        if not os.access(run_dir, os.W_OK):
            raise StoreError(f"run directory {run_dir} is not writable")
        store = cls(run_dir / FILENAME)
        store.set_meta("config", config)
        return store

    @classmethod
    def open(cls, run_dir: str | Path, *, readonly: bool = False) -> RunStore:
        """The store of an existing run directory.

        Args:
            run_dir: The run directory.
            readonly: Open for reading only; a directory that cannot be written is opened
                read-only in any case when this is True, and refused otherwise.

        Raises:
            StoreError: one line when the directory or its database is missing, corrupt, or
                read-only while ``readonly`` is False.
        """
        run_dir = Path(run_dir)
        path = run_dir / FILENAME
        if not run_dir.is_dir():
            raise StoreError(f"run directory {run_dir} does not exist")
        if not path.is_file():
            raise StoreError(f"{run_dir} is not a run directory (no {FILENAME})")
        writable = os.access(run_dir, os.W_OK) and os.access(path, os.W_OK)
        if not writable and not readonly:
            raise StoreError(f"run directory {run_dir} is read-only; this command writes to "
                             "it (copy the directory somewhere writable)")
        store = cls(path, create=False, readonly=readonly or not writable)
        try:
            config = store.get_meta("config")
        except StoreError:
            store.close()
            raise
        if not isinstance(config, dict):
            store.close()
            raise StoreError(f"{path} is not a MetaPG run store (no config)")
        return store

    @property
    def run_dir(self) -> Path:
        return Path(self.path).parent

    def close(self) -> None:
        self.db.close()
        if self._lock is not None:
            self._lock.close()  # releases the writer's lock
            self._lock = None

    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ meta
    def get_meta(self, key: str, default: Any = None) -> Any:
        row = self._one("SELECT value FROM meta WHERE key=?", (key,))
        return default if row is None else _loads(row[0], f"{self.path}: meta {key!r}")

    def set_meta(self, key: str, value: Any) -> None:
        self._q("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, _dumps(value)))

    @property
    def config(self) -> dict[str, Any]:
        cfg = self.get_meta("config", {})
        if not isinstance(cfg, dict):
            raise StoreError(f"{self.path}: the stored config is not a table of settings")
        return cfg

    # ------------------------------------------------------------------ evaluations
    def _put_graph(self, graph_json: str) -> str:
        h = graph_hash(graph_json)
        self._q("INSERT OR IGNORE INTO graphs VALUES (?, ?)", (h, pack(graph_json, self.packed)))
        return h

    def graph_json(self, h: str) -> str:
        row = self._one("SELECT json FROM graphs WHERE hash=?", (h,))
        text = None if row is None else self._unpack(row[0], f"graph {h[:12]}")
        if text is None:
            raise StoreError(f"{self.path}: graph {h[:12]} missing")
        return text

    def put_evaluation(self, key: str, record: EvalResult, *, graph_json: str, env: str,
                       seeds: Sequence[int], budget: str, evaluator: str, phase: str,
                       generation: int, source: str) -> None:
        """Commit one evaluation now (its own transaction); an existing key is kept.

        Args:
            key: Cache key.
            record: The record.
            graph_json: The graph evaluated.
            env: Env name.
            seeds: Seed set.
            budget: Budget name.
            evaluator: Evaluator signature.
            phase: ``train``, ``validate``, ``test`` or another phase name.
            generation: Generation of the batch that produced it.
            source: ``evaluated``, ``invalid`` or ``imported``.
        """
        h = self._put_graph(graph_json)
        self._q(
            "INSERT OR IGNORE INTO evaluations VALUES "
            "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (key, record.fingerprint, env, _dumps(list(seeds)), budget, evaluator, phase,
             generation, source, h, record.status.value, _dumps(record.scores),
             _dumps(record.per_seed), record.wall_time, record.error,
             pack(_dumps(record.to_dict()), self.packed), time.time()))

    def _row(self, row: tuple[Any, ...]) -> StoredEval:
        key, graph, rec, phase, gen, source, created = row
        try:
            where = f"evaluation {key[:24]}"
            record = EvalResult.from_dict(_loads(self._unpack(rec, where),
                                                 f"{self.path}: {where}"))
        except RecordError as exc:
            raise StoreError(f"{self.path}: evaluation {key[:24]}: {exc}") from None
        return StoredEval(key=key, record=record, graph_json=self.graph_json(graph),
                          phase=phase, generation=int(gen), source=source,
                          created=float(created))

    _COLS = "key, graph, record, phase, generation, source, created"

    def get_evaluation(self, key: str) -> StoredEval | None:
        row = self._one(f"SELECT {self._COLS} FROM evaluations WHERE key=?", (key,))
        return None if row is None else self._row(row)

    def evaluations(self, phase: str | None = None) -> Iterator[StoredEval]:
        """Every stored evaluation (of one phase), in commit order."""
        q = f"SELECT {self._COLS} FROM evaluations"
        args: tuple[Any, ...] = ()
        if phase is not None:
            q, args = q + " WHERE phase=?", (phase,)
        for row in self._all(q + " ORDER BY rowid", args):
            yield self._row(row)

    def count_evaluations(self, phase: str | None = None) -> int:
        if phase is None:
            row = self._one("SELECT COUNT(*) FROM evaluations")
        else:
            row = self._one("SELECT COUNT(*) FROM evaluations WHERE phase=?", (phase,))
        return int(row[0]) if row else 0

    def import_evaluations(self, other: RunStore) -> int:
        """Copy every evaluation of ``other`` not yet here (merges); returns how many."""
        self._q("ATTACH DATABASE ? AS other", (other.path,))
        try:
            with self.transaction():
                self._q("INSERT OR IGNORE INTO graphs SELECT hash, metapg_repack(json) "
                        "FROM other.graphs")
                cur = self._q(
                    "INSERT OR IGNORE INTO evaluations SELECT key, fingerprint, env, seeds, "
                    "budget, evaluator, phase, generation, 'imported', graph, status, scores, "
                    "per_seed, wall_time, error, metapg_repack(record), created "
                    "FROM other.evaluations ORDER BY rowid")
                n = cur.rowcount
        finally:
            self._q("DETACH DATABASE other")
        return n

    # ------------------------------------------------------------------ checkpoints
    def save_generation(self, generation: int, roles: dict[str, Sequence[Member]],
                        rng_state: str | None, log_record: dict[str, Any]) -> None:
        """Atomically write one finished generation (or one async checkpoint).

        Args:
            generation: Generation (checkpoint) index.
            roles: Members by role (``population``, ``offspring``, ``front``, ...).
            rng_state: :func:`rng_state_to_json` after the generation (None for merges).
            log_record: The generation's logbook row.
        """
        with self.transaction():
            self._q("DELETE FROM individuals WHERE generation=?", (generation,))
            for role, members in roles.items():
                for pos, m in enumerate(members):
                    self._q("INSERT INTO individuals VALUES (?, ?, ?, ?, ?)",
                            (generation, role, pos, self._put_graph(m.graph_json), m.key))
            self._q("INSERT OR REPLACE INTO generations VALUES (?, ?, ?, ?)",
                    (generation, pack(rng_state, self.packed), json.dumps(log_record),
                     time.time()))

    def transaction(self) -> _Transaction:
        return _Transaction(self)

    def last_generation(self) -> int | None:
        row = self._one("SELECT MAX(generation) FROM generations")
        return None if row is None or row[0] is None else int(row[0])

    def members(self, generation: int, role: str) -> list[Member]:
        rows = self._all("SELECT graph, key FROM individuals WHERE generation=? AND "
                         "role=? ORDER BY position", (generation, role))
        return [Member(graph_json=self.graph_json(g), key=k) for g, k in rows]

    def rng_state(self, generation: int) -> str | None:
        row = self._one("SELECT rng FROM generations WHERE generation=?", (generation,))
        return None if row is None else self._unpack(row[0], f"generation {generation}")

    def upgrade(self) -> bool:
        """Rewrite a ``metapg-run/1`` store as ``metapg-run/2`` in place: pack its bulky
        columns in one transaction, then ``VACUUM`` so the file shrinks. Code older than /2
        refuses the store afterwards (unsupported format), so do not upgrade a store that such
        code still resumes. Returns False when the store was already packed.
        """
        if self.packed:
            return False
        self.packed = True
        try:
            with self.transaction():
                for table, column in PACKED:
                    self._q(f"UPDATE {table} SET {column} = metapg_repack({column})")
                self.set_meta("format", FORMAT)
        except StoreError:
            self.packed = False
            raise
        self._q("VACUUM")
        return True

    def logbook(self) -> list[dict[str, Any]]:
        rows = self._all("SELECT logbook FROM generations ORDER BY generation")
        out = [_loads(r[0], f"{self.path}: logbook") for r in rows]
        if not all(isinstance(r, dict) for r in out):
            raise StoreError(f"{self.path}: malformed logbook row")
        return out


def _file_id(path: str) -> tuple[int, int] | None:
    """The file at ``path`` as (device, inode); None when there is none."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return st.st_dev, st.st_ino


def _loads(text: Any, where: str) -> Any:
    try:
        return json.loads(text)
    except (TypeError, ValueError) as exc:
        raise StoreError(f"{where}: malformed JSON in the run store ({exc})") from None


class _Transaction:
    def __init__(self, store: RunStore) -> None:
        self.store = store

    def __enter__(self) -> None:
        self.store._q("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: object, *rest: object) -> None:
        self.store._q("ROLLBACK" if exc_type else "COMMIT")

