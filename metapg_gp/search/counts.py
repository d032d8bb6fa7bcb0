"""The counts of one logbook row (docs/design.md "Evolution"): evaluations, cache hits,
invalid graphs, hurdle rejections, failures, CPU-seconds and busy intervals, and with a
fidelity ladder the evaluations and CPU-seconds of each rung (docs/design.md "Fidelity
ladder").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from metapg_gp.scoring.records import Status
from metapg_gp.search.busy import record_interval
from metapg_gp.search.cache import Outcome
from metapg_gp.search.store import StoreError

LOG_COUNTS = ("gen", "evals", "cache_hits", "invalid", "hurdle", "failed", "cpu_s",
              "total_evals", "distinct", "front", "hypervolume", "wall_s", "utilization")
"""Logbook fields of every run; ``distinct`` is the number of different losses (fingerprints)
in the population at the row's end (runs before it lack it)."""
RUNG_COUNTS = ("rung_evals", "rung_cpu_s")
"""Logbook fields of a run with a fidelity ladder: lists indexed by rung (0: the hurdle)."""


@dataclass
class Counts:
    """What a logbook row counts, added up outcome by outcome.

    Attributes:
        evals: Trainings run (source ``evaluated``).
        cache_hits: Records the run store (or another one) answered.
        invalid: Graphs rejected before training.
        hurdle: Trainings stopped by the hurdle.
        failed: Other failed trainings.
        cpu_s: CPU-seconds of the trainings.
        busy: Their workers' busy intervals (:mod:`metapg_gp.search.busy`).
        rung_evals: Trainings by rung (a fidelity ladder; 0: stopped by the hurdle).
        rung_cpu_s: Their CPU-seconds by rung.
    """

    evals: int = 0
    cache_hits: int = 0
    invalid: int = 0
    hurdle: int = 0
    failed: int = 0
    cpu_s: float = 0.0
    busy: list[tuple[float, float]] = field(default_factory=list)
    rung_evals: dict[int, int] = field(default_factory=dict)
    rung_cpu_s: dict[int, float] = field(default_factory=dict)

    def add(self, o: Outcome, rung: int | None = None) -> None:
        """Count one outcome.

        Args:
            o: The outcome.
            rung: The fidelity rung it was evaluated at (None: no ladder); a hurdle
                rejection counts at rung 0.
        """
        if o.source == "invalid":
            self.invalid += 1
        elif o.source == "cache":
            self.cache_hits += 1
        else:
            self.evals += 1
            cpu = float(o.record.extra.get("cpu_s", o.record.wall_time))
            self.cpu_s += cpu
            interval = record_interval(o.record.extra)
            if interval is not None:
                self.busy.append(interval)
            if o.record.status is Status.HURDLE_FAILED:
                self.hurdle += 1
            elif o.record.status.failed:
                self.failed += 1
            if rung is not None:
                k = 0 if o.record.status is Status.HURDLE_FAILED else rung
                self.rung_evals[k] = self.rung_evals.get(k, 0) + 1
                self.rung_cpu_s[k] = self.rung_cpu_s.get(k, 0.0) + cpu

    def rung_row(self, top: int) -> dict[str, Any]:
        """The :data:`RUNG_COUNTS` fields for rungs 0..``top``."""
        return {"rung_evals": [self.rung_evals.get(k, 0) for k in range(top + 1)],
                "rung_cpu_s": [round(self.rung_cpu_s.get(k, 0.0), 3) for k in range(top + 1)]}


def count_of(row: dict[str, Any], name: str) -> int:
    """A count of a stored logbook row (0 when absent).

    Raises:
        StoreError: when it is not a number.
    """
    return int(amount_of(row, name))


def amount_of(row: dict[str, Any], name: str) -> float:
    """A number of a stored logbook row, such as its ``cpu_s`` (0 when absent).

    Raises:
        StoreError: when it is not a number.
    """
    v = row.get(name, 0)
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise StoreError(f"malformed logbook row: {name!r} is {v!r}")
    return float(v)


__all__ = ["LOG_COUNTS", "RUNG_COUNTS", "Counts", "amount_of", "count_of"]
