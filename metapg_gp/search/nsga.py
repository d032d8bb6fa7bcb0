"""NSGA-II parts of Algorithm 1 on DEAP (paper App. B, "Encoding multiple objectives").

``RankAndSelect`` is ``tools.selNSGA2``; ``Offspring`` is a binary tournament on (rank,
crowding distance) followed by mutation only (App. B, "Mutation"). Fitness values are always
finite: a failed evaluation gets :func:`metapg_gp.scoring.records.failure_score` on every
maximized objective, so non-finite numbers never reach ``selNSGA2``.

:func:`sort_nondominated` and :func:`sel_nsga2` return exactly what DEAP's
``tools.sortNondominated`` and ``tools.selNSGA2`` return, the same individuals in the same
order (so a run's draws do not change), with the dominance relation computed as one numpy
array instead of ``Fitness.dominates`` called pair by pair: DEAP's sort is O(M N^2) Python
calls, 1.6 s per selection at the paper's population of 1,000 (``benchmarks/bench_nsga.py``).
The crowding distance is DEAP's ``assignCrowdingDist``.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from dataclasses import replace
from itertools import chain
from operator import attrgetter
from typing import Any

import numpy as np
from deap import base, creator, tools

from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.fitness import instability
from metapg_gp.scoring.records import EvalResult, failure_score, finite_scores

WORST_MINIMIZED = 1e15  # above any instability sigma / sigma_WS (fitness.instability caps at 1e12x)
HV_REFERENCE_MAXIMIZED = 0.0   # a loss that scores 0 (normalized) on a maximized objective
HV_REFERENCE_MINIMIZED = 10.0  # 10x the warm start's spread on a minimized instability


def hypervolume(values: Sequence[Sequence[float]], weights: Sequence[float],
                reference: Sequence[float] | None = None) -> float:
    """Hypervolume of a set of fitness values (DEAP's ``benchmarks.tools.hypervolume``).

    The region dominated by the points and bounded by the reference point: by default 0 on
    every maximized objective (a loss with zero normalized score; failures, at
    :func:`failure_score`, add nothing) and :data:`HV_REFERENCE_MINIMIZED` on minimized ones.
    Points that do not strictly dominate the reference add nothing.

    Args:
        values: Fitness values, one tuple per point.
        weights: +1 (maximize) or -1 (minimize) per objective.
        reference: The reference point in the objectives' own units.
    """
    from deap.benchmarks.tools import hypervolume as deap_hypervolume

    ref = list(reference) if reference is not None else [
        HV_REFERENCE_MAXIMIZED if w > 0 else HV_REFERENCE_MINIMIZED for w in weights]
    wref = [-w * r for w, r in zip(weights, ref, strict=True)]  # DEAP minimizes -wvalues
    front = [_Point([w * v for w, v in zip(weights, p, strict=True)]) for p in values]
    front = [f for f in front if all(-x < r for x, r in zip(f.fitness.wvalues, wref,
                                                            strict=True))]
    if not front:
        return 0.0
    return float(deap_hypervolume(front, ref=wref))


class _Point:
    """The part of a DEAP individual ``benchmarks.tools.hypervolume`` reads."""

    def __init__(self, wvalues: Sequence[float]) -> None:
        self.fitness = type("F", (), {"wvalues": tuple(wvalues)})()


def objective_values(record: EvalResult,
                     objectives: Sequence[tuple[str, float]]) -> tuple[float, ...]:
    """Finite fitness values of a record: the worst value on every objective unless the record
    is OK and all objective scores are finite (non-finite numbers never reach selNSGA2).

    The worst maximized value is :func:`failure_score` (below every attainable score), the
    worst minimized value :data:`WORST_MINIMIZED`.

    Args:
        record: An :class:`EvalResult`.
        objectives: (score name, weight) pairs (App. B, "Encoding multiple objectives").
    """
    names = [n for n, _ in objectives]
    if finite_scores(record, names):
        return tuple(float(record.scores[n]) for n in names)
    return tuple(failure_score(record.kappa) if w > 0 else WORST_MINIMIZED
                 for _, w in objectives)


def with_instability(record: EvalResult, reference: EvalResult | None) -> EvalResult:
    """``record`` with ``instability_perf``/``instability_gen`` = sigma / sigma_WS added when
    missing, the spread of each score over seeds relative to the warm start's on the same seeds
    (App. D tables; the stability the paper encodes implicitly).

    Args:
        record: A record of one phase.
        reference: The warm start's record of the same phase, env and seeds.
    """
    if record.status.failed or reference is None or reference.status.failed:
        return record
    add = {}
    for name in ("perf", "gen"):
        ref_std, xs = reference.scores.get(f"f_{name}_std"), record.per_seed.get(f"f_{name}")
        if f"instability_{name}" not in record.scores and xs and isinstance(ref_std, float):
            add[f"instability_{name}"] = instability(xs, ref_std)
    return replace(record, scores={**record.scores, **add}) if add else record


def deap_classes(weights: Sequence[float], base_class: type = LossGraph) -> type:
    """The creator individual class for ``weights`` (created once, under unique names).

    Args:
        weights: Fitness weights, one per objective (+1 maximize, -1 minimize).
        base_class: What the individual is (a :class:`LossGraph`; ``list`` for tests).
    """
    tag = "_".join(f"{w:g}".replace("-", "m").replace(".", "p") for w in weights)
    suffix = f"{base_class.__name__}_{tag}"
    fit, ind = f"MetaPGFitness_{tag}", f"MetaPGIndividual_{suffix}"
    if not hasattr(creator, fit):
        creator.create(fit, base.Fitness, weights=tuple(weights))
    if not hasattr(creator, ind):
        creator.create(ind, base_class, fitness=getattr(creator, fit))
    return getattr(creator, ind)


# ---------------------------------------------------------------------------- NSGA-II parts
def sort_nondominated(individuals: Sequence[Any], k: int,
                      first_front_only: bool = False) -> list[list[Any]]:
    """DEAP's ``tools.sortNondominated`` (Deb et al. 2002), the same fronts in the same order.

    Individuals with equal ``wvalues`` are one point (in input order within it), as DEAP groups
    them by ``Fitness`` equality. ``a`` dominates ``b`` when it is worse on no weighted value
    and better on one (``Fitness.dominates``, so a NaN compares as neither). DEAP's order:
    the first front in the points' first-appearance order; a later front in the order its
    points lose their last dominator while the front before it is walked, i.e. by the position
    of that dominator in the front before, then by first appearance.

    Args:
        individuals: With valid fitness.
        k: Sort fronts until at least ``min(k, len(individuals))`` individuals are in one.
        first_front_only: Only the first front.
    """
    if k == 0:
        return []
    groups: dict[tuple[float, ...], list[Any]] = {}
    for ind in individuals:
        groups.setdefault(tuple(ind.fitness.wvalues), []).append(ind)
    members = list(groups.values())
    if not members:
        return [[]]
    w = np.array(list(groups), dtype=float)
    worse = np.zeros((len(w), len(w)), dtype=bool)    # worse[i, j]: i < j on some value
    better = np.zeros_like(worse)
    for col in w.T:
        worse |= col[:, None] < col[None, :]
        better |= col[:, None] > col[None, :]
    dominates = better & ~worse
    dominators = dominates.sum(axis=0)
    front = np.flatnonzero(dominators == 0)
    fronts = [front]
    if not first_front_only:
        sizes = np.array([len(m) for m in members])
        placed, wanted = int(sizes[front].sum()), min(len(individuals), k)
        while placed < wanted:
            beaten = dominates[front]                       # rows: the front, in its order
            dominators = dominators - beaten.sum(axis=0)
            nxt = np.flatnonzero(beaten.any(axis=0) & (dominators == 0))
            last = len(front) - 1 - np.argmax(beaten[::-1, nxt], axis=0)
            front = nxt[np.lexsort((nxt, last))]
            fronts.append(front)
            placed += int(sizes[front].sum())
    return [[ind for i in f for ind in members[i]] for f in fronts]


def sel_nsga2(individuals: Sequence[Any], k: int) -> list[Any]:
    """DEAP's ``tools.selNSGA2``: whole fronts of :func:`sort_nondominated` while they fit,
    the last one cut by DEAP's crowding distance (larger first, stable); the same individuals
    in the same order, each front's ``fitness.crowding_dist`` set.

    Args:
        individuals: With valid fitness.
        k: How many to keep.
    """
    return _select(sort_nondominated(individuals, k), k)


def _select(fronts: list[list[Any]], k: int) -> list[Any]:
    for front in fronts:
        tools.emo.assignCrowdingDist(front)
    chosen = list(chain(*fronts[:-1]))
    if k > len(chosen):
        last = sorted(fronts[-1], key=attrgetter("fitness.crowding_dist"), reverse=True)
        chosen.extend(last[:k - len(chosen)])
    return chosen


def assign_rank_crowding(individuals: Sequence[Any]) -> None:
    """Set ``fitness.rank`` (front index) and ``fitness.crowding_dist`` (Deb et al. 2002)."""
    for rank, front in enumerate(sort_nondominated(individuals, len(individuals))):
        tools.emo.assignCrowdingDist(front)
        for ind in front:
            ind.fitness.rank = rank


def rank_and_select(individuals: Sequence[Any], k: int) -> list[Any]:
    """RankAndSelect (Alg. 1): ``tools.selNSGA2`` (:func:`sel_nsga2`), and each kept
    individual's ``fitness.rank``, the index of its front in R, which the tournament needs
    (a kept individual's rank in R equals its rank among the kept: every individual of a
    front after the first is dominated by one of the front before, which is kept whole).

    Args:
        individuals: R = P ∪ Q with valid fitness.
        k: How many to keep (the population size; App. B steps 1-3).
    """
    fronts = sort_nondominated(list(individuals), k)
    for rank, front in enumerate(fronts):
        for ind in front:
            ind.fitness.rank = rank
    return _select(fronts, k)


def binary_tournament(individuals: Sequence[Any], k: int, rng: random.Random) -> list[Any]:
    """``k`` binary tournaments on (lower rank, then larger crowding distance; ties: coin).

    Any ``k`` works (``tools.selTournamentDCD`` needs a multiple of 4); draws come from
    ``rng`` only, so a run is reproducible.

    Args:
        individuals: A population with ``fitness.rank`` and ``fitness.crowding_dist``.
        k: Number of parents.
        rng: The run's random source.
    """
    chosen = []
    for _ in range(k):
        a, b = rng.sample(list(individuals), 2) if len(individuals) > 1 else 2 * [individuals[0]]
        fa, fb = a.fitness, b.fitness
        if fa.rank != fb.rank:
            chosen.append(a if fa.rank < fb.rank else b)
        elif fa.crowding_dist != fb.crowding_dist:
            chosen.append(a if fa.crowding_dist > fb.crowding_dist else b)
        else:
            chosen.append(a if rng.random() < 0.5 else b)
    return chosen


def tournament(individuals: Sequence[Any], k: int, rng: random.Random, size: int = 2
               ) -> list[Any]:
    """``k`` crowded-comparison tournaments of ``size`` (Deb et al. 2002: lower rank, then
    larger crowding distance); ``size`` 2 is :func:`binary_tournament`, draw for draw.

    Args:
        individuals: A population with ``fitness.rank`` and ``fitness.crowding_dist``.
        k: Number of parents.
        rng: The run's random source.
        size: Entrants per tournament (drawn without replacement; capped at the population).
    """
    if size == 2:
        return binary_tournament(individuals, k, rng)
    if size < 1:
        raise ValueError(f"tournament size must be at least 1, got {size}")
    pool = list(individuals)
    chosen = []
    for _ in range(k):
        entrants = rng.sample(pool, min(size, len(pool)))
        best = min((e.fitness.rank, -e.fitness.crowding_dist) for e in entrants)
        ties = [e for e in entrants if (e.fitness.rank, -e.fitness.crowding_dist) == best]
        chosen.append(ties[0] if len(ties) == 1 else rng.choice(ties))
    return chosen


def make_statistics(objectives: Sequence[tuple[str, float]]) -> tools.Statistics:
    """Per-objective best and mean over the living individuals (logbook columns)."""
    stats = tools.Statistics(key=lambda ind: ind.fitness.values)
    for i, (name, w) in enumerate(objectives):
        best: Callable[..., float] = max if w > 0 else min
        stats.register(f"best_{name}", lambda vs, i=i, best=best: round(best(v[i] for v in vs), 6))
        stats.register(f"mean_{name}", lambda vs, i=i: round(sum(v[i] for v in vs) / len(vs), 6))
    return stats
