"""Two baselines of the loss search, as generational schedules of the run loop
(``EvolutionConfig.schedule``): what NSGA-II's selection must beat.

``random`` (:class:`RandomSearch`): each generation is ``population`` independent mutants of
the padded warm start, with no selection; the front is the best of everything tried.

``regularized`` (:class:`RegularizedEvolution`): aging evolution (Real et al. 2019,
"Regularized evolution for image classifier architecture search"; the search of Co-Reyes et
al. 2021, "Evolving reinforcement learning algorithms"): each parent is the best of
``sample`` members drawn from the living population, a child is its mutant, and the
oldest members die as the children join, so no member lives longer than two generations
however good it is. The tournament's score is the weighted sum of the objectives (the loss
problem has two; Co-Reyes et al. had one).

Both keep Algorithm 1's generation 0 (the warm start, padded copies, their mutants), its
cache, its budget and its front, so a run of either is stored, resumed, validated and
compared exactly as an NSGA-II run (``benchmarks/bench_search.py --part methods``).
"""

from __future__ import annotations

from typing import Any

from metapg_gp.genome.sampling import pad
from metapg_gp.search.evolve import Evolution
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.loop import as_individual


class RandomSearch(Evolution):
    """Independent mutants of the padded warm start every generation; no selection."""

    def step(self) -> None:
        from metapg_gp.zoo import get_loss

        self.generation += 1
        self._known_digests = set()
        warm = get_loss(self.config.warm_start)
        self.offspring = [self._mutate(as_individual(self.Individual,
                                                     pad(warm, self.rng, self.config.max_size)))
                          for _ in range(self.config.population)]
        self.evaluate(self.offspring)
        self._end_generation()


class RegularizedEvolution(Evolution):
    """Aging evolution: tournaments of ``config.sample`` on the weighted sum of the
    objectives; the children replace the oldest members."""

    def _score(self, ind: Any) -> float:
        return sum(w * v for (_, w), v in zip(self.config.objectives, ind.fitness.values,
                                              strict=True))

    def step(self) -> None:
        self.generation += 1
        ageing = self.population + self.offspring  # oldest first
        self._known_digests = {key_fingerprint(ind.key) for ind in ageing}
        size = min(self.config.sample, len(ageing))
        parents = [max(self.rng.sample(ageing, size), key=self._score)
                   for _ in range(self.config.population)]
        children = [self._mutate(p) for p in parents]
        self.evaluate(children)
        self.population = ageing[len(children):]
        self.offspring = children
        self._end_generation()


__all__ = ["RandomSearch", "RegularizedEvolution"]
