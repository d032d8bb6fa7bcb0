"""The evaluation record: what ``evaluate`` returns and the run store keeps (docs/design.md).

A record never carries a non-finite fitness. A failed evaluation keeps no scores; its
objective value is :func:`failure_score`, a finite floor below every attainable
stability-adjusted score, so a failed graph never dominates a working one in ``selNSGA2``
(docs/design.md "Failure rules").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from metapg_gp.errors import MetaPGError
from metapg_gp.status import Status

__all__ = ["EvalResult", "RecordError", "Status", "failure_score", "finite_scores"]


def failure_score(kappa: float = 1.0) -> float:
    """The objective value of a failed evaluation: ``-1 - kappa``.

    Normalized returns lie in [0, 1], so a seed-wise std is at most 0.5 and
    ``mean - kappa * std >= -kappa / 2`` for every working loss; ``-1 - kappa`` lies strictly
    below that, so failures rank below every attainable score (with 3 or more seeds a working
    but unstable loss can score below 0, the old failure value).

    Args:
        kappa: The stability penalty of Eq. 3 (finite, >= 0).
    """
    return -1.0 - float(kappa)


class RecordError(MetaPGError, ValueError):
    """A stored record that cannot be read back (missing or mistyped fields)."""


@dataclass
class EvalResult:
    """One evaluation of one graph (or baseline) on one env with one seed set.

    Attributes:
        fingerprint: Gradient hash of the graph (None if it could not be hashed), or the
            baseline's name.
        status: Outcome.
        scores: Named scores, e.g. ``f_perf``, ``f_gen`` (means), ``f_perf_std``, ``f_gen_std``,
            ``f_perf_adj``, ``f_gen_adj`` (mean - kappa * std), ``instability_perf`` ...;
            all finite; empty on failure.
        per_seed: Raw per-seed scores, e.g. ``{"f_perf": [...], "f_gen": [...]}``.
        seeds: The seeds trained.
        env: Env name.
        budget: Budget name (printed with every result).
        wall_time: Seconds spent.
        error: Error text for failures.
        extra: Anything else worth keeping (curves, per-config returns, the protocol).
        kappa: The stability penalty the adjusted scores used (and the failure floor's).
        protocol: Episode-length protocol of the env (e.g. ``train200-eval2000``), or ``""``.
    """

    fingerprint: str | None
    status: Status
    scores: dict[str, float] = field(default_factory=dict)
    per_seed: dict[str, list[float]] = field(default_factory=dict)
    seeds: list[int] = field(default_factory=list)
    env: str = ""
    budget: str = ""
    wall_time: float = 0.0
    error: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    kappa: float = 1.0
    protocol: str = ""

    def objective(self, name: str) -> float:
        """A score as a finite objective value; :func:`failure_score` on failure or when the
        score is missing or non-finite."""
        v = self.scores.get(name)
        if self.status.failed or not isinstance(v, (int, float)) or not math.isfinite(v):
            return failure_score(self.kappa)
        return float(v)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["status"] = self.status.value
        return d

    @classmethod
    def from_dict(cls, d: Any) -> EvalResult:
        """Inverse of :meth:`to_dict`.

        Raises:
            RecordError: one line when a field is missing, unknown or of the wrong type.
        """
        if not isinstance(d, dict):
            raise RecordError(f"an evaluation record must be an object, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise RecordError(f"evaluation record has unknown fields {unknown}")
        missing = [k for k in ("fingerprint", "status") if k not in d]
        if missing:
            raise RecordError(f"evaluation record lacks the fields {missing}")
        try:
            status = Status(d["status"])
        except ValueError:
            raise RecordError(f"evaluation record has an unknown status {d['status']!r}") from None
        out = cls(**{**d, "status": status})
        checks = (("scores", dict), ("per_seed", dict), ("seeds", list), ("extra", dict),
                  ("env", str), ("budget", str), ("wall_time", (int, float)),
                  ("kappa", (int, float)), ("protocol", str))
        for name, typ in checks:
            if not isinstance(getattr(out, name), typ):
                raise RecordError(f"evaluation record field {name!r} has the wrong type "
                                  f"{type(getattr(out, name)).__name__}")
        if not all(isinstance(v, (int, float)) for v in out.scores.values()):
            raise RecordError("evaluation record scores must be numbers")
        return out

    @classmethod
    def failure(cls, status: Status, error: str, *, fingerprint: str | None = None,
                **kw: Any) -> EvalResult:
        """A failed record (no scores; its objective value is :func:`failure_score`)."""
        return cls(fingerprint=fingerprint, status=status, error=error, **kw)


def finite_scores(record: EvalResult, names: Sequence[str]) -> bool:
    """Whether ``record`` is OK and every named score is present and finite.

    Args:
        record: An evaluation record.
        names: Score names (the objectives).
    """
    return not record.status.failed and all(
        record.objective(n) == record.scores.get(n) for n in names)
