"""Finished runs of the GP benchmark, kept under ``OUT/cells/`` so that a killed benchmark
or settings search resumes where it stopped (a full benchmark is many CPU-hours on a small
machine).

A cell (one function, method and settings, with the budget, success threshold and candidate
cap) has one CSV that gets a row as each run ends, named by a digest of that configuration and
kept beside its JSON. A later command with the same ``--out`` reuses the rows of the seeds it
asks for and runs the rest; a cell of other settings has another digest, so runs of two
settings never mix (as the run store keys records by fingerprint). A run's outcome depends
only on its cell and seed (its CPU and wall seconds excepted), so a reused row is the row a new
run would give.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any

from .methods import RunResult
from .report import read_runs

FIELDS = [f.name for f in dataclasses.fields(RunResult)]


def cell_config(function: str, method: str, settings: object, *, budget: int, hit: float,
                max_candidates: int) -> dict[str, Any]:
    """What the runs of one cell depend on, besides their seeds, as JSON-ready data."""
    return {"function": function, "method": method, "settings_type": type(settings).__name__,
            "settings": dataclasses.asdict(settings),  # type: ignore[call-overload]
            "budget": budget, "hit": hit, "max_candidates": max_candidates}


class CellLog:
    """The finished runs of one cell under ``out``.

    Args:
        out: The command's output folder.
        config: From :func:`cell_config`.
    """

    def __init__(self, out: Path, config: dict[str, Any]) -> None:
        folder = out / "cells"
        folder.mkdir(parents=True, exist_ok=True)
        text = json.dumps(config, indent=1, sort_keys=True) + "\n"
        digest = hashlib.sha256(text.encode()).hexdigest()[:10]
        stem = f"{config['function']}__{config['method']}__{digest}"
        self.path = folder / f"{stem}.csv"
        meta = folder / f"{stem}.json"
        if not meta.exists():
            meta.write_text(text)

    def finished(self) -> dict[int, RunResult]:
        """The runs written so far, by seed (a last row cut short by a kill is dropped)."""
        if not self.path.exists():
            return {}
        return {run.seed: run for run in read_runs([self.path])}

    def add(self, run: RunResult) -> None:
        """Append ``run`` as one write, on disk before the next run starts (a last row cut
        short by a kill is dropped first)."""
        data = self.path.read_bytes() if self.path.exists() else b""
        keep = data.rfind(b"\n") + 1  # the whole rows
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=FIELDS)
        if keep == 0:
            writer.writeheader()
        writer.writerow(dataclasses.asdict(run))
        with self.path.open("r+b" if data else "wb") as f:
            f.seek(keep)
            f.truncate()
            f.write(buffer.getvalue().encode())
            f.flush()
            os.fsync(f.fileno())
