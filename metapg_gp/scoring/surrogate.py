"""A cheap deterministic stand-in for ``evaluate`` (tests and smoke runs; not the paper's fitness).

Same signature and record as :func:`metapg_gp.scoring.evaluate.evaluate`, computed in milliseconds
from the graph's fingerprint gradients (paper App. B, "Hashing") instead of RL training:
scores rise with the alignment of the critic and policy gradients with SAC's, and the norm
of the policy gradient trades performance against generalization, so a front appears. The
per-seed spread is a deterministic function of (fingerprint, seed). Some graphs fail by rule,
to exercise the failure paths of the driver:

- an active ``sin``/``cos``/``tan`` node: status ``error``;
- an active ``exp`` node, or a fingerprint ending in ``0`` or ``1`` (one graph in eight):
  status ``ok`` but a NaN ``f_gen`` (breaks the record contract on purpose: non-finite numbers
  must never reach selection);
- a first-seed performance below :data:`HURDLE_THRESHOLD` with ``hurdle``: ``hurdle_failed``.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Sequence
from functools import cache
from typing import Any

import numpy as np

from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.fitness import summarize
from metapg_gp.scoring.records import EvalResult, Status

HURDLE_THRESHOLD = 0.35
ERROR_OPS = frozenset({"sin", "cos", "tan"})
NAN_OPS = frozenset({"exp"})
NAN_DIGEST_ENDS = "01"
SLOW_SECONDS = 0.15


@cache
def _reference() -> tuple[np.ndarray, np.ndarray]:
    from metapg_gp.genome.fingerprint import gradients
    from metapg_gp.zoo import sac

    return tuple(_quantize(g) for g in gradients(sac()))  # type: ignore[return-value]


def _quantize(g: np.ndarray) -> np.ndarray:
    # thread counts change float sums in the last bits; scores must not
    return np.asarray([float(f"{x:.7g}") for x in g])


def _unit(digest: str, seed: int, name: str) -> float:
    h = hashlib.sha256(f"{digest}:{seed}:{name}".encode()).hexdigest()
    return int(h[:12], 16) / 16**12 * 2.0 - 1.0


def _cos(x: np.ndarray, y: np.ndarray) -> float:
    nx, ny = np.linalg.norm(x), np.linalg.norm(y)
    return float(x @ y / (nx * ny)) if nx > 0 and ny > 0 else 0.0


def _sigmoid(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-z))


def features(graph: LossGraph) -> dict[str, float]:
    """Gradient features vs SAC: cosines ``cp``/``cc`` and log norm ratios ``gp``/``gc``."""
    from metapg_gp.genome.fingerprint import gradients

    pol, cri = (_quantize(g) for g in gradients(graph))
    ref_pol, ref_cri = _reference()

    def ratio(g: np.ndarray, ref: np.ndarray) -> float:
        n = np.linalg.norm(g)
        return float(np.log(n / np.linalg.norm(ref))) if n > 0 else -30.0

    return {"cp": _cos(pol, ref_pol), "cc": _cos(cri, ref_cri), "gp": ratio(pol, ref_pol),
            "gc": ratio(cri, ref_cri)}


def _per_config(spec_grids: dict[str, tuple[float, ...]], train: dict[str, float],
                gens: Sequence[float]) -> dict[str, dict[str, list[float]]]:
    out = {}
    for param, values in spec_grids.items():
        curves = np.array([[g * math.exp(-0.6 * math.log(v / train[param]) ** 2 / (0.3 + g))
                            for v in values] for g in gens])
        out[param] = {"values": [float(v) for v in values],
                      "mean": [round(float(x), 6) for x in curves.mean(axis=0)],
                      "std": [round(float(x), 6) for x in curves.std(axis=0)]}
    return out


def evaluate(graph: LossGraph, env: str, seeds: Sequence[int], budget: str = "quick", *,
             kappa: float = 1.0, hurdle: bool = True, device: str = "cpu",
             reference_std: tuple[float, float] | None = None,
             **options: Any) -> EvalResult:
    """Surrogate fitness with the contract of ``metapg_gp.scoring.evaluate.evaluate``; never raises.

    Args:
        graph: The loss graph.
        env: Env name; unknown names give an ``error`` record.
        seeds: Seeds; each gets its own deterministic score.
        budget: Recorded only.
        kappa: Stability penalty of the adjusted scores, mean - kappa * std (paper Eq. 3).
        hurdle: Stop after the first seed below :data:`HURDLE_THRESHOLD` (paper Sec. 3.3).
        device: Ignored.
        reference_std: The warm start's (f_perf, f_gen) stds; adds ``instability_*``.
        **options: Other options of the real evaluator (protocol, threads, ...), ignored.
    """
    del device, options
    from metapg_gp.envs import get_env
    from metapg_gp.genome.fingerprint import fingerprint

    start = time.perf_counter()
    seeds = [int(s) for s in seeds]
    common: dict[str, Any] = {"seeds": seeds, "env": env, "budget": budget, "kappa": kappa}
    try:
        spec = get_env(env)
        fp = fingerprint(graph)
    except Exception as exc:
        return EvalResult.failure(Status.ERROR, str(exc), wall_time=time.perf_counter() - start,
                                  **common)
    if not fp.valid or fp.digest is None:
        reason = fp.reason or "invalid graph"
        return EvalResult.failure(fp.status, reason, **common)
    digest = fp.digest
    active_ops = {graph.nodes[i].op for i in graph.active()}
    if active_ops & ERROR_OPS:
        return EvalResult.failure(Status.ERROR, "surrogate rule: trigonometric op in the loss",
                                  fingerprint=digest, wall_time=time.perf_counter() - start,
                                  **common)
    f = features(graph)
    perf = _sigmoid(2.0 * f["cc"] + 0.5 * f["cp"] + 0.8 * math.tanh(f["gp"])
                    - 0.4 * math.tanh(f["gc"]) ** 2 - 1.2)
    gen = _sigmoid(1.5 * f["cp"] + 1.0 * f["cc"] - 0.8 * math.tanh(f["gp"])
                   - 0.4 * math.tanh(f["gc"]) ** 2 - 1.2)
    spread = 0.02 + 0.06 * (1.0 - f["cc"])
    perfs, gens = [], []
    for seed in seeds:
        perfs.append(round(min(1.0, max(0.0, perf + spread * _unit(digest, seed, "p"))), 6))
        gens.append(round(min(1.0, max(0.0, gen + spread * _unit(digest, seed, "g"))), 6))
        if hurdle and len(perfs) == 1 and perfs[0] < HURDLE_THRESHOLD:
            return EvalResult(fingerprint=digest, status=Status.HURDLE_FAILED,
                              per_seed={"f_perf": perfs, "f_gen": gens},
                              error=f"hurdle: f_perf {perfs[0]:.3f} < {HURDLE_THRESHOLD}",
                              wall_time=time.perf_counter() - start, **common)
    scores = summarize(perfs, gens, kappa=kappa, reference_std=reference_std)
    if active_ops & NAN_OPS or digest[-1] in NAN_DIGEST_ENDS:
        scores["f_gen"] = scores["f_gen_adj"] = math.nan
    return EvalResult(fingerprint=digest, status=Status.OK, scores=scores,
                      per_seed={"f_perf": perfs, "f_gen": gens},
                      wall_time=time.perf_counter() - start,
                      extra={"surrogate": True,
                             "per_config": _per_config(dict(spec.grids), spec.train_config, gens)},
                      **common)


def evaluate_many(graphs: Sequence[LossGraph], env: str, seeds: Sequence[int],
                  budget: str = "quick", *, fingerprints: Sequence[str | None] | None = None,
                  **options: Any) -> list[EvalResult]:
    """:func:`evaluate` of each graph: the batched counterpart of the surrogate, so the
    search's groups (one task, several candidates) are tested without RL training."""
    del fingerprints  # the surrogate hashes each graph itself
    return [evaluate(g, env, seeds, budget, **options) for g in graphs]


