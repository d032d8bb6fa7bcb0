"""The fidelity ladder's schedule: asynchronous successive halving (ASHA; Li et al. 2020, "A
System for Massively Parallel Hyperparameter Tuning"; Hyperband's successive halving, Li et
al. 2017) inside the steady-state NSGA-II (docs/design.md "Fidelity ladder").

When a worker is free it first looks for a promotion, from the highest rung down: a
candidate of rung k (1 <= k < top) not yet evaluated at rung k + 1, usable (OK, finite
scores), whose NSGA-II rank and crowding among the records R_k of rung k place it in the top
``floor(|R_k| / eta)`` (:func:`~metapg_gp.search.ladder.promotion_order`; the best first).
Otherwise it breeds a new offspring as :class:`~metapg_gp.search.steady.AsyncEvolution` does,
evaluated at rung 1 (the run's own budget, hurdle first: rung 0).

A candidate is a fingerprint; its fitness is the record of the highest rung it reached, for
every individual that carries it. Comparisons never mix rungs: the population is selected and
ranked rung by rung, the highest first (:func:`~metapg_gp.search.ladder.stratified_select`),
so a tournament prefers the candidate that survived more halving and compares scores within
one rung only; each rung keeps its own Pareto front of its records, and the run's front is
that of the highest rung a usable candidate reached.

Every record says its rung (``extra["rung"]``, and its key is that rung's), so promotions are
read back from the store: a candidate with a rung-k record is promoted to k. Each checkpoint
also stores the candidates that joined each R_k since the previous one (roles ``rung1``,
``rung2``, ...) and each rung's front (``front1``, ...), so a resumed run ranks exactly the
records the uninterrupted run ranked at that point and, on the serial backend, equals it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

from deap import tools

from metapg_gp.errors import ConfigError
from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.records import EvalResult, Status, finite_scores
from metapg_gp.search.cache import Outcome
from metapg_gp.search.counts import LOG_COUNTS, RUNG_COUNTS, Counts
from metapg_gp.search.ladder import (
    RungSpecs,
    digest_of,
    promotion_order,
    stratified_rank,
    stratified_select,
    top_count,
)
from metapg_gp.search.loop import as_individual
from metapg_gp.search.nsga import objective_values, with_instability
from metapg_gp.search.steady import AsyncEvolution
from metapg_gp.search.store import Member, StoreError
from metapg_gp.search.tasks import EvalSpec


@dataclass
class RungRecord:
    """One record of a rung's record set R_k: its key and fitness (NSGA-II reads
    ``fitness``), and whether it may be promoted (OK with finite objectives)."""

    key: str
    fitness: Any
    usable: bool


class LadderEvolution(AsyncEvolution):
    """Steady-state NSGA-II with a fidelity ladder (``EvolutionConfig.fidelity``).

    Attributes:
        rungs: The evaluation spec of each rung.
        records: R_k by rung: every candidate evaluated at rung k, in the order it joined.
        fronts: The Pareto front of each rung's usable records.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.rungs = RungSpecs(self.config)
        self.eta = self.rungs.ladder.eta
        self.evaluation.spec = self.rungs.spec(1)  # P_0, the reference, offspring: rung 1
        top = self.rungs.top
        self.records: dict[int, list[RungRecord]] = {k: [] for k in range(1, top + 1)}
        self.fronts = {k: tools.ParetoFront(similar=lambda a, b: a.key == b.key)
                       for k in range(1, top + 1)}
        self.front = self.fronts[1]
        self._in_rung: dict[int, set[str]] = {k: set() for k in self.records}
        self._reached: dict[str, int] = {}  # candidate -> highest rung of its records
        self._joined: dict[int, list[Member]] = {k: [] for k in self.records}
        self._ranked: dict[int, tuple[int, list[int]]] = {}  # rung -> (|R_k|, order)
        self._resumable = True
        self._fitness: Any = self.Individual.fitness  # type: ignore[attr-defined]  # creator
        self.logbook.header = [*LOG_COUNTS, *RUNG_COUNTS, *self.stats.fields]
        self.loop.select = functools.partial(stratified_select, rung=self.stratum)

    def front_at(self, evaluations: int) -> list[Any]:
        """Not defined for a ladder: its trainings are spent on several rungs and its front
        is one rung's (the module docstring).

        Raises:
            ConfigError: Always.
        """
        raise ConfigError("a front at a budget needs a single-fidelity run; this run has a "
                          "fidelity ladder, whose front is its highest rung's")

    def best(self, k: int) -> list[Any]:
        """As :meth:`Evolution.best`, but over the run's records rather than its population
        (a ladder's population can hold one loss while many candidates were promoted), rung
        by rung, the highest first: each candidate at the highest rung it reached, ranked
        only among the records of that rung (never across rungs), read from the store's
        checkpoints (roles ``rung1``, ``rung2``, ...)."""
        groups = [[self.individual(m) for m in self._rung_members(r, self.generation)]
                  for r in range(self.rungs.top, 0, -1)]
        return self._best_of(groups, k)

    def _rung_members(self, k: int, g: int) -> list[Member]:
        """R_k as it was at checkpoint ``g``: the candidates that joined it in checkpoints
        0..g, in order (roles ``rung1``, ``rung2``, ...)."""
        return [m for gen in range(g + 1) for m in self.store.members(gen, f"rung{k}")]

    # --------------------------------------------------------------------- rungs
    def stratum(self, ind: Any) -> int:
        """The rung an individual stands on: that of its key (its candidate's highest rung)
        when usable; 0 for every failure (the hurdle's, the consistency check's, or a
        failed evaluation at any rung), so a failure never outranks a working loss."""
        return self.rungs.rung_of(ind.key) if self.usable(ind) else 0

    def _rung(self, outcome: Outcome) -> int | None:
        return self.rungs.rung_of(outcome.key)

    def _spec_of(self, key: str) -> EvalSpec | None:
        return self.rungs.spec(max(1, self.rungs.rung_of(key)))

    def _rank(self, individuals: list[Any]) -> None:
        stratified_rank(individuals, self.stratum)

    def _assign(self, ind: Any, key: str, record: EvalResult) -> None:
        """As the base, but with the record of the candidate's highest rung when it has one
        above ``key``'s (its fitness is its highest rung's score); the instability scores
        (sigma / sigma_WS) only at rung 1, where the warm start's record is."""
        reached, digest = self._reached.get(digest_of(key), 0), digest_of(key)
        if reached > self.rungs.rung_of(key):
            higher = self.store.get_evaluation(self.rungs.key(digest, reached))
            if higher is None:
                raise StoreError(f"{self.store.path}: the rung-{reached} record of "
                                 f"{digest[:16]} is missing")
            key, record = higher.key, higher.record
        ind.key, ind.record = key, self._with_reference(key, record)
        ind.fitness.values = objective_values(ind.record, self.config.objectives)

    def _with_reference(self, key: str, record: EvalResult) -> EvalResult:
        """``record`` with its instability scores when it is a rung-1 record."""
        return with_instability(record, self.reference if self.rungs.rung_of(key) <= 1
                                else None)

    def _enter(self, key: str, record: EvalResult, graph_json: str,
               ind: Any | None = None) -> None:
        """Add a record to R_k of its rung (once per candidate); with ``ind``, also to the
        rung's front when usable."""
        k, digest = self.rungs.rung_of(key), digest_of(key)
        if k < 1 or record.status is Status.HURDLE_FAILED or digest in self._in_rung[k]:
            return
        rec = self._with_reference(key, record)
        usable = finite_scores(rec, self.config.objective_names)
        fitness = self._fitness(objective_values(rec, self.config.objectives))
        self.records[k].append(RungRecord(key, fitness, usable))
        self._in_rung[k].add(digest)
        self._joined[k].append(Member(graph_json=graph_json, key=key))
        self._reached[digest] = max(self._reached.get(digest, 0), k)
        if ind is not None and usable:
            self.fronts[k].update([ind])
        self.front = self._top_front()

    def _top_front(self) -> tools.ParetoFront:
        """The front of the highest rung with a usable record (rung 1's before any)."""
        return next((self.fronts[j] for j in range(self.rungs.top, 0, -1)
                     if len(self.fronts[j])), self.fronts[1])

    # --------------------------------------------------------------------- promotions
    def _promotion(self) -> tuple[str, int] | None:
        """The next promotion (candidate, rung to evaluate it at), highest rung first, or
        None (ASHA's ``get_job``)."""
        busy = {p.key for job in self._inflight.values() for _, p in job} | {
            o.key for _, _, o in self._ready}
        for k in range(self.rungs.top - 1, 0, -1):
            entries = self.records[k]
            n = top_count(len(entries), self.eta)
            cached = self._ranked.get(k)
            if cached is None or cached[0] != len(entries):
                cached = self._ranked[k] = (len(entries), promotion_order(entries, n))
            for i in cached[1]:
                e = entries[i]
                digest = digest_of(e.key)
                if (e.usable and self._reached.get(digest, 0) <= k
                        and self.rungs.key(digest, k + 1) not in busy):
                    return digest, k + 1
        return None

    def _next_job(self) -> tuple[Any, EvalSpec | None]:
        """A promotion if there is one (the candidate's graph, at the next rung's spec), else
        a new offspring at rung 1."""
        found = self._promotion()
        if found is None:
            return super()._next_job()
        digest, k = found
        stored = self.store.get_evaluation(self.rungs.key(digest, k - 1))
        if stored is None:
            raise StoreError(f"{self.store.path}: the rung-{k - 1} record of {digest[:16]} "
                             "is missing")
        return (as_individual(self.Individual, LossGraph.from_json(stored.graph_json)),
                self.rungs.spec(k))

    # --------------------------------------------------------------------- joining
    def _initialize(self) -> None:
        """P_0 at rung 1, and its candidates in R_1."""
        super()._initialize()
        for ind in self.population:
            self._enter(ind.key, ind.record, ind.to_json(), ind)

    def _join(self, child: Any, outcome: Outcome) -> None:
        """The record joins its rung; a promoted candidate's individuals in the population
        move up to the new rung (or it joins as a new entrant), then selection rung by rung."""
        self._enter(outcome.key, outcome.record, child.to_json(), child)
        digest = digest_of(outcome.key)
        if self.rungs.rung_of(outcome.key) >= 2:
            same = [ind for ind in self.population if digest_of(ind.key) == digest]
            for ind in same:
                self._assign(ind, child.key, child.record)
            if same:
                self._rank(self.population)
                return
        self.population = self._select(self.loop.pool(self.population, [child]))

    # --------------------------------------------------------------------- logbook, store
    def _more_counts(self, counts: Counts) -> dict[str, Any]:
        return counts.rung_row(self.rungs.top)

    def checkpoint_roles(self) -> dict[str, list[Member]]:
        """The candidates that joined each R_k since the last checkpoint, and each rung's
        front."""
        roles = {f"rung{k}": list(m) for k, m in self._joined.items()}
        roles.update({f"front{k}": [Member(graph_json=ind.to_json(), key=ind.key)
                                    for ind in f] for k, f in self.fronts.items()})
        return roles

    def _end_generation(self) -> None:
        super()._end_generation()
        self._joined = {k: [] for k in self.records}

    def restore(self, *, resumable: bool = True) -> None:
        self._resumable = resumable
        super().restore(resumable=resumable)

    def _restored(self, g: int) -> None:
        """Each rung's front at checkpoint ``g`` and, to resume, R_k as it was then (the
        records that joined it in checkpoints 0..g, in order)."""
        for k, front in self.fronts.items():
            front.items = [self.individual(m) for m in self.store.members(g, f"front{k}")]
            front.keys = [ind.fitness for ind in reversed(front.items)]
        if self._resumable:
            for k in self.records:
                for m in self._rung_members(k, g):
                    stored = self.store.get_evaluation(m.key)
                    if stored is None:
                        raise StoreError(f"{self.store.path}: evaluation {m.key[:16]} is "
                                         "missing")
                    self._enter(m.key, stored.record, m.graph_json)
            self._joined = {k: [] for k in self.records}
        self.front = self._top_front()
        super()._restored(g)


__all__ = ["LadderEvolution", "RungRecord"]
