"""The library's NSGA-II loop (:mod:`metapg_gp.search.loop`): any individuals, any evaluator.

Symbolic regression of Nguyen-1, x^3 + x^2 + x, in the scalar language of
``primitives/symbolic.py``, through the public API only: random graphs, the App. B mutation,
one individual per expression (hash-consed), NSGA-II on (RMSE, active nodes).
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from typing import Any

import pytest
import sympy
import torch
from deap import benchmarks, tools

from metapg_gp.formulas import expressions
from metapg_gp.genome.compile import CompiledGraph
from metapg_gp.genome.hashcons import HashCons
from metapg_gp.search.loop import (
    NSGA2Loop,
    distinct_pool,
    graph_mutation,
    random_population,
    union,
)
from metapg_gp.search.nsga import deap_classes, hypervolume
from primitives.symbolic import (
    LANGUAGE,
    Errors,
    RegressionContext,
    register_symbolic,
    regression_errors,
)

HIT = 0.01  # every point within 0.01 (Uy et al. 2011)
POPULATION = 100
BUDGET = 2000  # distinct expressions scored


def _nguyen_1() -> tuple[RegressionContext, torch.Tensor]:
    """20 points drawn uniformly on [-1, 1] and their targets."""
    rng = random.Random("nguyen-1")
    xs = sorted(rng.uniform(-1, 1) for _ in range(20))
    return (RegressionContext.from_points(xs),
            torch.tensor([[x**3 + x**2 + x] for x in xs], dtype=torch.float64))


def _search(seed: int) -> tuple[Any, int, int]:
    """One run: (the first graph that hits every point or None, its generation, evaluations)."""
    register_symbolic()
    context, target = _nguyen_1()
    rng = random.Random(seed)
    individual = deap_classes([-1.0, -1.0])
    table = HashCons()
    scored: dict[int, Errors] = {}
    hits: list[Any] = []

    def key(ind: Any) -> int:
        (expression,) = table.intern_graph(ind).values()
        return expression

    def evaluate(batch: Sequence[Any]) -> None:
        for ind in batch:
            k = key(ind)
            if k not in scored:
                scored[k] = regression_errors(CompiledGraph(ind).output("y", context), target)
                if scored[k].hit(HIT) and not hits:
                    hits.append(ind)
            ind.fitness.values = (min(scored[k].rmse, 1e10), float(len(ind.active())))

    loop: NSGA2Loop[Any] = NSGA2Loop(mu=POPULATION, evaluate=evaluate,
                                     mutate=graph_mutation(individual, rng), rng=rng,
                                     pool=distinct_pool(key, POPULATION))
    start = random_population(POPULATION, rng, individual, language=LANGUAGE, size=16)
    result = loop.run(start, stop=lambda: bool(hits) or len(scored) >= BUDGET)
    assert [row["gen"] for row in result.logbook] == list(range(result.generation + 1))
    return (hits[0] if hits else None), result.generation, len(scored)


def test_the_loop_finds_nguyen_1_within_a_small_budget_deterministically() -> None:
    found, generation, evaluations = _search(seed=2)
    assert found is not None and evaluations <= BUDGET + POPULATION
    x = sympy.Symbol("x")
    assert sympy.expand(expressions(found)["y"] - (x**3 + x**2 + x)) == 0
    again, generation_again, evaluations_again = _search(seed=2)
    assert again is not None and again.nodes == found.nodes
    assert (generation_again, evaluations_again) == (generation, evaluations)


# ---------------------------------------------------------------------------- any individual
def _zdt1_loop(seed: int, on_generation: Sequence[Any] = ()
               ) -> tuple[NSGA2Loop[Any], list[Any], random.Random]:
    """NSGA-II on ZDT1 with real-vector individuals and Gaussian mutation; the loop, P_0 and
    the run's random source."""
    rng = random.Random(seed)
    individual = deap_classes([-1.0, -1.0], base_class=list)

    def mutate(parent: Any) -> Any:
        return individual(min(1.0, max(0.0, v + rng.gauss(0, 0.1))) for v in parent)

    def evaluate(batch: Sequence[Any]) -> None:
        for ind in batch:
            ind.fitness.values = benchmarks.zdt1(ind)

    stats = tools.Statistics(key=lambda ind: ind.fitness.values[0])
    stats.register("min_f1", min)
    loop: NSGA2Loop[Any] = NSGA2Loop(mu=20, evaluate=evaluate, mutate=mutate, rng=rng,
                                     pool=union, stats=stats, on_generation=on_generation)
    start = [individual(rng.random() for _ in range(5)) for _ in range(20)]
    return loop, start, rng


def _values(individuals: Sequence[Any]) -> list[tuple[float, ...]]:
    return [tuple(ind.fitness.values) for ind in individuals]


def test_the_loop_runs_any_individual_and_improves_the_front() -> None:
    seen: list[int] = []
    loop, start, _ = _zdt1_loop(0, on_generation=[lambda lp: seen.append(lp.generation)])
    result = loop.run(start, generations=15)
    first = hypervolume(_values(start), [-1.0, -1.0], reference=[1.1, 11.0])  # P_0, evaluated
    assert result.generation == 15 and seen == list(range(16))
    assert len(result.population) == len(result.offspring) == 20
    assert loop.logbook.header == ["gen", "nevals", "min_f1"]
    assert loop.logbook[0]["nevals"] == 40 and loop.logbook[1]["nevals"] == 20
    last = hypervolume(_values(result.population), [-1.0, -1.0], reference=[1.1, 11.0])
    assert last > first


def test_stepping_on_from_a_restored_state_equals_one_run() -> None:
    whole, start, _ = _zdt1_loop(3)
    whole.run(start, generations=6)
    part, start, rng = _zdt1_loop(3)
    part.run(start, generations=2)
    checkpoint = (part.population, part.offspring, part.generation, rng.getstate())
    resumed, _, fresh = _zdt1_loop(3)
    resumed.population, resumed.offspring, resumed.generation, state = checkpoint
    fresh.setstate(state)
    resumed.run(generations=6)
    assert _values(resumed.population) == _values(whole.population)
    assert _values(resumed.offspring) == _values(whole.offspring)


def test_a_distinct_pool_keeps_offspring_first_and_pads_with_repeats() -> None:
    pool = distinct_pool(lambda v: v % 3, k=4)
    assert pool([0, 1, 2], [3, 4]) == [3, 4, 2, 0]
    assert pool([0, 3, 6], [9]) == [9, 0, 3, 6]


def test_a_run_needs_an_initial_population() -> None:
    loop, _, _ = _zdt1_loop(0)
    with pytest.raises(ValueError, match="initial population"):
        loop.run()
