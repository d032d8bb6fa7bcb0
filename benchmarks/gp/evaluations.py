"""One run's evaluation accounting, the same for both methods.

An *evaluation* is the first time an expression is scored in a run. Both methods key a
candidate on the expression it denotes, hash-consed in the run's table
(:class:`~metapg_gp.genome.hashcons.HashCons`): every distinct subexpression
``(op, argument ids)`` gets one integer id, so a DAG (only its active nodes count) and a tree
that spell the same expression get the same key. A candidate whose key was scored before is
answered from the cache and not counted (MetaPG's cache, paper Sec. 3.3 "Hashing", applied to
both); DEAP's ``eaSimple`` already skips individuals left unchanged by variation, which are
not candidates at all. A run ends at its first success, when its evaluation budget is spent,
or (a guard against a population of clones) after ``max_candidates`` candidates.

Every offspring a method makes is a candidate, so the cap counts both methods alike: the tree
GP's copies that ``varAnd`` left unchanged (and DEAP would not re-evaluate) are counted with
:meth:`Evaluations.unchanged`, as a DAG offspring with its parent's expression is counted on its
cache hit. :attr:`Evaluations.end` says which rule ended a run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from metapg_gp.genome.hashcons import HashCons
from primitives.symbolic import Errors, RegressionContext, regression_errors

from .problems import Problem

WORST_ERROR = 1e10
"""Fitness of a non-finite or larger RMSE (selection never sees inf or nan)."""


@dataclass
class Evaluations:
    """Counts evaluations of one run and answers repeated expressions from a cache.

    Args:
        problem: The target and its sample.
        budget: Evaluations allowed.
        hit: Success threshold: every point within this absolute error.
        max_candidates: Candidates (evaluated or cached) allowed.

    Attributes:
        evaluations: Distinct expressions scored so far.
        candidates: Expressions scored or answered from the cache.
        best: The smallest-RMSE errors so far; ``best_expr`` is that expression.
        success_at: The evaluation count at the first success (None: no success yet).
        curve: ``(evaluations, best RMSE)`` at every improvement.
        table: The run's expression ids (the cache's keys).
    """

    problem: Problem
    budget: int
    hit: float
    max_candidates: int
    evaluations: int = 0
    candidates: int = 0
    best: Errors = field(default_factory=lambda: Errors(math.inf, math.inf))
    best_expr: str = ""
    success_at: int | None = None
    curve: list[tuple[int, float]] = field(default_factory=list)
    table: HashCons = field(default_factory=HashCons, repr=False)
    _cache: dict[int, Errors] = field(default_factory=dict, repr=False)

    def score(self, key: int, predict: Callable[[RegressionContext], torch.Tensor],
              describe: Callable[[], str]) -> Errors:
        """The errors of the expression ``key``: cached, or evaluated and counted.

        Args:
            key: The expression's id in :attr:`table`.
            predict: Evaluates the candidate on a context (called on a cache miss only).
            describe: The candidate as text (called when it is the best so far).
        """
        self.candidates += 1
        cached = self._cache.get(key)
        if cached is not None:
            return cached
        self.evaluations += 1
        errors = regression_errors(predict(self.problem.context), self.problem.target)
        self._cache[key] = errors
        if errors.rmse < self.best.rmse:
            self.best, self.best_expr = errors, describe()
            self.curve.append((self.evaluations, errors.rmse))
        if self.success_at is None and errors.hit(self.hit):
            self.success_at = self.evaluations
        return errors

    def unchanged(self) -> None:
        """Count an offspring that variation left equal to its parent (not re-scored)."""
        self.candidates += 1

    @property
    def end(self) -> str:
        """What ended the run: ``success``, ``budget``, ``cap`` (the candidate guard) or
        ``open`` (not done)."""
        if self.success_at is not None:
            return "success"
        if self.evaluations >= self.budget:
            return "budget"
        return "cap" if self.candidates >= self.max_candidates else "open"

    @property
    def done(self) -> bool:
        """Success, budget spent, or too many candidates."""
        return (self.success_at is not None or self.evaluations >= self.budget
                or self.candidates >= self.max_candidates)


def fitness_error(errors: Errors) -> float:
    """The RMSE as a finite fitness value (capped at :data:`WORST_ERROR`).

    Args:
        errors: A candidate's errors.
    """
    return min(errors.rmse, WORST_ERROR)