def slow_evaluate(graph: LossGraph, env: str, seeds: Sequence[int], budget: str = "quick", *,
                  kappa: float = 1.0, hurdle: bool = True, device: str = "cpu",
                  reference_std: tuple[float, float] | None = None,
                  **options: Any) -> EvalResult:
    """:func:`evaluate` after sleeping :data:`SLOW_SECONDS` (for kill-and-resume tests).

    Args:
        graph: See :func:`evaluate`.
        env: See :func:`evaluate`.
        seeds: See :func:`evaluate`.
        budget: See :func:`evaluate`.
        kappa: See :func:`evaluate`.
        hurdle: See :func:`evaluate`.
        device: See :func:`evaluate`.
        reference_std: See :func:`evaluate`.
        **options: See :func:`evaluate`.
    """
    time.sleep(SLOW_SECONDS)
    return evaluate(graph, env, seeds, budget, kappa=kappa, hurdle=hurdle, device=device,
                    reference_std=reference_std, **options)


MIX_VAR = "METAPG_STANDIN_MIX"
DEFAULT_MIX = (0.77, 0.6, 6.0)


def mixed_evaluate(graph: LossGraph, env: str, seeds: Sequence[int], budget: str = "quick", *,
                   kappa: float = 1.0, hurdle: bool = True, device: str = "cpu",
                   reference_std: tuple[float, float] | None = None,
                   **options: Any) -> EvalResult:
    """:func:`evaluate` taking as long as a real evaluation of a measured mix: a fraction of
    candidates is stopped by the hurdle after a short time, the others run a full evaluation
    (durations vary by +-50 % with the fingerprint). For scheduling benchmarks: the time is
    slept, and reported as the record's ``cpu_s`` (the worker's busy time).

    The mix is ``METAPG_STANDIN_MIX = "rejection_fraction,hurdle_seconds,full_seconds"``
    (default :data:`DEFAULT_MIX`), read in the worker, so a Ray local cluster started by the
    driver sees the driver's setting.

    Args:
        graph: See :func:`evaluate`.
        env: See :func:`evaluate`.
        seeds: See :func:`evaluate`.
        budget: See :func:`evaluate`.
        kappa: See :func:`evaluate`.
        hurdle: See :func:`evaluate`.
        device: See :func:`evaluate`.
        reference_std: See :func:`evaluate`.
        **options: See :func:`evaluate`.
    """
    import os

    from metapg_gp.genome.fingerprint import fingerprint

    text = os.environ.get(MIX_VAR)
    reject, t_hurdle, t_full = (tuple(float(x) for x in text.split(",")) if text
                                else DEFAULT_MIX)
    digest = fingerprint(graph).digest or "invalid"
    u = (_unit(digest, 0, "mix") + 1) / 2
    jitter = 0.5 + (_unit(digest, 1, "mix") + 1) / 2
    rejected = hurdle and u < reject
    seconds = (t_hurdle if rejected else t_full) * jitter
    time.sleep(seconds)
    if rejected:
        rec = EvalResult(fingerprint=digest, status=Status.HURDLE_FAILED, seeds=list(seeds),
                         env=env, budget=budget, kappa=kappa, error="stand-in hurdle",
                         wall_time=seconds)
    else:
        rec = evaluate(graph, env, seeds, budget, kappa=kappa, hurdle=False, device=device,
                       reference_std=reference_std, **options)
    rec.extra["cpu_s"] = seconds
    return rec
