"""The batched part of ``metapg bench trainer`` (``--batched-k``): K candidate losses x S seeds
in one lockstep against the one-candidate lockstep, and what it saves a real evaluation.

# what is measured
- ``rates``: agent-updates/s of the lockstep trainer with K of the proxy benchmark's SAC
  mutants (``bench_proxy``: seeded App. B mutants of the padded warm start) x S seeds, for
  each K and hidden size, gradient updates only on pre-filled Pendulum replay buffers, in
  interleaved rounds (each configuration keeps its best); the ratio to K = 1 (the
  one-candidate lockstep, S agents); the share of the one-thread bmm peak that the update's
  FLOPs reach (``bench_trainer.peak_gflops``). Beside them, the largest K as K copies of one
  graph (every node shared: the upper bound of what batching candidates can give), and how
  many distinct nodes and network calls the K mutants make in each pass.
- ``evaluations``: the CPU-s per candidate of real evaluations (hurdle first, then the run's
  training and scoring, ``evaluate_many`` in groups of K, K = 1 being ``evaluate`` one by one)
  on the same candidates, with every group's records checked against K = 1's: the same
  statuses (the hurdle's decisions) and bitwise the same scores.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import torch


def candidate_graphs(n: int, seed: int = 0) -> list[Any]:
    """The first ``n`` mutants of the proxy benchmark (``bench_proxy.candidates``)."""
    from benchmarks.bench_proxy import PROXY_LOSSES, candidates

    return [g for name, g in candidates(PROXY_LOSSES, n, seed) if name.startswith("mutant")]


def rates(ks: Sequence[int], seeds: int, hiddens: Sequence[int], batch_size: int,
          updates: int, rounds: int, fill: int = 2000) -> list[dict[str, Any]]:
    """Agent-updates/s per (K, hidden) (see the module docstring)."""
    from benchmarks.bench_trainer import peak_gflops, sac_update_flops
    from metapg_gp.train.hyperparams import SACHyperparams
    from metapg_gp.train.lockstep import LockstepTrainer

    pool = candidate_graphs(max(ks))
    configs: dict[str, tuple[int, list[Any]]] = {str(k): (k, pool[:k]) for k in ks}
    configs["shared"] = (max(ks), [pool[0]] * max(ks))  # one graph K times: every node shared
    out = []
    for hidden in hiddens:
        hp = SACHyperparams(batch_size=batch_size, hidden=(hidden, hidden),
                            learning_starts=fill)
        trainers = {}
        for name, (_, graphs) in configs.items():
            t = LockstepTrainer(graphs, lambda s: gym.make("Pendulum-v1"),
                                list(range(seeds)), hp, buffer_capacity=fill + 1)
            t.train(fill)  # uniform random actions: fills the buffers, no updates yet
            t.update(max(1, updates // 10))  # warm-up
            trainers[name] = t
        n = max(1, updates * 2 // max(ks)) if hidden > 128 else updates
        best = dict.fromkeys(configs, 0.0)
        for _ in range(rounds):
            for name, t in trainers.items():
                start = time.perf_counter()
                t.update(n)
                rate = configs[name][0] * seeds * n / (time.perf_counter() - start)
                best[name] = max(best[name], rate)
        peak = max(peak_gflops(hidden, batch_size).values())
        flops = sac_update_flops(3, 1, hidden, batch_size)
        for name, (k, _) in configs.items():
            out.append({"k": k, "shared": name == "shared", "seeds": seeds, "hidden": hidden,
                        "batch_size": batch_size, "agent_updates_per_s": best[name],
                        "over_k1": best[name] / best[str(ks[0])],
                        "fraction_of_peak": best[name] * flops / 1e9 / peak,
                        "peak_gflops": peak})
        for t in trainers.values():
            t.close()
    return out


def union_sizes(ks: Sequence[int]) -> list[dict[str, Any]]:
    """Distinct nodes and network calls of the first K mutants, per pass."""
    from metapg_gp.genome.batch import compile_batch

    pool = candidate_graphs(max(ks))
    out = []
    for k in ks:
        batch = compile_batch(pool[:k], 1)
        for output in ("critic_loss", "policy_loss"):
            order = batch._passes[output][0]
            calls = sum(batch._nodes[u].name in ("q", "dist") for u in order)
            out.append({"k": k, "pass": output, "nodes": len(order), "network_calls": calls})
    return out


def evaluations(env: str, budget: str, candidates: int, *, ks: Sequence[int],
                seeds: Sequence[int] = (0, 1)) -> list[dict[str, Any]]:
    """CPU-s per candidate of real evaluations in groups of K (see the module docstring)."""
    from metapg_gp.scoring.evaluate import evaluate_many

    graphs = candidate_graphs(candidates)
    reference: list[Any] | None = None
    out: list[dict[str, Any]] = []
    base = 0.0
    for k in ks:
        cpu = time.process_time()
        records = []
        for start in range(0, len(graphs), k):
            records += evaluate_many(graphs[start:start + k], env, list(seeds), budget)
        spent = time.process_time() - cpu
        if reference is None:
            reference = records
        same_status = [r.status for r in records] == [r.status for r in reference]
        same_scores = all(a.scores == b.scores and a.per_seed == b.per_seed
                          for a, b in zip(records, reference, strict=True))
        passed = sum("hurdle_f_perf" in r.extra and r.status.value != "hurdle_failed"
                     for r in records)
        per = spent / len(graphs)
        base = base or per
        out.append({"env": env, "budget": budget, "k": k, "candidates": len(graphs),
                    "cpu_s_per_candidate": per, "over_k1": base / per if per else 1.0,
                    "same_decisions": same_status,
                    "same_scores": same_scores, "passed_hurdle": passed})
    return out


def format_lines(rate_rows: Sequence[dict[str, Any]], eval_rows: Sequence[dict[str, Any]],
                 sizes: Sequence[dict[str, Any]] = ()) -> list[str]:
    """One line per configuration, in the issue's script-readable form."""
    lines = [f"batched K={r['k']} S={r['seeds']} hidden={r['hidden']}"
             f"{' (one graph K times)' if r.get('shared') else ''}: "
             f"{r['agent_updates_per_s']:.0f} agent-updates/s, {r['over_k1']:.2f}x "
             f"one-candidate lockstep, {100 * r['fraction_of_peak']:.0f}% of peak"
             for r in rate_rows]
    lines += [f"union K={r['k']} {r['pass']}: {r['nodes']} distinct nodes, "
              f"{r['network_calls']} network calls" for r in sizes]
    lines += [f"evaluation {r['env']} budget={r['budget']} K={r['k']}: "
              f"{r['cpu_s_per_candidate']:.1f} CPU-s per candidate, {r['over_k1']:.2f}x K=1; "
              f"{r['candidates']} candidates, {r['passed_hurdle']} past the hurdle, "
              f"decisions {'equal' if r['same_decisions'] else 'DIFFER'}, scores "
              f"{'bitwise equal' if r['same_scores'] else 'DIFFER'}" for r in eval_rows]
    return lines


def with_threads(threads: int) -> Any:
    """Torch intra-op threads for the measurement (restored by the caller)."""
    prev = torch.get_num_threads()
    torch.set_num_threads(threads)
    return prev


__all__ = ["candidate_graphs", "evaluations", "format_lines", "rates", "union_sizes",
           "with_threads"]
