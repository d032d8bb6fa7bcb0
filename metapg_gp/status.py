"""Outcome of training or evaluating a loss (base layer, shared by trainers and scoring).

The trainers report :attr:`Status.OK` or :attr:`Status.NONFINITE` per seed; an evaluation
record carries one status, and every status but ``ok`` is a failure ranked below every
attainable score (docs/design.md "Failure rules").
"""

from __future__ import annotations

from enum import Enum


class Status(str, Enum):
    """Outcome of one training run or one evaluation."""

    OK = "ok"
    INCONSISTENT = "inconsistent"
    NO_LEARNING_SIGNAL = "no_learning_signal"
    NONFINITE = "nonfinite"
    SIMULATOR_DIVERGED = "simulator_diverged"
    TIMED_OUT = "timed_out"
    HURDLE_FAILED = "hurdle_failed"
    ERROR = "error"

    @property
    def failed(self) -> bool:
        return self is not Status.OK
