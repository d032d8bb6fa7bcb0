"""MetaPG's search on symbolic regression: the DAG genome, the paper's mutation, NSGA-II.

Individuals are :class:`~metapg_gp.genome.graph.LossGraph` objects in the ``"symbolic"``
language, random at the start (``random_population``: every node an operation, most
inactive). The run is the library's loop, :class:`metapg_gp.search.loop.NSGA2Loop`
(Algorithm 1): ``Q = Offspring(P)`` (a binary tournament on rank and crowding distance, then
one App. B mutation each), ``P = RankAndSelect(P ∪ Q)`` (``selNSGA2``) on two minimized
objectives: RMSE and the number of active nodes.

``dedup`` pools ``P ∪ Q`` with one individual per expression before ``RankAndSelect``
(:func:`~metapg_gp.search.loop.distinct_pool`: offspring first, so a neutral offspring takes
its parent's place, neutral drift), padded with the repeats when fewer than the population
size are distinct. Without it a population fills with copies of the two or three expressions
on the (error, size) front (``selNSGA2`` keeps equal individuals in list order, so parents
over their neutral offspring) and the search stalls; ``metapg evolve --remutate`` (re-mutating
repeated offspring) addresses the same collapse in the loss search.

``crossover`` makes that share of the NSGA-II offspring by the library's cone crossover (a
parent's active node replaced by a same-shaped active node of the next parent with all it
reads; :mod:`metapg_gp.genome.crossover`) instead of mutation.

``loop = "es"`` runs the library's (1 + lambda)-ES instead
(:class:`~metapg_gp.search.es.OnePlusLambda`, Miller's rule with neutral drift) on the RMSE
alone, from the best of ``lambda`` random graphs. ``constants`` uses the language with a
constant input ``c`` (``primitives/symbolic.py``), whose value the run's context carries.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from metapg_gp.genome.compile import CompiledGraph
from metapg_gp.genome.graph import GraphError, LossGraph
from metapg_gp.genome.trees import to_trees
from metapg_gp.search.es import OnePlusLambda
from metapg_gp.search.loop import (
    NSGA2Loop,
    distinct_pool,
    graph_crossover,
    graph_mutation,
    random_population,
    union,
)
from metapg_gp.search.nsga import deap_classes, tournament
from primitives.symbolic import LANGUAGE, LANGUAGE_CONSTANTS

from .evaluations import Evaluations, fitness_error

if TYPE_CHECKING:
    import torch

    from primitives.symbolic import RegressionContext


@dataclass(frozen=True)
class DagSettings:
    """Settings of the DAG search.

    Attributes:
        population: NSGA-II population size (offspring per generation too; the paper's Brax
            population is 100).
        max_size: Nodes per graph, the 2 inputs and the output included.
        dedup: One individual per expression in ``P ∪ Q`` before selection (see above).
        mutation: ``paper`` (App. B) or ``active`` (steps until the active part changes,
            Goldman & Punch 2013; :func:`metapg_gp.genome.mutation.active_mutation`).
        tournament: Entrants per parent tournament (2: the paper's binary tournament).
        loop: ``nsga2`` (Algorithm 1) or ``es`` (the (1 + lambda)-ES; ``population`` is then
            lambda, and ``dedup`` and ``tournament`` do not apply).
        constants: Graphs in the language with the constant input ``c``.
        crossover: The share of NSGA-II offspring made by the cone crossover of a parent with
            the next one (:func:`~metapg_gp.search.loop.graph_crossover`); 0: mutation only.
    """

    population: int = 100
    max_size: int = 16
    dedup: bool = False
    mutation: str = "paper"
    tournament: int = 2
    loop: str = "nsga2"
    constants: bool = False
    crossover: float = 0.0


def expression_key(graph: LossGraph, evals: Evaluations) -> int:
    """The id of the expression the graph's output denotes in the run's table (active nodes
    only; kept on the graph as ``expression_key`` once computed).

    Args:
        graph: A symbolic graph.
        evals: The run's accounting (owns the table).
    """
    known = graph.__dict__.get("expression_key")
    if known is None:
        (known,) = evals.table.intern_graph(graph).values()
        graph.__dict__["expression_key"] = known
    return int(known)


def _predict(graph: LossGraph, ctx: RegressionContext) -> torch.Tensor:
    return CompiledGraph(graph).output("y", ctx)


def _describe(graph: LossGraph) -> str:
    try:
        return str(to_trees(graph)["y"])
    except GraphError:  # a tree of more than MAX_TREE_SIZE nodes
        return f"<{len(graph.active())} active nodes>"


def run_dag(evals: Evaluations, settings: DagSettings, seed: int) -> int:
    """One run, until ``evals`` is done; returns the number of distinct expressions in the
    last population.

    Args:
        evals: The run's accounting (problem, budget, success test).
        settings: Population, graph size, dedup.
        seed: Seeds the run's own ``random.Random`` (nothing else draws).
    """
    rng = random.Random(seed)
    individual = deap_classes([-1.0, -1.0])

    def key(ind: Any) -> int:
        return expression_key(ind, evals)

    def evaluate(batch: Sequence[Any]) -> None:
        for ind in batch:
            if evals.done:  # the rest stays unevaluated; the run stops at the generation's end
                return
            errors = evals.score(key(ind), functools.partial(_predict, ind),
                                 functools.partial(_describe, ind))
            ind.fitness.values = (fitness_error(errors), float(len(ind.active())))

    mu = settings.population
    mutate = graph_mutation(individual, rng, settings.mutation)
    language = LANGUAGE_CONSTANTS if settings.constants else LANGUAGE
    start = random_population(mu, rng, individual, language=language, size=settings.max_size)
    if settings.loop == "es":
        es: OnePlusLambda[Any] = OnePlusLambda(lam=mu, evaluate=evaluate, mutate=mutate)
        result = es.run(start, stop=lambda: evals.done)
        return len({key(ind) for ind in [*result.population, *result.offspring]})
    if settings.loop != "nsga2":
        raise ValueError(f"unknown loop {settings.loop!r}; expected nsga2 or es")
    loop: NSGA2Loop[Any] = NSGA2Loop(
        mu=mu, evaluate=evaluate, mutate=mutate,
        rng=rng, parents=functools.partial(tournament, rng=rng, size=settings.tournament),
        pool=distinct_pool(key, mu) if settings.dedup else union,
        crossover=graph_crossover(individual, rng, mutate) if settings.crossover else None,
        cxpb=settings.crossover)
    result = loop.run(start, stop=lambda: evals.done)
    return len({key(ind) for ind in result.population})
