"""Algorithm 1 of the paper (MetaPG overview): the loss search on the library's NSGA-II loop.

The generations are :class:`~metapg_gp.search.loop.NSGA2Loop`'s: ``P_0`` = warm-start copies
(SAC) padded with random inactive nodes (App. B, "Warm-starting"), ``Offspring`` a binary
tournament on (rank, crowding) and mutation only, ``RankAndSelect`` ``tools.selNSGA2``. The
loss search adds its ``Eval``: every graph passes the consistency check and the gradient
fingerprint before anything trains, and a cache keyed by (fingerprint, env, seeds, budget,
evaluator) in the run store skips repeated work (Sec. 3.3, "Hashing"); checkpoints, exports
and progress are callbacks.
"""

from __future__ import annotations

import functools
import random
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from deap import tools

from metapg_gp.errors import ConfigError
from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.records import EvalResult, finite_scores
from metapg_gp.search.backends import Backend, SerialBackend
from metapg_gp.search.busy import utilization
from metapg_gp.search.cache import CachedEvaluation, Outcome
from metapg_gp.search.config import EvolutionConfig
from metapg_gp.search.counts import LOG_COUNTS, Counts, amount_of, count_of
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.ladder import promotion_order
from metapg_gp.search.loop import (
    NSGA2Loop,
    as_individual,
    distinct_pool,
    graph_crossover,
    graph_mutation,
    union,
    warm_start_population,
)
from metapg_gp.search.nsga import (
    deap_classes,
    hypervolume,
    make_statistics,
    objective_values,
    rank_and_select,
    tournament,
    with_instability,
)
from metapg_gp.search.store import (
    Member,
    RunStore,
    StoreError,
    rng_state_from_json,
    rng_state_to_json,
)


# ---------------------------------------------------------------------------- callbacks
class Callback:
    """Hooks of the loop (template method); override the ones you need."""

    def on_start(self, evo: Evolution) -> None:
        """Before the first generation runs (also after a resume)."""

    def on_record(self, evo: Evolution, outcome: Outcome) -> None:
        """When an individual's record is known (cache hit, invalid or finished)."""

    def on_generation(self, evo: Evolution, record: dict[str, Any]) -> None:
        """After a generation finished, with its logbook row."""

    def on_end(self, evo: Evolution) -> None:
        """After the last generation."""


def _members(individuals: Sequence[Any]) -> list[Member]:
    return [Member(graph_json=ind.to_json(), key=ind.key) for ind in individuals]


class StoreCheckpoint(Callback):
    """Writes each finished generation to the run store in one transaction."""

    def on_start(self, evo: Evolution) -> None:
        evo.store.set_meta("config", evo.config.to_dict())

    def on_generation(self, evo: Evolution, record: dict[str, Any]) -> None:
        evo.store.save_generation(
            evo.generation,
            {"population": _members(evo.population), "offspring": _members(evo.offspring),
             "front": _members(evo.front), **evo.checkpoint_roles()},
            rng_state_to_json(evo.rng.getstate()), record)


@dataclass
class EvolutionResult:
    """What a run returns: the last population and offspring, the front, the logbook."""

    population: list[Any]
    offspring: list[Any]
    front: list[Any]
    logbook: tools.Logbook
    generation: int
    evaluations: int


def _identity(ind: Any) -> str:
    """What makes two individuals the same for ``selection = "distinct"``: the fingerprint of
    their evaluation key (equal losses up to the fingerprint's test, App. B "Hashing"); an
    invalid graph is its own."""
    return key_fingerprint(ind.key)


