"""Helpers of the command-line tests: the surrogate evaluator's flag, the one-line check, and
the pieces of the kill -9 / resume tests (start a real ``metapg`` process, SIGKILL it once the
store shows a condition, read the store's finished evaluations, resume)."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

SURROGATE = ["--evaluator", "metapg_gp.scoring.surrogate:evaluate"]
METAPG = [sys.executable, "-m", "metapg_gp.cli"]


def one_line_error(result: object, expected: str) -> None:
    assert result.exit_code == 2, (result.exit_code, result.output)  # type: ignore[attr-defined]
    lines = result.stderr.strip().splitlines()  # type: ignore[attr-defined]
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], lines


def read_store(db: Path, sql: str) -> list[tuple]:
    """Rows of ``sql`` on ``db`` opened read-only; [] while the store or its tables are
    being created by the process under test."""
    if not db.exists():
        return []
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
    try:
        return con.execute(sql).fetchall()
    except sqlite3.OperationalError:
        return []
    finally:
        con.close()


def last_generation(db: Path) -> int:
    """The last finished generation of the store ``db`` (-1 before the first)."""
    rows = read_store(db, "SELECT MAX(generation) FROM generations")
    return -1 if not rows or rows[0][0] is None else int(rows[0][0])


def finished(db: Path) -> dict[str, str]:
    """Each stored evaluation's key and the time it was created."""
    return {k: t for k, t in read_store(db, "SELECT key, created FROM evaluations")}


def kill_when(cmd: Sequence[str], ready: Callable[[], bool], what: str,
              timeout: float = 600, settle: float = 0.0, **popen: object) -> None:
    """Run ``cmd`` and SIGKILL it as soon as ``ready()`` holds (polled), ``settle`` seconds
    later; fail with its stderr if it ends or ``timeout`` passes first (``what`` names the
    awaited state; the timeout only guards against a hang, so it is generous: a loaded
    machine makes these runs several times slower)."""
    proc = subprocess.Popen(list(cmd), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            **popen)  # type: ignore[call-overload]
    deadline = time.monotonic() + timeout
    seen = False
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if ready():
                time.sleep(settle)
                seen = True
                break
            time.sleep(0.01)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    if not seen:  # read stderr only after the kill: reading first would wait for the end
        pytest.fail(f"never saw {what}: {proc.stderr.read() if proc.stderr else ''}")


def resume(run: Path) -> None:
    """``metapg resume RUN`` on the serial backend, which must succeed."""
    res = subprocess.run([*METAPG, "resume", str(run), "--backend", "serial", "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr


def nothing_redone(before: dict[str, str], after: dict[str, str]) -> None:
    """Every evaluation finished before the kill is still there, from the same time."""
    assert all(after.get(k) == t for k, t in before.items()), "a finished evaluation was redone"
