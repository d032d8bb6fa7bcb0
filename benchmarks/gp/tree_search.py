"""DEAP's classic tree GP on the same language (Koza 1992's settings, DEAP's components).

A ``deap.gp.PrimitiveSet`` with the symbolic language's operations (the same torch functions,
names and arities) and its inputs ``x`` and ``one`` as arguments; ``genHalfAndHalf``
initialization (depths 2-6), ``selTournament`` (size 7), ``cxOnePoint`` (p = 0.9) and
``mutUniform`` with ``genFull`` subtrees of depth 0-2 (p = 0.1), both under Koza's static
height limit of 17 (``gp.staticLimit``); generations are ``eaSimple``'s loop body
(``algorithms.varAnd``), run until the evaluation budget is spent instead of for a fixed
number of generations. DEAP's operators draw from the global ``random`` module, which each
run seeds.
"""

from __future__ import annotations

import operator
import random
from dataclasses import dataclass
from typing import Any

from deap import algorithms, base, gp, tools

from metapg_gp.genome.trees import intern_tree
from metapg_gp.language.registry import get_language
from metapg_gp.search.nsga import deap_classes
from primitives.symbolic import LANGUAGE

from .evaluations import Evaluations, fitness_error


@dataclass(frozen=True)
class TreeSettings:
    """Koza's settings.

    Attributes:
        population: Population size.
        tournament: Tournament size.
        cxpb: Probability of one-point crossover per pair.
        mutpb: Probability of uniform (subtree) mutation per individual.
        init_depth: ``genHalfAndHalf`` depth range.
        mut_depth: ``genFull`` depth range of a mutation's new subtree.
        max_height: Static height limit on crossover and mutation.
    """

    population: int = 500
    tournament: int = 7
    cxpb: float = 0.9
    mutpb: float = 0.1
    init_depth: tuple[int, int] = (2, 6)
    mut_depth: tuple[int, int] = (0, 2)
    max_height: int = 17


def tree_primitive_set() -> gp.PrimitiveSet:
    """A classic (untyped) DEAP primitive set with the symbolic language's ops and inputs."""
    language = get_language(LANGUAGE)
    pset = gp.PrimitiveSet("symbolic_tree", len(language.inputs))
    for name, spec in language.ops.items():
        pset.addPrimitive(spec.fn, spec.arity, name=name)
    pset.renameArguments(**{f"ARG{k}": n for k, n in enumerate(language.input_names)})
    return pset


def run_tree(evals: Evaluations, settings: TreeSettings, seed: int) -> int:
    """One run, until ``evals`` is done; returns the number of distinct expressions in the
    last population.

    Args:
        evals: The run's accounting (problem, budget, success test).
        settings: Koza's settings.
        seed: Seeds the global ``random`` module, which DEAP's operators use.
    """
    random.seed(seed)
    pset = tree_primitive_set()
    language = get_language(LANGUAGE)
    individual = deap_classes([-1.0], base_class=gp.PrimitiveTree)
    limit = gp.staticLimit(key=operator.attrgetter("height"), max_value=settings.max_height)

    toolbox = base.Toolbox()
    toolbox.register("expr", gp.genHalfAndHalf, pset=pset, min_=settings.init_depth[0],
                     max_=settings.init_depth[1])
    toolbox.register("individual", tools.initIterate, individual, toolbox.expr)
    toolbox.register("population", tools.initRepeat, list, toolbox.individual)
    toolbox.register("select", tools.selTournament, tournsize=settings.tournament)
    toolbox.register("mate", gp.cxOnePoint)
    toolbox.register("expr_mut", gp.genFull, min_=settings.mut_depth[0],
                     max_=settings.mut_depth[1])
    toolbox.register("mutate", gp.mutUniform, expr=toolbox.expr_mut, pset=pset)
    toolbox.decorate("mate", limit)
    toolbox.decorate("mutate", limit)

    def predict(tree: gp.PrimitiveTree, ctx: Any) -> Any:
        return gp.compile(tree, pset)(*(spec.get(ctx) for spec in language.inputs.values()))

    def evaluate(ind: Any) -> None:
        errors = evals.score(intern_tree(evals.table, ind), lambda ctx: predict(ind, ctx),
                             lambda: str(ind))
        ind.fitness.values = (fitness_error(errors),)

    def distinct(population: list[Any]) -> int:
        return len({intern_tree(evals.table, ind) for ind in population})

    population = toolbox.population(n=settings.population)
    for ind in population:
        evaluate(ind)
        if evals.done:
            return distinct(population)
    while True:  # eaSimple's generation
        offspring = algorithms.varAnd(toolbox.select(population, len(population)), toolbox,
                                      settings.cxpb, settings.mutpb)
        for ind in offspring:
            if not ind.fitness.valid:
                evaluate(ind)
                if evals.done:
                    return distinct(population)
        population[:] = offspring
