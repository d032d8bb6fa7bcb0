"""A tuning's trials as a table (:class:`TrialRow`) and the two configurations the paper keeps
(App. E.3): **HPT Perf**, the trial with the best stability-adjusted performance, and **HPT
Gen**, the best stability-adjusted generalizability, which ``metapg reproduce`` re-scores on
the meta-validation seeds.

A trial's record is kept on the Optuna trial as the user attribute ``record``
(:func:`record_attrs`) and read back by :func:`trial_row`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from metapg_gp.search.cache import Outcome
from metapg_gp.search.tuning.config import TuneConfig

OBJECTIVES = ("f_perf_adj", "f_gen_adj")
SCORES = ("f_perf", "f_gen", "f_perf_std", "f_gen_std", "f_perf_adj", "f_gen_adj")
CHOICES = (("hpt-perf", "HPT Perf", "f_perf_adj", "f_gen_adj"),
           ("hpt-gen", "HPT Gen", "f_gen_adj", "f_perf_adj"))
"""(key, paper label, score maximized, tie-breaker) of the two chosen configurations."""


@dataclass(frozen=True)
class TrialRow:
    """One trial of the table.

    Args:
        number: Optuna's trial number (0, 1, ...).
        params: The hyperparameters.
        scores: ``f_perf``, ``f_gen``, their stds and adjusted scores (empty on failure).
        status: ``ok``, a failure status (``nonfinite``, ``timed_out``, ...) or ``running``.
        values: The objective values told to Optuna (failure score on failure).
        error: First line of the error text of a failed trial.
        wall_time: Seconds the evaluation took.
    """

    number: int
    params: dict[str, Any]
    scores: dict[str, float] = field(default_factory=dict)
    status: str = "ok"
    values: tuple[float, ...] = ()
    error: str = ""
    wall_time: float | None = None

    @property
    def ok(self) -> bool:
        """A finished trial with finite objectives."""
        return self.status == "ok" and all(
            isinstance(self.scores.get(m), (int, float)) and math.isfinite(self.scores[m])
            for m in OBJECTIVES)


def choose(rows: Sequence[TrialRow]) -> dict[str, TrialRow]:
    """HPT Perf and HPT Gen (App. E.3): the successful trials with the best f_perf_adj and the
    best f_gen_adj; ties go to the better other objective, then to the earlier trial.

    Args:
        rows: Trials (failed and running ones are never chosen).

    Returns:
        ``{"hpt-perf": row, "hpt-gen": row}``, or ``{}`` when no trial succeeded.
    """
    ok = [r for r in rows if r.ok]
    if not ok:
        return {}
    def best(first: str, second: str) -> TrialRow:
        return max(ok, key=lambda r: (r.scores[first], r.scores[second], -r.number))

    return {key: best(first, second) for key, _, first, second in CHOICES}


@dataclass(frozen=True)
class TuningResult:
    """A tuning's trials and the two chosen configurations.

    Args:
        run_dir: The run directory.
        config: Its settings.
        rows: Every trial, by number.
        chosen: ``{"hpt-perf": row, "hpt-gen": row}`` (empty while no trial succeeded).
    """

    run_dir: Path
    config: TuneConfig
    rows: list[TrialRow]
    chosen: dict[str, TrialRow]

    @property
    def finished(self) -> int:
        return sum(r.status != "running" for r in self.rows)


def record_attrs(outcome: Outcome) -> dict[str, Any]:
    """What a trial keeps of its evaluation (the user attribute ``record``): status, cache
    key, wall time, the first line of the error text and the finite scores."""
    rec = outcome.record
    scores = {k: float(rec.scores[k]) for k in SCORES
              if isinstance(rec.scores.get(k), (int, float)) and math.isfinite(rec.scores[k])}
    return {"status": rec.status.value, "key": outcome.key, "wall_time": float(rec.wall_time),
            "error": (rec.error or "").strip().split("\n")[0][:500], "scores": scores}


def trial_row(t: Any) -> TrialRow:
    """The table row of one Optuna ``FrozenTrial`` of a tuning."""
    from optuna.trial import TrialState

    attrs = t.user_attrs.get("record") or {}
    if t.state == TrialState.RUNNING:
        status = "running"
    elif t.state == TrialState.COMPLETE:
        status = str(attrs.get("status", "ok"))
    else:
        status = t.state.name.lower()
    scores = {str(k): float(v) for k, v in (attrs.get("scores") or {}).items()}
    return TrialRow(number=t.number, params=dict(t.params), scores=scores, status=status,
                    values=tuple(t.values or ()), error=str(attrs.get("error", "")),
                    wall_time=attrs.get("wall_time"))


def trial_rows(study: Any) -> list[TrialRow]:
    """The trial table of an Optuna study of a tuning, by trial number."""
    return [trial_row(t) for t in study.get_trials(deepcopy=False)]
