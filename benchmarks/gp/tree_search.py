"""DEAP's classic tree GP on the same language (Koza 1992's settings, DEAP's components).

A ``deap.gp.PrimitiveSet`` with the symbolic language's operations (the same torch functions,
names and arities) and its inputs ``x`` and ``one`` as arguments; ``genHalfAndHalf``
initialization (depths 2-6), ``selTournament`` (size 7), ``cxOnePoint`` (p = 0.9) and
``mutUniform`` with ``genFull`` subtrees of depth 0-2 (p = 0.1), both under Koza's static
height limit of 17 (``gp.staticLimit``); generations are ``eaSimple``'s loop body
(``algorithms.varAnd``), run until the evaluation budget is spent instead of for a fixed
number of generations. DEAP's operators draw from the global ``random`` module, which each
run seeds. Offspring that variation left unchanged are candidates too (counted, not re-scored:
``Evaluations.unchanged``). ``constants`` adds Koza's ephemeral random constant, a terminal
drawn from ``U[-1, 1]`` each time one is created (``addEphemeralConstant``).
"""

from __future__ import annotations

import operator
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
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
        constants: Add the ephemeral random constant terminal.
    """

    population: int = 500
    tournament: int = 7
    cxpb: float = 0.9
    mutpb: float = 0.1
    init_depth: tuple[int, int] = (2, 6)
    mut_depth: tuple[int, int] = (0, 2)
    max_height: int = 17
    constants: bool = False


ERC_NAME = "metapg_erc"  # DEAP keeps ephemeral classes by name, process-wide


def ephemeral_constant() -> float:
    """A new ephemeral random constant: ``U[-1, 1]`` from the global ``random`` (seeded)."""
    return random.uniform(-1.0, 1.0)


def tree_primitive_set(constants: bool = False) -> gp.PrimitiveSet:
    """A classic (untyped) DEAP primitive set with the symbolic language's ops and inputs.

    Args:
        constants: Add the ephemeral random constant (:func:`ephemeral_constant`).
    """
    language = get_language(LANGUAGE)
    pset = gp.PrimitiveSet("symbolic_tree", len(language.inputs))
    for name, spec in language.ops.items():
        pset.addPrimitive(spec.fn, spec.arity, name=name)
    pset.renameArguments(**{f"ARG{k}": n for k, n in enumerate(language.input_names)})
    if constants:
        pset.addEphemeralConstant(ERC_NAME, ephemeral_constant)
        for name, spec in language.ops.items():  # a constant is a float: make it a tensor
            pset.context[name] = _on_tensors(spec.fn)
    return pset


def _on_tensors(fn: Callable[..., torch.Tensor]) -> Callable[..., torch.Tensor]:
    """``fn`` with float arguments (ephemeral constants) as ``[1, 1]`` float64 tensors."""
    def call(*args: Any) -> torch.Tensor:
        return fn(*(a if isinstance(a, torch.Tensor) else _scalar(a) for a in args))
    return call


def _scalar(value: float) -> torch.Tensor:
    """``value`` as a ``[1, 1]`` float64 tensor (broadcast against ``x``)."""
    return torch.full((1, 1), float(value), dtype=torch.float64)


def run_tree(evals: Evaluations, settings: TreeSettings, seed: int) -> int:
    """One run, until ``evals`` is done; returns the number of distinct expressions in the
    last population.

    Args:
        evals: The run's accounting (problem, budget, success test).
        settings: Koza's settings.
        seed: Seeds the global ``random`` module, which DEAP's operators use.
    """
    random.seed(seed)
    pset = tree_primitive_set(settings.constants)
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

    def predict(tree: gp.PrimitiveTree, ctx: Any) -> torch.Tensor:
        out = gp.compile(tree, pset)(*(spec.get(ctx) for spec in language.inputs.values()))
        return out if isinstance(out, torch.Tensor) else _scalar(out)  # a constant tree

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
            if ind.fitness.valid:
                evals.unchanged()
            else:
                evaluate(ind)
            if evals.done:
                return distinct(population)
        population[:] = offspring
