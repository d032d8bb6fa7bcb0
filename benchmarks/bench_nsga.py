"""NSGA-II selection: the library's array sort against DEAP's own, on the same individuals.

# what is measured
For each population size ``mu``, ``R = P ∪ Q`` of ``2 mu`` individuals with two maximized
objectives: a share ``--copies`` of them repeat an earlier individual's values (clones, as a
search without de-duplication makes), the rest uniform on [0, 1]. Timed, best of ``--repeats``
in CPU seconds of this process:

- ``deap``: what RankAndSelect cost with DEAP's parts (``tools.selNSGA2(R, mu)``, then
  ``tools.sortNondominated`` of the kept for their ranks);
- ``ours``: :func:`metapg_gp.search.nsga.rank_and_select` (one array sort, DEAP's crowding).

Both must keep the same individuals in the same order with the same crowding distances and
ranks (checked on every size; the run stops otherwise), so the ratio is the speed-up of the
same selection. The asynchronous schedule selects once per finished evaluation, so at the
paper's population of 1,000 this is its driver's cost per result.

Run: ``python benchmarks/bench_nsga.py`` (or ``metapg bench nsga``).
"""

from __future__ import annotations

import dataclasses
import functools
import random
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from benchmarks.settings import command, parse_settings


@dataclasses.dataclass
class Args:
    """Benchmark settings."""

    populations: tuple[int, ...] = (24, 100, 1000)
    """population sizes mu (R holds 2 mu individuals)"""
    copies: float = 0.3
    """share of R that repeats an earlier individual's objective values"""
    repeats: int = 5
    """timed repeats per size and method (the best is reported)"""
    seed: int = 0
    """seeds the objective values"""


def population(mu: int, copies: float, rng: random.Random) -> list[Any]:
    """``2 mu`` individuals with two maximized objectives, a share ``copies`` of clones."""
    from metapg_gp.search.nsga import deap_classes

    ind_cls = deap_classes([1.0, 1.0], base_class=list)
    out: list[Any] = []
    for i in range(2 * mu):
        ind = ind_cls([i])
        ind.fitness.values = (out[rng.randrange(i)].fitness.values
                              if i and rng.random() < copies else (rng.random(), rng.random()))
        out.append(ind)
    return out


def deap_rank_and_select(individuals: Sequence[Any], k: int) -> list[Any]:
    """RankAndSelect made of DEAP's parts (what the library ran before its array sort)."""
    from deap import tools

    chosen = tools.selNSGA2(list(individuals), k)
    for rank, front in enumerate(tools.sortNondominated(chosen, len(chosen))):
        for ind in front:
            ind.fitness.rank = rank
    return chosen


def best_cpu_s(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """The smallest CPU time of ``repeats`` calls, and the last call's result."""
    best, out = float("inf"), None
    for _ in range(repeats):
        start = time.process_time()
        out = fn()
        best = min(best, time.process_time() - start)
    return best, out


def signature(chosen: Sequence[Any]) -> list[tuple[int, float, int]]:
    """What both selections must agree on: who, in which order, crowding, rank."""
    return [(ind[0], ind.fitness.crowding_dist, ind.fitness.rank) for ind in chosen]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print its table."""
    from metapg_gp.search.nsga import rank_and_select

    a = parse_settings(Args, argv, __doc__)
    print(f"command: {command('bench_nsga', a)}")
    print(f"RankAndSelect on R = 2 mu individuals, 2 objectives, {a.copies:.0%} clones; "
          f"CPU ms, best of {a.repeats}")
    print(f"{'mu':>6} {'|R|':>6} {'deap ms':>10} {'ours ms':>10} {'deap / ours':>12}")
    rng = random.Random(a.seed)
    for mu in a.populations:
        pool = population(mu, a.copies, rng)
        t_deap, theirs = best_cpu_s(functools.partial(deap_rank_and_select, pool, mu),
                                    a.repeats)
        expected = signature(theirs)
        t_ours, ours = best_cpu_s(functools.partial(rank_and_select, pool, mu), a.repeats)
        if signature(ours) != expected:
            print(f"mu {mu}: the selections differ", file=sys.stderr)
            return 1
        print(f"{mu:>6} {len(pool):>6} {1e3 * t_deap:>10.2f} {1e3 * t_ours:>10.2f} "
              f"{t_deap / max(t_ours, 1e-9):>11.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
