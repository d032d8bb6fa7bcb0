"""The NSGA-II loop of Algorithm 1 over any individuals and any evaluator: the
``eaMuPlusLambda`` that DEAP's ``algorithms`` lacks for NSGA-II, with mutation only::

    P_0 = Init();  Eval(P_0);  Q_0 = Offspring(P_0);  Eval(Q_0)                  generation 0
    t >= 1:  P_t = RankAndSelect(P_{t-1} ∪ Q_{t-1});  Q_t = Offspring(P_t);  Eval(Q_t)

Its parts are small and replaceable:

- the initial population: copies of a warm start padded with random inactive nodes (App. B,
  "Warm-starting": :func:`warm_start_population`) or random graphs (:func:`random_population`);
- ``Offspring``: parents by a binary tournament on (rank, crowding distance)
  (:func:`~metapg_gp.search.nsga.binary_tournament`), one mutant each (App. B, "Mutation";
  :func:`graph_mutation` for :class:`~metapg_gp.genome.graph.LossGraph` individuals), or, as
  an option beyond the paper, a share ``cxpb`` of them a crossover with the next parent
  (:func:`graph_crossover`, the cone crossover of :mod:`metapg_gp.genome.crossover`);
- ``Eval``: a callable that sets the fitness of a batch: a plain loop, a backend's ``map``
  behind a cache, anything; a run with a budget may leave the rest of a batch unevaluated once
  it is spent (``stop`` ends the run at the next generation boundary);
- ``RankAndSelect``: ``tools.selNSGA2`` on ``R = pool(P, Q)`` (:func:`union` by default;
  :func:`distinct_pool` keeps one individual per key);
- the logbook: ``gen``, ``nevals`` and, with ``stats``, a ``tools.Statistics`` row per
  generation; ``on_generation`` hooks see the loop after each generation (checkpoints).

The loop draws random numbers from the ``rng`` it is given only, so a run is reproducible.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Callable, Hashable, Sequence
from typing import Any

from deap import tools

from metapg_gp.genome.crossover import cone_crossover
from metapg_gp.genome.graph import LossGraph
from metapg_gp.genome.mutation import get_mutation
from metapg_gp.genome.sampling import pad, random_graph
from metapg_gp.search.generations import GenerationalLoop, HasFitness, Ind, LoopResult
from metapg_gp.search.nsga import assign_rank_crowding, binary_tournament, rank_and_select

Pool = Callable[[list[Ind], list[Ind]], list[Ind]]
"""``R`` from ``(P, Q)``: the individuals environmental selection chooses from."""


# ---------------------------------------------------------------------------- initial population
def as_individual(individual: type, graph: LossGraph) -> Any:
    """``graph`` as a new instance of a DEAP individual class over :class:`LossGraph` (fresh,
    invalid fitness; name kept; ``graph``'s checks and derived shapes are reused).

    Args:
        individual: From :func:`~metapg_gp.search.nsga.deap_classes`.
        graph: Any graph.
    """
    return individual(graph.nodes, max_size=graph.max_size, language=graph.language,
                      name=graph.name, base=graph)


def warm_start_population(warm: LossGraph, n: int, rng: random.Random, individual: type,
                          max_size: int | None = None) -> list[Any]:
    """``P_0``: ``n`` copies of ``warm``, each padded up to ``max_size`` nodes with different
    random consistent inactive nodes (App. B, "Warm-starting").

    Args:
        warm: The warm-start loss.
        n: Population size.
        rng: The run's random source.
        individual: The individual class.
        max_size: Nodes per graph (default: ``warm.max_size``).
    """
    return [as_individual(individual, pad(warm, rng, max_size)) for _ in range(n)]


def random_population(n: int, rng: random.Random, individual: type, *, language: str,
                      size: int) -> list[Any]:
    """``P_0``: ``n`` random graphs of ``size`` nodes in ``language`` (every node an
    operation, most of them inactive).

    Args:
        n: Population size.
        rng: The run's random source.
        individual: The individual class.
        language: A registered language.
        size: Nodes per graph, inputs and outputs included.
    """
    return [as_individual(individual, random_graph(rng, size=size, language=language))
            for _ in range(n)]


# ---------------------------------------------------------------------------- variation
def graph_mutation(individual: type, rng: random.Random, operator: str = "paper"
                   ) -> Callable[[Any], Any]:
    """A mutation of a :class:`LossGraph` individual: a consistent mutant, or a fresh copy
    of the parent when none was found, always a new ``individual`` (invalid fitness).

    Args:
        individual: The individual class.
        rng: The run's random source.
        operator: ``paper`` (App. B) or ``active`` (until the active part changes); see
            :func:`metapg_gp.genome.mutation.get_mutation`.
    """
    mutate = get_mutation(operator)

    def mutant(parent: Any) -> Any:
        child = mutate(parent, rng)
        if child is parent or not isinstance(child, individual):
            child = as_individual(individual, child)
        return child

    return mutant


def graph_crossover(individual: type, rng: random.Random,
                    mutate: Callable[[Any], Any]) -> Callable[[Any, Any], Any]:
    """The cone crossover of two :class:`LossGraph` individuals
    (:func:`metapg_gp.genome.crossover.cone_crossover`), always a new ``individual``; when no
    node of the donor fits the receiver, the receiver's mutant instead (no clone offspring).

    Args:
        individual: The individual class.
        rng: The run's random source.
        mutate: The run's mutation (e.g. :func:`graph_mutation`).
    """
    def child(receiver: Any, donor: Any) -> Any:
        out = cone_crossover(receiver, donor, rng)
        return mutate(receiver) if out is receiver else as_individual(individual, out)

    return child


# ---------------------------------------------------------------------------- environmental pool
def union(population: list[Ind], offspring: list[Ind]) -> list[Ind]:
    """``R = P ∪ Q`` as Algorithm 1 has it: the population, then the offspring (the order
    ``selNSGA2`` breaks ties in)."""
    return [*population, *offspring]


def distinct_pool(key: Callable[[Ind], Hashable], k: int) -> Pool[Ind]:
    """A pool of one individual per ``key`` in ``Q ∪ P``, offspring first (a neutral offspring
    takes its parent's place), then repeats up to ``k`` individuals when fewer are distinct:
    against a population of clones of the few expressions on the front.

    Args:
        key: What makes two individuals the same (e.g. an expression id from
            :class:`~metapg_gp.genome.hashcons.HashCons`).
        k: The population size.
    """
    def pool(population: list[Ind], offspring: list[Ind]) -> list[Ind]:
        seen: set[Hashable] = set()
        distinct: list[Ind] = []
        repeats: list[Ind] = []
        for ind in [*offspring, *population]:
            kind = key(ind)
            (repeats if kind in seen else distinct).append(ind)
            seen.add(kind)
        return distinct + repeats[:max(0, k - len(distinct))]

    return pool


# ---------------------------------------------------------------------------- the loop
class NSGA2Loop(GenerationalLoop[Ind]):
    """Algorithm 1 on NSGA-II, mutation only (see the module docstring).

    :meth:`run` does it all; :meth:`initialize` (generation 0) and :meth:`step` (one more
    generation) are its parts, for a caller that restores ``population``, ``offspring`` and
    ``generation`` from a checkpoint and goes on with :meth:`step`.

    Args:
        mu: Population size (the offspring of a generation are as many as the selected).
        evaluate: Sets ``fitness.values`` of each individual of a batch (finite values). It
            may leave the rest of a batch unset when a budget is spent, provided the ``stop``
            given to :meth:`run` is true from then on (the run ends; a ``P_0`` left incomplete
            gets no offspring).
        mutate: One child of a parent (a new individual).
        rng: The run's random source (parents' tournaments, the crossover draws).
        parents: ``(population, k) -> k parents`` (default: the binary tournament on rank
            and crowding distance, from ``rng``).
        select: ``(R, mu) -> P`` with ranks and crowding distances set
            (:func:`~metapg_gp.search.nsga.rank_and_select`, i.e. ``selNSGA2``).
        pool: ``(P, Q) -> R`` (:func:`union`).
        stats: Logbook statistics over the evaluated individuals of ``P`` and ``Q``.
        on_generation: Called with the loop after each generation is recorded.
        crossover: ``(receiver, donor) -> child`` (a new individual; e.g.
            :func:`graph_crossover`), or None: mutation only, the paper's (App. B).
        cxpb: The share of offspring made by ``crossover`` instead of ``mutate``.

    Attributes:
        population: ``P_t``.
        offspring: ``Q_t``.
        generation: ``t`` (-1 before :meth:`initialize`).
        logbook: One row per generation: ``gen``, ``nevals`` (individuals with a fitness
            after ``Eval``), then the statistics.
    """

    def __init__(self, *, mu: int, evaluate: Callable[[Sequence[Ind]], object],
                 mutate: Callable[[Ind], Ind], rng: random.Random,
                 parents: Callable[[Sequence[Ind], int], list[Ind]] | None = None,
                 select: Callable[[Sequence[Ind], int], list[Ind]] = rank_and_select,
                 pool: Pool[Ind] = union, stats: tools.Statistics | None = None,
                 on_generation: Sequence[Callable[[NSGA2Loop[Ind]], object]] = (),
                 crossover: Callable[[Ind, Ind], Ind] | None = None, cxpb: float = 0.0) -> None:
        if mu < 1:
            raise ValueError(f"the population size must be at least 1, got {mu}")
        if not 0.0 <= cxpb <= 1.0:
            raise ValueError(f"the crossover share must be in [0, 1], got {cxpb}")
        super().__init__(evaluate=evaluate, mutate=mutate, stats=stats,
                         on_generation=on_generation)
        self.mu = mu
        self.rng = rng
        self.crossover = crossover
        self.cxpb = cxpb if crossover is not None else 0.0
        self.parents = parents or functools.partial(binary_tournament, rng=rng)
        self.select = select
        self.pool = pool
        self.population: list[Ind] = []
        self.offspring: list[Ind] = []

    def vary(self, parents: Sequence[Ind]) -> list[Ind]:
        """The offspring of ``parents``, one each, in order: a mutant (App. B), or with
        probability ``cxpb`` the crossover of the parent with the next one (cyclic) as donor.
        With no crossover nothing is drawn here, so mutation-only runs are unchanged."""
        if not self.cxpb:
            return [self.mutate(p) for p in parents]
        return [self.crossover(p, parents[(k + 1) % len(parents)])  # type: ignore[misc]
                if self.rng.random() < self.cxpb else self.mutate(p)
                for k, p in enumerate(parents)]

    def initialize(self, population: Sequence[Ind]) -> None:
        """Generation 0 (Alg. 1 lines 1-4): Eval(P_0), Q_0 = Offspring(P_0), Eval(Q_0).

        Args:
            population: ``P_0`` (e.g. :func:`warm_start_population`).
        """
        self.generation = 0
        self.population = list(population)
        self.evaluate(self.population)
        if not all(ind.fitness.valid for ind in self.population):
            self._record_generation(self.population)  # the budget ended within P_0: no offspring
            return
        assign_rank_crowding(self.population)  # the tournament reads them (selection sets them)
        self.offspring = self.vary(self.parents(self.population, len(self.population)))
        self.evaluate(self.offspring)
        self._record_generation(self.population + self.offspring)

    def step(self) -> None:
        """One generation t >= 1 (Alg. 1 lines 5-8): R = pool(P, Q); P = RankAndSelect(R);
        Q = Offspring(P); Eval(Q)."""
        self.generation += 1
        self.population = self.select(self.pool(self.population, self.offspring), self.mu)
        self.offspring = self.vary(self.parents(self.population, len(self.population)))
        self.evaluate(self.offspring)
        self._record_generation(self.offspring)

    def result(self) -> LoopResult[Ind]:
        """``P_t``, ``Q_t``, ``t`` and the logbook."""
        return LoopResult(self.population, self.offspring, self.generation, self.logbook)

    def _record_generation(self, evaluated: Sequence[Ind]) -> None:
        alive = [ind for ind in self.population + self.offspring if ind.fitness.valid]
        self._record(sum(1 for ind in evaluated if ind.fitness.valid), alive)

__all__ = ["HasFitness", "LoopResult", "NSGA2Loop", "Pool", "as_individual", "distinct_pool",
           "graph_crossover", "graph_mutation", "random_population", "union",
           "warm_start_population"]
