"""Run directories that are damaged, read-only or misused: every command that meets one
prints one error line, and a read-only store still serves reports."""

from __future__ import annotations

import json
import os
import sqlite3
from pathlib import Path

import pytest
from cli_helpers import SURROGATE, one_line_error
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.search.schema import pack, unpack
from metapg_gp.search.store import RunStore, StoreError

runner = CliRunner()


@pytest.fixture()
def small_run(tmp_path: Path) -> Path:
    d = tmp_path / "run"
    r = runner.invoke(app, ["evolve", "--run-dir", str(d), "--backend", "serial", "--quiet",
                            "--generations", "1", "--population", "4", *SURROGATE])
    assert r.exit_code == 0, r.output
    return d


def _sql(run: Path, statement: str, *args: object) -> None:
    with sqlite3.connect(run / "run.sqlite") as db:
        db.execute(statement, args)


@pytest.mark.parametrize("command", ["show", "resume", "validate", "plot"])
def test_corrupt_record_is_one_line(small_run: Path, command: str) -> None:
    with sqlite3.connect(small_run / "run.sqlite") as db:  # records are packed: unpack, edit
        for key, packed in db.execute("SELECT key, record FROM evaluations").fetchall():
            record = json.loads(unpack(packed))
            del record["status"]
            db.execute("UPDATE evaluations SET record = ? WHERE key = ?",
                       (pack(json.dumps(record), True), key))
    one_line_error(runner.invoke(app, [command, str(small_run), *(
        ["--backend", "serial"] if command in ("resume", "validate") else [])]),
        "lacks the fields")


def test_mistyped_config_is_one_line(small_run: Path) -> None:
    _sql(small_run, "UPDATE meta SET value = json_set(value, '$.population', 'many') "
                    "WHERE key = 'config'")
    for command in ("show", "resume"):
        one_line_error(runner.invoke(app, [command, str(small_run)]), "'population'")


def test_corrupt_page_is_one_line(small_run: Path) -> None:
    """Pages damaged after the header: opening works, reading later fails, one line."""
    _sql(small_run, "PRAGMA wal_checkpoint(TRUNCATE)")
    path = small_run / "run.sqlite"
    data = bytearray(path.read_bytes())
    page = 4096
    for k in range(2 * page, len(data), page):  # every page after the first two
        data[k + 100:k + 400] = b"\xff" * 300
    path.write_bytes(bytes(data))
    for command in ("show", "resume", "validate"):
        extra = ["--backend", "serial"] if command != "show" else []
        r = runner.invoke(app, [command, str(small_run), *extra])
        assert r.exit_code == 2 and (r.exception is None or isinstance(r.exception, SystemExit))
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr


def test_readonly_store_reads_and_refuses_writes(small_run: Path) -> None:
    with RunStore.open(small_run, readonly=True) as store:
        assert store.config["population"] == 4 and store.count_evaluations() > 0
        with pytest.raises(StoreError, match="cannot write"):
            store.set_meta("x", 1)


def test_a_run_directory_it_may_not_write_is_read_and_refused(
        small_run: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """As the permission test below, but through what the store asks the OS (``os.access``),
    so that it runs as root too (root may write read-only files)."""
    real = os.access

    def access(path: object, mode: int, *args: object, **kw: object) -> bool:
        if mode & os.W_OK and str(path).startswith(str(small_run)):
            return False
        return real(path, mode, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "access", access)
    assert runner.invoke(app, ["show", str(small_run)]).exit_code == 0
    one_line_error(runner.invoke(app, ["resume", str(small_run)]), "read-only")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes to read-only files anyway")
def test_readonly_run_directory(small_run: Path) -> None:
    for p in small_run.iterdir():
        p.chmod(0o444)
    small_run.chmod(0o555)
    try:
        assert runner.invoke(app, ["show", str(small_run)]).exit_code == 0
        one_line_error(runner.invoke(app, ["resume", str(small_run)]), "read-only")
    finally:
        small_run.chmod(0o755)


def test_show_flags_on_a_run_directory_are_an_error(small_run: Path) -> None:
    for flag in ("--latex", "--diff", "--json"):
        one_line_error(runner.invoke(app, ["show", str(small_run), flag]), "run directory")
