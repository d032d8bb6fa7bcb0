"""The paper's fitness arithmetic (Sec. 3.2, Eq. 1-3; App. C for several parameters).

Inputs are normalized episode returns G_n in [0, 1]. For one seed, f_perf is the mean over the
training config's evaluation episodes (Eq. 1) and f_gen the mean over the generalization set
(Eq. 2); with several perturbation parameters f_gen averages each parameter's sweep first and
then across parameters (App. C). Across seeds, the stability-adjusted score is
mean - kappa * std (Eq. 3, population std). Instability is sigma / sigma_WS, the spread of a
score relative to the warm start's on the same seeds (App. D tables).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def f_perf(train_returns: np.ndarray) -> np.ndarray:
    """Eq. 1 per seed: ``[..., episodes]`` normalized returns on E_train -> ``[...]``."""
    return np.asarray(train_returns, dtype=np.float64).mean(axis=-1)


def f_gen(returns_by_param: Mapping[str, np.ndarray]) -> np.ndarray:
    """Eq. 2 per seed, averaged per parameter then across parameters (App. C).

    Args:
        returns_by_param: For each parameter, normalized returns ``[..., n_values, episodes]``
            of its sweep (the other parameters at their training values).
    """
    per_param = [np.asarray(r, dtype=np.float64).mean(axis=(-2, -1))
                 for r in returns_by_param.values()]
    return np.mean(per_param, axis=0)


def stability_adjusted(per_seed: Sequence[float] | np.ndarray, kappa: float = 1.0) -> float:
    """Eq. 3: ``mean - kappa * std`` over seeds (population std; 0 spread for one seed)."""
    x = np.asarray(per_seed, dtype=np.float64)
    return float(x.mean() - kappa * x.std())


def instability(per_seed: Sequence[float] | np.ndarray, reference_std: float) -> float:
    """sigma / sigma_WS; ``inf`` is avoided: a zero reference spread gives ``sigma / 1e-12``."""
    return float(np.asarray(per_seed, dtype=np.float64).std() / max(reference_std, 1e-12))


SCORE_NAMES = ("f_perf", "f_gen", "f_perf_std", "f_gen_std", "f_perf_adj", "f_gen_adj",
               "instability_perf", "instability_gen")
"""Every score :func:`summarize` can give: the objectives a search may name."""


def summarize(perf: Sequence[float] | np.ndarray, gen: Sequence[float] | np.ndarray, *,
              kappa: float = 1.0,
              reference_std: tuple[float, float] | None = None) -> dict[str, float]:
    """All scores of one evaluation from per-seed f_perf and f_gen.

    Returns:
        ``f_perf``, ``f_gen`` (means), ``f_perf_std``, ``f_gen_std``, ``f_perf_adj``,
        ``f_gen_adj`` and, with ``reference_std`` (the warm start's stds), ``instability_perf``
        and ``instability_gen``.
    """
    p, g = np.asarray(perf, dtype=np.float64), np.asarray(gen, dtype=np.float64)
    out = {"f_perf": float(p.mean()), "f_gen": float(g.mean()),
           "f_perf_std": float(p.std()), "f_gen_std": float(g.std()),
           "f_perf_adj": stability_adjusted(p, kappa), "f_gen_adj": stability_adjusted(g, kappa)}
    if reference_std is not None:
        out["instability_perf"] = instability(p, reference_std[0])
        out["instability_gen"] = instability(g, reference_std[1])
    return out
