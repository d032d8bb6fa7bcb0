"""The (1 + lambda) evolution strategy of Cartesian GP, over any individuals and any evaluator.

Miller's rule for Cartesian genetic programming (Miller 2011, "Cartesian Genetic
Programming", ch. 2; the rule whose neutral drift Turner & Miller 2015, "Neutral genetic drift:
an investigation using Cartesian Genetic Programming", measure)::

    parent = best of Eval(P_0)                                                 generation 0
    t >= 1:  Q_t = lambda mutants of parent;  Eval(Q_t)
             best = the first best of Q_t;  if score(best) >= score(parent): parent = best

An offspring that scores *equal to* its parent replaces it: neutral drift, the part of the rule
that lets a search cross plateaus of equal fitness (most mutations of a CGP genome touch
inactive genes, or change the expression without changing its score). Single-objective: the
score is ``score(individual)`` (larger is better; by default the first weighted fitness value,
``fitness.wvalues[0]``, so a minimized error works as it is).

The loop is a :class:`~metapg_gp.search.generations.GenerationalLoop`, with
:class:`~metapg_gp.search.loop.NSGA2Loop`'s conventions: ``evaluate`` sets the
fitness of a batch and may leave the rest of it unset once a budget is spent (only evaluated
offspring compete; ``stop`` ends the run at the generation's end); :meth:`OnePlusLambda.run`
takes ``P_0``, ``stop`` and ``generations`` and returns a
:class:`~metapg_gp.search.loop.LoopResult` (``population`` is ``[parent]``); the logbook has
``gen``, ``nevals`` and the statistics; ``on_generation`` hooks see the loop. Random numbers
come from the mutation only, so a run is reproducible by the mutation's ``rng``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from deap import tools

from metapg_gp.search.generations import GenerationalLoop, Ind, LoopResult


def first_weighted_value(individual: Any) -> float:
    """The default score: ``fitness.wvalues[0]`` (weight times value; larger is better)."""
    return float(individual.fitness.wvalues[0])


class OnePlusLambda(GenerationalLoop[Ind]):
    """Miller's (1 + lambda)-ES with neutral drift (see the module docstring).

    :meth:`run` does it all; :meth:`initialize` (generation 0) and :meth:`step` (one more
    generation) are its parts.

    Args:
        lam: Offspring per generation (Miller's lambda; 4 is the usual choice).
        evaluate: Sets ``fitness.values`` of each individual of a batch. It may leave the
            rest of a batch unset when a budget is spent, provided ``stop`` is true from then on.
        mutate: One child of a parent (a new individual).
        score: Larger is better (default :func:`first_weighted_value`).
        stats: Logbook statistics over the evaluated parent and offspring.
        on_generation: Called with the loop after each generation is recorded.

    Attributes:
        parent: The current parent (None before :meth:`initialize`).
        offspring: ``Q_t``.
        generation: ``t`` (-1 before :meth:`initialize`).
        replacements: Generations in which an offspring replaced the parent; ``neutral`` those
            of them in which it scored equal (drift).
        logbook: One row per generation: ``gen``, ``nevals``, then the statistics.
    """

    def __init__(self, *, lam: int, evaluate: Callable[[Sequence[Ind]], object],
                 mutate: Callable[[Ind], Ind], score: Callable[[Ind], float] = first_weighted_value,
                 stats: tools.Statistics | None = None,
                 on_generation: Sequence[Callable[[OnePlusLambda[Ind]], object]] = ()) -> None:
        if lam < 1:
            raise ValueError(f"lambda (offspring per generation) must be at least 1, got {lam}")
        super().__init__(evaluate=evaluate, mutate=mutate, stats=stats,
                         on_generation=on_generation)
        self.lam = lam
        self.score = score
        self.parent: Ind | None = None
        self.offspring: list[Ind] = []
        self.replacements = 0
        self.neutral = 0

    def initialize(self, population: Sequence[Ind]) -> None:
        """Generation 0: Eval(P_0); the parent is its first best evaluated individual.

        Args:
            population: ``P_0`` (one individual, or several to start from the best).
        """
        self.generation = 0
        batch = list(population)
        self.evaluate(batch)
        evaluated = [ind for ind in batch if ind.fitness.valid]
        if evaluated:
            self.parent = max(evaluated, key=self.score)  # max keeps the first of equals
        self._record_generation(evaluated)

    def step(self) -> None:
        """One generation: lambda mutants of the parent; the first best replaces the parent
        when it scores at least as well (neutral drift on equality)."""
        if self.parent is None:
            raise ValueError("no evaluated parent: P_0 was not evaluated")
        self.generation += 1
        self.offspring = [self.mutate(self.parent) for _ in range(self.lam)]
        self.evaluate(self.offspring)
        evaluated = [ind for ind in self.offspring if ind.fitness.valid]
        if evaluated:
            best = max(evaluated, key=self.score)
            child, parent = self.score(best), self.score(self.parent)
            if child >= parent:
                self.replacements += 1
                self.neutral += child == parent
                self.parent = best
        self._record_generation(evaluated)

    def can_step(self) -> bool:
        """Whether generation 0 left an evaluated parent."""
        return self.parent is not None

    def result(self) -> LoopResult[Ind]:
        """``[parent]`` as the population, the last offspring, ``t`` and the logbook."""
        return LoopResult([] if self.parent is None else [self.parent], self.offspring,
                          self.generation, self.logbook)

    def _record_generation(self, evaluated: Sequence[Ind]) -> None:
        alive = [*([] if self.parent is None else [self.parent]),
                 *(ind for ind in evaluated if ind is not self.parent)]
        self._record(len(evaluated), alive)

__all__ = ["OnePlusLambda", "first_weighted_value"]