# ---------------------------------------------------------------------------- the loop
class Evolution:
    """One MetaPG meta-training run (Algorithm 1): the generational schedule.

    A template method: :meth:`run` starts (:meth:`_initialize` or :meth:`_continue`), calls
    :meth:`step` until :meth:`done`, then :meth:`_wind_down`; another schedule overrides those.
    The generations themselves are :attr:`loop`'s (:class:`~metapg_gp.search.loop.NSGA2Loop`,
    whose ``Eval`` is :meth:`evaluate` and whose mutation is :meth:`_mutate`).
    :mod:`metapg_gp.search.schedule` holds the table of schedules and resumes or opens a
    stored run with its own.

    Args:
        config: The run's settings.
        store: Run store (default: an in-memory one).
        backend: Where evaluations run (default: serial).
        callbacks: Extra hooks (a :class:`StoreCheckpoint` always runs first).
    """

    def __init__(self, config: EvolutionConfig, *, store: RunStore | None = None,
                 backend: Backend | None = None, callbacks: Sequence[Callback] = ()) -> None:
        self.config = config
        self.store = store if store is not None else RunStore(":memory:")
        self.backend = backend if backend is not None else SerialBackend()
        self.Individual = deap_classes([w for _, w in config.objectives])
        self.rng = random.Random(config.seed)
        self._mutant = graph_mutation(self.Individual, self.rng, config.mutation)
        self.loop: NSGA2Loop[Any] = NSGA2Loop(
            mu=config.population, evaluate=self.evaluate, mutate=self._mutate, rng=self.rng,
            parents=functools.partial(tournament, rng=self.rng, size=config.tournament),
            pool=(distinct_pool(_identity, config.population) if config.selection == "distinct"
                  else union),
            on_generation=[lambda _: self._end_generation()],
            crossover=(graph_crossover(self.Individual, self.rng, self._mutant)
                       if config.crossover else None), cxpb=config.crossover)
        self.evaluation = CachedEvaluation(config.eval_spec(), store=self.store,
                                           map=self.backend.map, cache_from=config.cache_from,
                                           group=config.group,
                                           workers=self.backend.workers_count)
        self.stats = make_statistics(config.objectives)
        self.logbook = tools.Logbook()
        self.logbook.header = [*LOG_COUNTS, *self.stats.fields]
        self.front = tools.ParetoFront(similar=lambda a, b: a.key == b.key)
        self.callbacks: list[Callback] = [StoreCheckpoint(), *callbacks]
        self.evaluations = 0
        self.cpu_s = 0.0  # CPU-seconds of the run's trainings (the logbook's, summed)
        self.reference: EvalResult | None = None
        self._counts = Counts()
        self._clock = time.monotonic()
        self._row_start = time.time()
        self._stop = False
        self._known_digests: set[str] = set()

    # --------------------------------------------------------------------- the loop's state
    @property
    def population(self) -> list[Any]:
        """``P_t``."""
        return self.loop.population

    @population.setter
    def population(self, individuals: list[Any]) -> None:
        self.loop.population = individuals

    @property
    def offspring(self) -> list[Any]:
        """``Q_t``."""
        return self.loop.offspring

    @offspring.setter
    def offspring(self, individuals: list[Any]) -> None:
        self.loop.offspring = individuals

    @property
    def generation(self) -> int:
        """``t``: the last finished generation (-1 before generation 0)."""
        return self.loop.generation

    @generation.setter
    def generation(self, t: int) -> None:
        self.loop.generation = t

    @property
    def final_population(self) -> list[Any]:
        """The population the next generation would keep: RankAndSelect(P ∪ Q)."""
        return rank_and_select(self.population + self.offspring,
                               min(self.config.population, len(self.population + self.offspring)))

    # --------------------------------------------------------------------- template
    def run(self) -> EvolutionResult:
        """Run (or continue) until the generation or evaluation budget is spent."""
        for cb in self.callbacks:
            cb.on_start(self)
        self._begin()
        while not self.done():
            self.step()
        self._wind_down()
        for cb in self.callbacks:
            cb.on_end(self)
        return EvolutionResult(self.population, self.offspring, list(self.front), self.logbook,
                               self.generation, self.evaluations)

    def _begin(self) -> None:
        """Generation 0 of a fresh run, or pick up a restored one."""
        if self.generation < 0:
            self._initialize()
        else:
            self._continue()

    def _continue(self) -> None:
        """A restored run carries on where its checkpoint ended (nothing to do here)."""

    def _wind_down(self) -> None:
        """After the last step (nothing left in flight here)."""

    def done(self) -> bool:
        c = self.config
        return (self._stop or (c.generations is not None and self.generation >= c.generations)
                or (c.max_evaluations is not None and self.evaluations >= c.max_evaluations)
                or self._over_cpu())

    @property
    def cpu_spent(self) -> float:
        """CPU-seconds of the run's trainings so far, the generation in progress included."""
        return self.cpu_s + self._counts.cpu_s

    def _over_cpu(self) -> bool:
        """Whether the trainings have spent ``max_cpu_hours``."""
        limit = self.config.max_cpu_hours
        return limit is not None and self.cpu_spent >= limit * 3600.0

    def request_stop(self) -> None:
        """Stop after the current generation (callbacks: a wall-time budget, a signal)."""
        self._stop = True

    def step(self) -> None:
        """One generation t >= 1: RankAndSelect, Offspring, Eval (Alg. 1 lines 5-8)."""
        self._known_digests = {key_fingerprint(ind.key) for ind in
                               self.population + self.offspring}
        self.loop.step()

    def _initialize(self) -> None:
        """Generation 0: P_0 and its first offspring Q_0 (Alg. 1 lines 1-4)."""
        self.loop.initialize(self._warm_population())

    def _warm_population(self) -> list[Any]:
        """P_0, not yet evaluated: warm-start copies padded with random inactive nodes (App. B),
        after the warm start itself is evaluated on S_train: the reference of the instability
        scores (padding is inactive, so P_0 shares its fingerprint and gets it as a cache hit)."""
        from metapg_gp.zoo import get_loss

        c = self.config
        warm = get_loss(c.warm_start)
        self.reference = self.evaluation([warm], generation=0, count=False)[0].record
        return warm_start_population(warm, c.population, self.rng, self.Individual, c.max_size)

    # --------------------------------------------------------------------- pieces
    def _mutate(self, parent: Any) -> Any:
        """One App. B mutant of ``parent``; with ``remutate`` tries, a mutant whose
        fingerprint is already in the population (or among this batch's children) is drawn
        again, up to that many times, then kept (diversity)."""
        child = self._mutant(parent)
        for _ in range(self.config.remutate):
            digest = self.evaluation.fingerprint(child).digest
            if digest is None or digest not in self._known_digests:
                break
            child = self._mutant(parent)
        if self.config.remutate:
            digest = self.evaluation.fingerprint(child).digest
            if digest is not None:
                self._known_digests.add(digest)
        return child

    def evaluate(self, individuals: Sequence[Any]) -> None:
        """Eval (Alg. 1): fitness for each individual, through the cache and the backend."""
        outcomes = self.evaluation(individuals, generation=self.generation,
                                   on_item=self._on_item)
        for ind, o in zip(individuals, outcomes, strict=True):
            self._assign(ind, o.key, o.record)
            self._counts.add(o, self._rung(o))
        self.front.update([ind for ind in individuals if self.usable(ind)])

    def _rung(self, outcome: Outcome) -> int | None:
        """The fidelity rung of an outcome (None: no ladder; docs/design.md "Fidelity
        ladder")."""
        return None

    def usable(self, ind: Any) -> bool:
        """OK with finite objective scores: the only individuals a front may hold."""
        return finite_scores(ind.record, self.config.objective_names)

    def _assign(self, ind: Any, key: str, record: EvalResult) -> None:
        ind.key, ind.record = key, with_instability(record, self.reference)
        ind.fitness.values = objective_values(ind.record, self.config.objectives)

    def _on_item(self, outcome: Outcome) -> None:
        for cb in self.callbacks:
            cb.on_record(self, outcome)

    def front_hypervolume(self) -> float:
        """Hypervolume of the current front (reference point: see
        :func:`~metapg_gp.search.nsga.hypervolume`)."""
        return hypervolume([ind.fitness.values for ind in self.front],
                           [w for _, w in self.config.objectives])

    def _end_generation(self) -> None:
        c, self._counts = self._counts, Counts()
        self.evaluations += c.evals
        self.cpu_s += c.cpu_s
        now = time.monotonic()
        wall, self._clock = now - self._clock, now
        row_start, self._row_start = self._row_start, time.time()
        workers = self.backend.workers_count
        record = {"gen": self.generation, "evals": c.evals, "cache_hits": c.cache_hits,
                  "invalid": c.invalid, "hurdle": c.hurdle, "failed": c.failed,
                  "cpu_s": round(c.cpu_s, 3), "total_evals": self.evaluations,
                  "distinct": len({key_fingerprint(ind.key) for ind in self.population}),
                  "front": len(self.front), "hypervolume": round(self.front_hypervolume(), 6),
                  "wall_s": round(wall, 3),
                  "utilization": round(utilization(c.busy, row_start, self._row_start,
                                                   workers), 4) if wall > 0 else None,
                  **self._more_counts(c), **self._stats()}
        self.logbook.record(**record)
        for cb in self.callbacks:
            cb.on_generation(self, record)

    def _more_counts(self, counts: Counts) -> dict[str, Any]:
        """Logbook fields a schedule adds to a row's counts (none here)."""
        return {}

    def checkpoint_roles(self) -> dict[str, list[Member]]:
        """Members a schedule checkpoints besides population, offspring and front (none)."""
        return {}

    def _scored(self) -> list[Any]:
        """The individuals with a fitness that the logbook's statistics describe."""
        return self.population + self.offspring

    def _stats(self) -> dict[str, Any]:
        alive = [ind for ind in self._scored() if self.usable(ind)]
        if alive:
            return self.stats.compile(alive)
        return dict.fromkeys(self.stats.fields)

    def restore(self, *, resumable: bool = True) -> None:
        """Load the last finished generation from the store (no-op for a fresh store): the
        population, the front, the RNG state and the logbook, then :meth:`_restored`.

        Args:
            resumable: Require the RNG state a resumed run needs (False: for reading).
        """
        g = self.store.last_generation()
        if g is None:
            return
        self.generation = g
        self.reference = self._reference()
        self.population = [self.individual(m) for m in self.store.members(g, "population")]
        front = [self.individual(m) for m in self.store.members(g, "front")]
        self.front.items = front  # stored in the front's own order; keys mirror the items
        self.front.keys = [ind.fitness for ind in reversed(front)]
        state = self.store.rng_state(g)
        if state is not None:
            self.rng.setstate(rng_state_from_json(state))
        elif resumable:
            raise StoreError(f"{self.store.path}: generation {g} has no RNG state")
        for row in self.store.logbook():
            self.logbook.record(**row)
        self.evaluations = sum(count_of(row, "evals") for row in self.store.logbook())
        self.cpu_s = sum(amount_of(row, "cpu_s") for row in self.store.logbook())
        self._restored(g)

    def _restored(self, g: int) -> None:
        """The rest of checkpoint ``g``: here the offspring Q_g, evaluated."""
        self.offspring = [self.individual(m) for m in self.store.members(g, "offspring")]

    def _warm_digest(self) -> str | None:
        from metapg_gp.genome.fingerprint import fingerprint
        from metapg_gp.zoo import get_loss

        return fingerprint(get_loss(self.config.warm_start)).digest

    def _reference(self) -> EvalResult | None:
        digest = self._warm_digest()
        stored = None if digest is None else self.store.get_evaluation(
            self.evaluation.spec.key(digest))
        return None if stored is None else stored.record

    def best(self, k: int) -> list[Any]:
        """The ``k`` best distinct candidates (``metapg validate --top``): the usable members
        of :attr:`final_population`, one per fingerprint, in NSGA-II order (front, then
        crowding; :func:`~metapg_gp.search.ladder.promotion_order`), the warm start last:
        only when fewer than ``k`` others remain (validation re-scores it as the reference
        anyway). Copies are left out because a population can hold many of one loss (with the
        paper's selection, warm-start SAC's copies can fill it)."""
        return self._best_of([self.final_population], k)

    def _best_of(self, groups: Sequence[Sequence[Any]], k: int) -> list[Any]:
        """The first ``k`` of :meth:`best`'s order over ``groups`` taken one after the other
        (a better group first): each candidate counts in the first group that holds it."""
        warm = self._warm_digest()
        seen: set[str] = set()
        out: list[Any] = []
        reference = None
        for group in groups:
            distinct: dict[str, Any] = {}
            for ind in group:
                digest = key_fingerprint(ind.key)
                if digest not in seen:
                    distinct.setdefault(digest, ind)
            seen |= set(distinct)
            if warm in distinct:
                reference = distinct.pop(warm)
            usable = [ind for ind in distinct.values() if self.usable(ind)]
            out += [usable[i] for i in promotion_order(usable, k - len(out))]
            if len(out) >= k:
                return out
        if reference is not None and self.usable(reference):
            out.append(reference)
        return out

    def front_at(self, evaluations: int) -> list[Any]:
        """The Pareto front of the run's first ``evaluations`` trainings (commit order;
        cache hits and graphs rejected before training spend nothing): the front a run
        stopped at exactly that budget would hold. A generational run ends its last
        generation past ``max_evaluations``; this front compares methods at equal budgets.

        Raises:
            ConfigError: ``evaluations`` is below 1.
        """
        if evaluations < 1:
            raise ConfigError(f"the budget must be at least 1 training, got {evaluations}")
        front = tools.ParetoFront(similar=lambda a, b: a.key == b.key)
        spec, spent = self.evaluation.spec, 0
        for stored in self.store.evaluations("train"):
            if spent == evaluations:
                break
            if stored.source != "evaluated" or spec.key(key_fingerprint(stored.key)) != stored.key:
                continue  # rejected before training, or another spec's record
            spent += 1
            ind = self.individual(Member(graph_json=stored.graph_json, key=stored.key))
            if self.usable(ind):
                front.update([ind])
        return list(front)

    def individual(self, member: Member) -> Any:
        """An individual of this run from a stored checkpoint member."""
        stored = self.store.get_evaluation(member.key)
        if stored is None:
            raise StoreError(f"{self.store.path}: evaluation {member.key[:16]} is missing")
        ind = as_individual(self.Individual, LossGraph.from_json(member.graph_json))
        self._assign(ind, member.key, stored.record)
        return ind
