"""The faults a long campaign meets (docs/design.md "Store and resume"): a second writer, a
store of a newer format, a full disk during a checkpoint, a read command on a committed store,
and kill -9 at many points of an asynchronous ladder run."""

from __future__ import annotations

import hashlib
import random
import shutil
import sqlite3
from pathlib import Path

import pytest
from cli_helpers import (
    METAPG,
    SURROGATE,
    finished,
    kill_when,
    one_line_error,
    read_store,
    resume,
)
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.search.store import RunStore, StoreError

runner = CliRunner()


@pytest.fixture
def small_run(tmp_path: Path) -> Path:
    d = tmp_path / "run"
    r = runner.invoke(app, ["evolve", "--run-dir", str(d), "--backend", "serial", "--quiet",
                            "--generations", "1", "--population", "4", *SURROGATE])
    assert r.exit_code == 0, r.output
    return d


def _files(d: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir())}


def test_a_second_writer_is_refused_with_one_line(small_run: Path) -> None:
    with RunStore.open(small_run):  # the first writer holds the run
        one_line_error(runner.invoke(app, ["resume", str(small_run), "--backend", "serial",
                                           "--generations", "2"]),
                       "is being written by another metapg process")
        assert runner.invoke(app, ["show", str(small_run)]).exit_code == 0  # readers read
    with RunStore.open(small_run):  # released with the first writer
        pass


def test_a_store_of_a_newer_format_is_refused_and_left_as_it_was(small_run: Path) -> None:
    with sqlite3.connect(small_run / "run.sqlite") as db:
        db.execute("UPDATE meta SET value = '\"metapg-run/9\"' WHERE key = 'format'")
    with sqlite3.connect(small_run / "run.sqlite") as db:
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    before = _files(small_run)
    for command in (["show", str(small_run)],
                    ["resume", str(small_run), "--backend", "serial"]):
        one_line_error(runner.invoke(app, command), "written by a newer metapg-gp")
    assert _files(small_run) == before
    with pytest.raises(StoreError, match="metapg-run/9"):
        RunStore.open(small_run)


def test_show_writes_nothing_into_a_committed_run_directory(small_run: Path,
                                                            tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    with sqlite3.connect(small_run / "run.sqlite") as db:
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    shutil.copytree(small_run, copy, ignore=shutil.ignore_patterns("*-wal", "*-shm", "*.lock"))
    before = _files(copy)
    for command in (["show", str(copy)], ["show", str(copy), "--json"]):
        runner.invoke(app, command)
    assert _files(copy) == before


class _FullDisk(sqlite3.Connection):
    """A connection whose disk fills up at the checkpoint of generation 2."""

    def execute(self, sql: str, *args: object) -> sqlite3.Cursor:  # type: ignore[override]
        if "INTO generations" in sql and args and args[0] and args[0][0] == 2:  # type: ignore[index]
            raise sqlite3.OperationalError("database or disk is full")
        return super().execute(sql, *args)  # type: ignore[arg-type]


def test_a_full_disk_at_a_checkpoint_is_one_line_and_the_store_resumes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import metapg_gp.search.database as database

    d = tmp_path / "run"
    real = sqlite3.connect
    monkeypatch.setattr(database.sqlite3, "connect",
                        lambda *a, **kw: real(*a, **{**kw, "factory": _FullDisk})
                        if not kw.get("uri") else real(*a, **kw))
    r = runner.invoke(app, ["evolve", "--run-dir", str(d), "--backend", "serial", "--quiet",
                            "--generations", "3", "--population", "4", *SURROGATE])
    one_line_error(r, "the disk is full")
    monkeypatch.setattr(database.sqlite3, "connect", real)
    with sqlite3.connect(d / "run.sqlite") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert [g for (g,) in db.execute("SELECT generation FROM generations")] == [0, 1]
    resume(d)
    assert read_store(d / "run.sqlite", "SELECT MAX(generation) FROM generations") == [(3,)]


@pytest.mark.slow
def test_kill9_at_ten_random_points_of_an_async_ladder_run_each_resumed(tmp_path: Path) -> None:
    """An asynchronous run with the pendulum-quick ladder, killed at ten random moments of
    its life (each kill followed by a resume that runs on until the next), ends with the same
    front and logbook counts as the uninterrupted run, no evaluation lost or repeated."""
    args = ["--preset", "pendulum-quick", "--fidelity", "pendulum-quick", "--population", "6",
            "--generations", "5", "--seed", "3", "--backend", "serial", "--quiet",
            "--evaluator", "metapg_gp.scoring.surrogate:slow_evaluate"]
    whole = tmp_path / "whole"
    r = runner.invoke(app, ["evolve", *args, "--run-dir", str(whole)])
    assert r.exit_code == 0, r.output
    killed = tmp_path / "killed"
    db = killed / "run.sqlite"
    rng = random.Random(7)
    total = len(finished(whole / "run.sqlite"))
    points = sorted(rng.sample(range(1, total), 10))
    first = True
    for n in points:
        cmd = [*METAPG, "evolve", *args, "--run-dir", str(killed)] if first else \
            [*METAPG, "resume", str(killed), "--backend", "serial", "--quiet"]
        if len(finished(db)) < n:
            kill_when(cmd, lambda n=n: len(finished(db)) >= n, f"{n} evaluations")
            first = False
    resume(killed)
    a, b = finished(whole / "run.sqlite"), finished(db)
    assert set(a) == set(b)  # nothing lost, nothing extra (keys are unique: none repeated)
    sql = "SELECT generation, log FROM generations ORDER BY generation"
    rows_a = [(g, _counts(log)) for g, log in read_store(whole / "run.sqlite", sql)]
    rows_b = [(g, _counts(log)) for g, log in read_store(db, sql)]
    assert rows_a == rows_b
    front = "SELECT key FROM individuals WHERE role = 'front' AND generation = " \
            "(SELECT MAX(generation) FROM generations) ORDER BY position"
    assert read_store(whole / "run.sqlite", front) == read_store(db, front)


def _counts(log: str) -> dict[str, object]:
    import json

    row = json.loads(log)
    return {k: v for k, v in row.items() if k not in ("cpu_s", "wall_s", "utilization")}
