"""What the library's generational loops share (:class:`~metapg_gp.search.loop.NSGA2Loop`,
:class:`~metapg_gp.search.es.OnePlusLambda`): individuals with a DEAP fitness, an evaluator
that sets the fitness of a batch, a mutation, and the run around generation 0 and each further
generation::

    initialize(P_0)                                       generation 0
    while the loop can go on, not stop() and t < generations:  step()     t = 1, 2, ...

``stop`` and ``generations`` are checked at generation boundaries only, so an evaluator with a
budget may leave the rest of a batch unevaluated once it is spent (``stop`` is true from then
on). Each generation ends with one logbook row (``gen``, ``nevals``, then the statistics of
the individuals alive) and the ``on_generation`` hooks, which see the loop (checkpoints).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Protocol, Self, TypeVar

from deap import base, tools


class HasFitness(Protocol):
    """An individual: anything with a DEAP fitness (``creator`` classes have one)."""

    fitness: base.Fitness


Ind = TypeVar("Ind", bound=HasFitness)


@dataclass
class LoopResult(Generic[Ind]):
    """Where a run stopped: ``P_t`` and ``Q_t`` of the last generation ``t``, the logbook."""

    population: list[Ind]
    offspring: list[Ind]
    generation: int
    logbook: tools.Logbook


class GenerationalLoop(Generic[Ind]):
    """The run, the generation counter and the logbook of a generational loop; a subclass
    gives :meth:`initialize`, :meth:`step` and :meth:`result` (and :meth:`can_step` when it
    may end before ``stop``).

    Args:
        evaluate: Sets ``fitness.values`` of each individual of a batch.
        mutate: One child of a parent (a new individual).
        stats: Logbook statistics over the individuals alive after a generation.
        on_generation: Called with the loop after each generation is recorded.

    Attributes:
        generation: ``t`` (-1 before :meth:`initialize`).
        logbook: One row per generation: ``gen``, ``nevals``, then the statistics.
    """

    def __init__(self, *, evaluate: Callable[[Sequence[Ind]], object],
                 mutate: Callable[[Ind], Ind], stats: tools.Statistics | None = None,
                 on_generation: Sequence[Callable[[Self], object]] = ()) -> None:
        self.evaluate = evaluate
        self.mutate = mutate
        self.stats = stats
        self.on_generation: list[Callable[[Any], object]] = list(on_generation)
        self.generation = -1
        self.logbook = tools.Logbook()
        self.logbook.header = ["gen", "nevals", *(stats.fields if stats else [])]

    def initialize(self, population: Sequence[Ind]) -> None:
        """Generation 0 from ``P_0``."""
        raise NotImplementedError

    def step(self) -> None:
        """One more generation."""
        raise NotImplementedError

    def result(self) -> LoopResult[Ind]:
        """The loop as it stands."""
        raise NotImplementedError

    def can_step(self) -> bool:
        """Whether a further generation is possible (default: always)."""
        return True

    def run(self, population: Sequence[Ind] = (), *, stop: Callable[[], bool] = lambda: False,
            generations: int | None = None) -> LoopResult[Ind]:
        """Initialize from ``population`` (unless generation 0 is done already, e.g. restored
        from a checkpoint), then step until ``stop()`` is true or generation ``generations``
        is done; both are checked at generation boundaries only.

        Args:
            population: ``P_0``.
            stop: The run's budget test (e.g. evaluations spent, a target found).
            generations: The last generation (None: until ``stop``).
        """
        if self.generation < 0:
            if not population:
                raise ValueError("an initial population is needed to start a run")
            self.initialize(population)
        while (self.can_step() and not stop()
               and (generations is None or self.generation < generations)):
            self.step()
        return self.result()

    def _record(self, nevals: int, alive: Sequence[Ind]) -> None:
        """The generation's logbook row (``nevals`` evaluated, statistics over ``alive``),
        then the hooks."""
        row: dict[str, Any] = {"gen": self.generation, "nevals": nevals}
        if self.stats is not None:
            row.update(self.stats.compile(alive) if alive else dict.fromkeys(self.stats.fields))
        self.logbook.record(**row)
        for hook in self.on_generation:
            hook(self)


__all__ = ["GenerationalLoop", "HasFitness", "Ind", "LoopResult"]
