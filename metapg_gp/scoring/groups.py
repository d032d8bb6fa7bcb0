"""Seed groups: one cell's seeds trained as several lockstep groups, read as one record.

A 10-seed row of the paper protocol is 2-3 CPU-hours in one lockstep process (5 on a slower
host), longer than a working session of a 2-core machine and beyond what one core can finish
while the other is busy. Trained as K groups of consecutive seeds, each group is its own
evaluation (its own cache key, so a finished group is kept when the run is killed) and the
groups run in parallel on the backend's workers; :func:`plan_groups` reuses the groups a run
already stored (of any size) and cuts the rest; :func:`merge_seed_groups` makes the row's
record from theirs: per-seed scores side by side, the scores of Eq. 1-3 recomputed over all
seeds (:func:`~metapg_gp.scoring.fitness.summarize`), per-config returns, curves and
diagnostics joined seed by seed, CPU and wall time summed.

What changes: nothing in what each seed computes (every seed has its own environment, replay
buffer, networks and random streams, :mod:`metapg_gp.train.lockstep`), but the batched
matrix products run over another number of seeds, so a seed's floating-point rounding, and,
through training's chaos, its run, differ from the same seed trained among all of them (as
they do across thread counts). A grouped record says so in ``extra["seed_groups"]``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from metapg_gp.errors import ConfigError
from metapg_gp.scoring import fitness
from metapg_gp.scoring.records import EvalResult


def split_seeds(seeds: Sequence[int], groups: int) -> list[tuple[int, ...]]:
    """``seeds`` as ``groups`` runs of consecutive seeds, as equal as possible (the first
    ones longer), never empty: ``split_seeds(range(10), 4)`` has sizes 3, 3, 2, 2.

    Raises:
        ConfigError: when ``groups`` is below 1 or above the number of seeds.
    """
    seeds = tuple(int(s) for s in seeds)
    if not 1 <= groups <= len(seeds):
        raise ConfigError(f"--seed-groups must be between 1 and the number of seeds "
                          f"({len(seeds)}), got {groups}")
    size, more = divmod(len(seeds), groups)
    out, at = [], 0
    for k in range(groups):
        n = size + (k < more)
        out.append(seeds[at:at + n])
        at += n
    return out


def plan_groups(seeds: Sequence[int], groups: int,
                stored: Callable[[tuple[int, ...]], bool]) -> list[tuple[tuple[int, ...], bool]]:
    """The groups that make up a row of ``seeds``: runs of consecutive seeds in order, each
    with whether it is ``stored`` already (then it is reused, whatever its size) or still to
    train. From the left, the longest stored run starting at a seed is taken; the seeds no
    stored run covers are cut where :func:`split_seeds` ``(seeds, groups)`` would cut them. So
    a row stored whole is one stored group, a fresh row is ``split_seeds``' groups, and a row
    begun with one group size can be finished with another (a session picks the size that
    fits its time): ``plan_groups(range(4), 2, stored=lambda g: g == (0,))`` is
    ``[((0,), True), ((1,), False), ((2, 3), False)]``.
    """
    seeds = tuple(int(s) for s in seeds)
    ends, at = set(), 0
    for g in split_seeds(seeds, groups):
        at += len(g)
        ends.add(at)
    out: list[tuple[tuple[int, ...], bool]] = []
    start: int | None = None  # first seed of the uncovered run being collected

    def cut(a: int, b: int) -> None:
        for k in range(a + 1, b + 1):
            if k in ends or k == b:
                out.append((seeds[a:k], False))
                a = k

    i, n = 0, len(seeds)
    while i < n:
        j = next((j for j in range(n, i, -1) if stored(seeds[i:j])), None)
        if j is None:
            start = i if start is None else start
            i += 1
            continue
        if start is not None:
            cut(start, i)
            start = None
        out.append((seeds[i:j], True))
        i = j
    if start is not None:
        cut(start, n)
    return out


def merge_seed_groups(records: Sequence[EvalResult], kappa: float) -> EvalResult:
    """The record of all seeds of ``records`` (one per group, in seed order; see the module
    docstring). A failed group makes the whole record that failure, naming the group."""
    if not records:
        raise ValueError("merge_seed_groups needs at least one record")
    first = records[0]
    seeds = [s for r in records for s in r.seeds]
    groups = [list(r.seeds) for r in records]
    wall = float(sum(r.wall_time for r in records))
    common: dict[str, Any] = {"env": first.env, "budget": first.budget, "kappa": kappa,
                              "protocol": first.protocol, "seeds": seeds}
    for r in records:
        if r.status.failed:
            return EvalResult.failure(r.status, f"seed group {list(r.seeds)}: {r.error}",
                                      fingerprint=r.fingerprint, wall_time=wall,
                                      extra={"seed_groups": groups}, **common)
    per_seed = {m: [float(x) for r in records for x in r.per_seed[m]]
                for m in first.per_seed}
    extra: dict[str, Any] = {k: v for k, v in first.extra.items()
                             if k not in ("busy", "resumed_at_step", "checkpoint_off")}
    extra["seed_groups"] = groups
    for key in ("cpu_s", "train_wall_time_s"):
        if all(key in r.extra for r in records):
            extra[key] = float(sum(r.extra[key] for r in records))
    if all("curves" in r.extra for r in records):
        extra["curves"] = [c for r in records for c in r.extra["curves"]]
    if all("per_config" in r.extra for r in records):
        extra["per_config"] = _join_per_config([r.extra["per_config"] for r in records])
    if all(r.extra.get("diagnostics") for r in records):
        d0 = first.extra["diagnostics"]
        extra["diagnostics"] = {"updates": d0["updates"], **{
            k: [x for r in records for x in r.extra["diagnostics"][k]]
            for k in d0 if k != "updates"}}
    resumed = [r.extra.get("resumed_at_step") for r in records]
    if any(x is not None for x in resumed):
        extra["resumed_at_step"] = resumed
    scores = fitness.summarize(per_seed["f_perf"], per_seed["f_gen"], kappa=kappa)
    return EvalResult(fingerprint=first.fingerprint, status=first.status, scores=scores,
                      per_seed=per_seed, wall_time=wall, extra=extra, **common)


def _join_per_config(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per-config returns of the groups joined seed by seed; mean and std over all seeds."""
    out = {}
    for param, first in parts[0].items():
        per_seed = [row for p in parts for row in p[param]["per_seed"]]
        arr = np.asarray(per_seed, dtype=np.float64)
        out[param] = {"values": first["values"], "mean": arr.mean(axis=0).tolist(),
                      "std": arr.std(axis=0).tolist(), "per_seed": per_seed}
    return out
