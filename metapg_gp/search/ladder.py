"""Fidelity ladders: successive halving of the loss search's evaluations (docs/design.md
"Fidelity ladder"; ``metapg evolve --fidelity NAME``).

A ladder is Hyperband's successive halving (Li et al. 2017, "Hyperband: A Novel Bandit-Based
Approach to Hyperparameter Optimization") run asynchronously as ASHA does it (Li et al. 2020,
"A System for Massively Parallel Hyperparameter Tuning"): rung 0 is the paper's hurdle
(App. A), rung 1 the run's own evaluation (its budget, protocol and seeds S_train, hurdle
first), and each higher rung a costlier evaluation (more training episodes, more seeds, the
paper protocol's evaluation). A candidate is promoted from rung k to rung k + 1 when it ranks
in the top ``floor(|R_k| / eta)`` of the records R_k of rung k, by NSGA-II rank and crowding
distance among those records only (:func:`promotion_order`); the schedule is
:class:`~metapg_gp.search.halving.LadderEvolution`.

Scores of different rungs are never compared: the population is ranked rung by rung, the
highest rung first (:func:`stratified_select`, :func:`stratified_rank`), and the front is that
of the highest rung a usable candidate reached.

The ``pendulum`` ladder is chosen from the proxy measurement (``metapg bench proxy``,
``docs/results/proxy/README.md``): on Pendulum the quick and medium budgets tell the losses
that learn from those that do not without error (separation AUC 1.0) but do not order the
losses that learn (Spearman rho among them near or below 0), while the paper budget's own
single-seed scores do, weakly (retest rho ~0.37 among them). So its rung 1 is the paper budget
itself (protocol ``train200-eval2000``) on S_train after the paper hurdle, and its rung 2 the
same evaluation on 10 seeds, where seed noise is smaller (Spearman-Brown reliability ~0.85
against ~0.64 on 3 seeds). ``pendulum-quick`` (quick, medium on 5 seeds, paper on 10) is the
ladder for a run that must stay at the quick budget; ``cartpole``'s rungs are not measured.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from itertools import groupby
from typing import Any

from deap import tools

from metapg_gp.errors import ConfigError
from metapg_gp.registry import Registry
from metapg_gp.search.config import EvolutionConfig
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.nsga import sel_nsga2, sort_nondominated
from metapg_gp.search.tasks import EvalSpec

RUNG_LABEL = "rung"
"""The record ``extra`` entry that names the rung an evaluation was made at."""


@dataclass(frozen=True, kw_only=True)
class Rung:
    """One rung above rung 1: how its evaluations differ from the run's own.

    Args:
        budget: Budget name (:mod:`metapg_gp.scoring.budgets`).
        seeds: Number of training seeds: the first ones of S_train, continued past its
            largest seed (skipping S_valid and S_test) when S_train has fewer; None: S_train.
        protocol: Episode-length protocol (None: the budget's default for the env).
    """

    budget: str
    seeds: int | None = None
    protocol: str | None = None


@dataclass(frozen=True, kw_only=True)
class Ladder:
    """A named fidelity ladder (``--fidelity NAME``).

    Args:
        name: Registry name.
        eta: Reduction factor: the top ``1 / eta`` of a rung is promoted (ASHA's eta).
        rungs: The rungs above rung 1, cheapest first (rung 2, 3, ...).
        budget: The run budget rung 1 must be (the ladder is built on it).
        env: The env it is made for (None: any env).
        protocol: The protocol rung 1 must evaluate (None: any).
        description: One line for users.
    """

    name: str
    eta: int
    rungs: tuple[Rung, ...]
    budget: str = "quick"
    env: str | None = None
    protocol: str | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if self.eta < 2:
            raise ConfigError(f"ladder {self.name!r}: eta must be at least 2, got {self.eta}")
        if not self.rungs:
            raise ConfigError(f"ladder {self.name!r} needs at least one rung above rung 1")
        if any(r.seeds is not None and r.seeds < 1 for r in self.rungs):
            raise ConfigError(f"ladder {self.name!r}: a rung's seeds must be at least 1")

    @property
    def top(self) -> int:
        """The highest rung's number (rung 1 is the run's own evaluation)."""
        return len(self.rungs) + 1


_PENDULUM_PROTOCOL = "train200-eval2000"
LADDERS: Registry[Ladder] = Registry("fidelity ladder", {lad.name: lad for lad in (
    Ladder(name="pendulum", eta=3, env="pendulum", budget="paper", protocol=_PENDULUM_PROTOCOL,
           rungs=(Rung(budget="paper", seeds=10, protocol=_PENDULUM_PROTOCOL),),
           description="Chosen from the proxy measurement (docs/results/proxy): the paper "
                       "budget on S_train, then on 10 seeds (preset pendulum-ladder)."),
    Ladder(name="pendulum-quick", eta=3, env="pendulum", rungs=(
        Rung(budget="medium", seeds=5, protocol=_PENDULUM_PROTOCOL),
        Rung(budget="paper", seeds=10, protocol=_PENDULUM_PROTOCOL)),
        description="For runs at the quick budget; measured (docs/results/proxy): neither "
                    "quick nor medium orders the losses that learn, so promotion among them "
                    "is close to chance."),
    Ladder(name="cartpole", eta=3, env="cartpole", rungs=(
        Rung(budget="medium", seeds=5), Rung(budget="paper", seeds=10)),
        description="Provisional rungs: not measured by the proxy benchmark on Cartpole."),
)})


def register_ladder(ladder: Ladder, *, overwrite: bool = False) -> Ladder:
    """Add a ladder (``--fidelity NAME``); see :mod:`metapg_gp.plugins` for worker processes.

    Raises:
        ConfigError: the name is taken (and ``overwrite`` is False).
    """
    return LADDERS.register(ladder.name, ladder, overwrite=overwrite)


def get_ladder(name: str) -> Ladder:
    """A ladder by name.

    Raises:
        ConfigError: one line naming the bad name and the known ones.
    """
    return LADDERS.lookup(name)


def rung_seeds(n: int | None, config: EvolutionConfig) -> tuple[int, ...]:
    """The training seeds of a rung with ``n`` seeds (see :class:`Rung`)."""
    train = tuple(config.train_seeds)
    if n is None:
        return train
    if n <= len(train):
        return train[:n]
    taken = set(train) | set(config.validation_seeds) | set(config.test_seeds)
    out, s = list(train), max(train) + 1
    while len(out) < n:
        if s not in taken:
            out.append(s)
        s += 1
    return tuple(out)


class RungSpecs:
    """The evaluation spec of each rung of ``ladder`` for the run ``config``.

    Rung 1 is the run's own spec (``config.eval_spec()``: its cache key is that of a
    single-fidelity run, so ``--cache-from`` a quick run answers it); higher rungs run no
    hurdle (their candidates passed it). Every record stored for a rung carries
    ``extra["rung"]``; the rung of a key is read from the key itself (:meth:`rung_of`).

    Args:
        config: The run config (``fidelity`` names the ladder unless ``ladder`` is given).
        ladder: The ladder (default: ``get_ladder(config.fidelity)``).

    Raises:
        ConfigError: unknown ladder, budget or protocol; a ladder made for another env or
            budget; two rungs that evaluate the same way.
    """

    def __init__(self, config: EvolutionConfig, ladder: Ladder | None = None) -> None:
        from metapg_gp.scoring.budgets import get_budget

        if ladder is None:
            if config.fidelity is None:
                raise ConfigError("the run has no fidelity ladder")
            ladder = get_ladder(config.fidelity)
        self.ladder = ladder
        where = f"fidelity ladder {ladder.name!r}"
        if ladder.env is not None and ladder.env != config.env:
            raise ConfigError(f"{where} is made for env {ladder.env!r}, not {config.env!r}")
        if ladder.budget != config.budget:
            raise ConfigError(f"{where} starts from budget {ladder.budget!r}; the run's budget "
                              f"is {config.budget!r}")
        own = get_budget(config.budget).spec(config.env, protocol=config.protocol).protocol
        if ladder.protocol is not None and own != ladder.protocol:
            raise ConfigError(f"{where} starts from protocol {ladder.protocol!r}; the run's "
                              f"protocol is {own!r} (--protocol {ladder.protocol})")
        unstable = [n for n in config.objective_names if n.startswith("instability")]
        if unstable:
            raise ConfigError(f"{where}: objective {unstable[0]!r} needs the warm start's "
                              "spread at every rung; use score objectives such as f_perf_adj")
        base = config.eval_spec()
        specs = [replace(base, labels={RUNG_LABEL: 1})]
        for k, rung in enumerate(ladder.rungs, start=2):
            protocol = get_budget(rung.budget).spec(config.env, protocol=rung.protocol).protocol
            specs.append(replace(base, budget=rung.budget, seeds=rung_seeds(rung.seeds, config),
                                 options={**base.options, "hurdle": False, "protocol": protocol},
                                 labels={RUNG_LABEL: k}))
        self.specs = tuple(specs)
        self._tails = [s.key("") for s in specs]
        if len(set(self._tails)) < len(self._tails):
            raise ConfigError(f"{where}: two rungs evaluate the same way (same budget, "
                              "protocol and seeds)")

    @property
    def top(self) -> int:
        return len(self.specs)

    def spec(self, rung: int) -> EvalSpec:
        """The spec of rung ``rung`` (1..top)."""
        return self.specs[rung - 1]

    def rung_of(self, key: str) -> int:
        """The rung of an evaluation key of this run (0: an ``invalid:`` key, rejected
        before training; a key of no rung counts as rung 1, the run's own)."""
        for k in range(self.top, 0, -1):
            tail = self._tails[k - 1]
            if key.endswith(tail) and "|" not in key[:-len(tail)]:
                return k
        return 0 if key.startswith("invalid:") else 1

    def key(self, digest: str, rung: int) -> str:
        """The evaluation key of fingerprint ``digest`` at ``rung``."""
        return self.spec(rung).key(digest)


def digest_of(key: str) -> str:
    """The candidate a key belongs to: its fingerprint (rung-independent)."""
    return key_fingerprint(key)


# ---------------------------------------------------------------------------- ranking
def promotion_order(entries: Sequence[Any], n: int) -> list[int]:
    """The first ``n`` positions of ``entries`` (objects with a DEAP ``fitness``) in NSGA-II
    order: front index, then larger crowding distance within the front (Deb et al. 2002),
    then earlier position. Fronts are sorted with ``tools.sortLogNondominated`` (Fortin et
    al. 2013), fast on the thousands of records of a low rung.

    Args:
        entries: The records of one rung (R_k), in the order they joined it.
        n: How many to return (``floor(|R_k| / eta)``).
    """
    if n <= 0 or not entries:
        return []
    position = {id(e): i for i, e in enumerate(entries)}
    fronts = tools.sortLogNondominated(list(entries), min(n, len(entries)))
    out: list[int] = []
    for front in fronts:
        tools.emo.assignCrowdingDist(front)
        out += sorted((position[id(e)] for e in front),
                      key=lambda i: (-entries[i].fitness.crowding_dist, i))
        if len(out) >= n:
            break
    return out[:n]


def top_count(size: int, eta: int) -> int:
    """``floor(size / eta)``: how many records of a rung of ``size`` may be promoted (ASHA)."""
    return math.floor(size / eta)


def _strata(individuals: Sequence[Any], rung: Callable[[Any], int]) -> list[list[Any]]:
    """``individuals`` grouped by rung, the highest first, each in the given order."""
    ordered = sorted(individuals, key=lambda ind: -rung(ind))  # stable: order kept
    return [list(g) for _, g in groupby(ordered, key=rung)]


def stratified_rank(individuals: Sequence[Any], rung: Callable[[Any], int]) -> None:
    """Set ``fitness.rank`` and ``fitness.crowding_dist`` rung by rung: the fronts of the
    highest rung get ranks 0, 1, ..., those of the next rung continue after them. A
    tournament on (rank, crowding) then prefers the higher rung (a candidate that survived
    more halving) and compares scores only within one rung.

    Args:
        individuals: Individuals with a valid fitness.
        rung: Each one's highest rung.
    """
    offset = 0
    for stratum in _strata(individuals, rung):
        fronts = sort_nondominated(stratum, len(stratum))
        for i, front in enumerate(fronts):
            tools.emo.assignCrowdingDist(front)
            for ind in front:
                ind.fitness.rank = offset + i
        offset += len(fronts)


def stratified_select(pool: Sequence[Any], k: int, rung: Callable[[Any], int]) -> list[Any]:
    """Environmental selection without comparing rungs: keep whole rungs, the highest
    first, while they fit in ``k``; the rung that does not fit is cut by ``selNSGA2``
    among its own members (ranks set by :func:`stratified_rank`).

    Args:
        pool: R = P ∪ Q.
        k: The population size.
        rung: Each individual's highest rung.
    """
    chosen: list[Any] = []
    for stratum in _strata(pool, rung):
        room = k - len(chosen)
        if room <= 0:
            break
        chosen += stratum if len(stratum) <= room else sel_nsga2(stratum, room)
    stratified_rank(chosen, rung)
    return chosen


def describe_ladders() -> str:
    """One line per registered ladder (its rungs above rung 1)."""
    lines = []
    for lad in LADDERS.values():
        rungs = "; ".join(f"rung {k}: {r.budget}, {r.seeds or 'S_train'} seeds"
                          + (f", {r.protocol}" if r.protocol else "")
                          for k, r in enumerate(lad.rungs, start=2))
        start = lad.budget + (f", protocol {lad.protocol}" if lad.protocol else "")
        lines.append(f"{lad.name} (eta {lad.eta}, env {lad.env or 'any'}, from budget "
                     f"{start}): {rungs}. {lad.description}")
    return "\n".join(lines)


__all__ = ["LADDERS", "RUNG_LABEL", "Ladder", "Rung", "RungSpecs", "describe_ladders",
           "digest_of", "get_ladder", "promotion_order", "register_ladder", "rung_seeds",
           "stratified_rank", "stratified_select", "top_count"]
