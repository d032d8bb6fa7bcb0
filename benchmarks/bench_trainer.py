"""Trainer throughput: SB3 SAC vs EvolvedSAC vs the lockstep trainer (docs/design.md
"Threads and performance"). Run: ``python benchmarks/bench_trainer.py`` or ``metapg bench trainer``.

# what is measured
- agent-updates/s, gradient updates only, on pre-filled replay buffers (Pendulum-v1, MLP
  256x256, batch 64, fp32, CPU): plain ``stable_baselines3.SAC`` (ent_coef=1.0, so no entropy
  tuning, like the SAC graph) via ``model.train(gradient_steps=n)``; ``EvolvedSAC`` with the
  SAC graph, the same way; the lockstep trainer with ``seeds`` seeds via
  ``LockstepTrainer.update(n)`` (one seed-update = one agent-update, so 10 seeds x n steps).
  The engines run in interleaved rounds in this one process and each keeps its best round
  (the machine may be shared; the load average is printed).
- FLOPs of one SAC update from the layer sizes: forward + backward = 3x the forward matmul
  FLOPs, counting what the SAC graph runs: critic pass = actor forward on s' (1x) + target
  critics (1x) + critics forward and backward (3x); policy pass = actor forward and backward
  (3x) + critics forward and input-gradient backward (2x).
- peak GFLOP/s: ``torch.bmm`` of ``[G, 64, 256] @ [G, 256, 256]`` fp32 for G in 10 and 20 on
  the same threads, best of several timings: the matmul roofline of an update.
- the cost of the one-thread default: the lockstep trainer on one intra-op thread (the
  library default, see ``metapg_gp.train.runtime``) in the same interleaved rounds, when
  ``threads`` is more than one; on an idle machine this is what the default gives up, on a
  busy one more threads are far slower (OpenMP threads spin-wait for a taken core).
- lockstep end to end: environment stepping + acting + updates, environment steps/s per seed
  and for all seeds (and SB3 ``learn`` for reference), after ``learning_starts``.
- SB3 stock: SB3's update rate in a fresh subprocess with none of the runtime tuning below.
- where a lockstep update goes: ``torch.profiler`` over ``profile_updates`` updates, self time
  of the batched matmuls (``aten::bmm``/``aten::baddbmm``), of Adam and Polyak
  (``aten::_fused_adam_``/``aten::lerp_``, memory-bound) and of everything else (the loss
  graph's small ops, autograd, copies, dispatch), as shares of the profiled time (the profiler
  adds a little per-op overhead, so "everything else" is an upper bound). From it, the
  *ceiling* of this formulation: the measured rate divided by the matmul + optimizer share,
  i.e. the rate if everything else were free (shares from the fastest of ``rounds`` profiled
  chunks, since the machine may be shared).

Denormals are flushed to zero and glibc's allocator is tuned (``metapg_gp.train.runtime``)
for every engine alike when ``flush_denormal`` / ``tune_malloc`` are on (the benchmark's
defaults; the trainer flushes denormals by default and tunes the allocator only when asked),
so no engine is measured with a handicap the other does not have.
"""


import dataclasses
import functools
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from benchmarks.settings import command, flags, parse_settings, pop_switch


@dataclass
class Args:
    """Benchmark settings."""

    seeds: int = 10
    """lockstep seeds"""
    updates: int = 300
    """gradient updates per timed round (per seed for lockstep)"""
    rounds: int = 3
    """interleaved timing rounds; each engine keeps its best"""
    warmup_updates: int = 100
    """untimed updates per engine before timing"""
    threads: int = 2
    """torch threads (all engines)"""
    batch_size: int = 64
    """replay batch per update"""
    hidden: int = 256
    """hidden units of both networks' two layers"""
    fill: int = 2000
    """transitions in each replay buffer before timing"""
    e2e_steps: int = 600
    """env steps per seed for the end-to-end measurement (0 = skip)"""
    flush_denormal: bool = True
    """flush denormal floats to zero (metapg_gp.train.runtime), for every engine"""
    tune_malloc: bool = True
    """raise glibc's mmap/trim thresholds (metapg_gp.train.runtime), for every engine"""
    stock: bool = True
    """also time SB3 in a fresh subprocess without the runtime tuning"""
    profile_updates: int = 50
    """lockstep updates under torch.profiler for the time breakdown (0 = skip)"""
    seed: int = 0
    """seed of the networks and the replay fill"""
    batched_k: tuple[int, ...] = ()
    """candidate losses per batched lockstep, K = 1 first (e.g. 1 4 12; empty: skip;
    benchmarks/trainer/batched.py)"""
    batched_hidden: tuple[int, ...] = (64, 256)
    """hidden sizes of the batched measurement"""
    batched_seeds: int = 2
    """seeds per candidate in the batched measurement"""
    evaluations: tuple[str, ...] = ()
    """real evaluations in groups of each K, as ENV:BUDGET:CANDIDATES (e.g. pendulum:quick:20)"""


def sac_update_flops(obs_dim: int, act_dim: int, hidden: int, batch: int,
                     n_critics: int = 2) -> float:
    """FLOPs of one SAC update (see the module docstring for what is counted)."""
    actor = 2 * batch * (obs_dim * hidden + hidden * hidden + hidden * 2 * act_dim)
    critic = n_critics * 2 * batch * ((obs_dim + act_dim) * hidden + hidden * hidden + hidden)
    return float(actor * (1 + 3) + critic * (1 + 3 + 2))


def peak_gflops(hidden: int, batch: int, groups: Sequence[int] = (10, 20), calls: int = 100,
                repeats: int = 5, weight_sets: int = 1) -> dict[int, float]:
    """Best GFLOP/s of ``torch.bmm([G, batch, hidden] @ [G, hidden, hidden])`` per G.

    ``weight_sets > 1`` cycles through that many distinct weight tensors, so the weights come
    from L3 or memory as in a training step, not from L2 (``1``: the hot-cache peak).
    """
    out = {}
    for g in groups:
        x = torch.randn(g, batch, hidden)
        ws = [torch.randn(g, hidden, hidden) for _ in range(weight_sets)]
        y = torch.empty(g, batch, hidden)
        for k in range(10):
            torch.bmm(x, ws[k % weight_sets], out=y)
        best = float("inf")
        for _ in range(repeats):
            t = time.perf_counter()
            for k in range(calls):
                torch.bmm(x, ws[k % weight_sets], out=y)
            best = min(best, (time.perf_counter() - t) / calls)
        out[g] = 2 * g * batch * hidden * hidden / best / 1e9
    return out


_MATMUL_OPS = ("aten::bmm", "aten::baddbmm")
_OPTIMIZER_OPS = ("aten::_fused_adam_", "aten::lerp_")


def update_breakdown(update: Callable[[int], None], n: int) -> dict[str, float]:
    """Where ``n`` profiled calls of ``update(1)`` spend their time.

    Returns:
        Shares ``matmul``, ``optimizer`` (Adam + Polyak) and ``other`` of the profiled wall
        time (idle or Python-only time counts as ``other``), and ``wall_s``, the profiled
        seconds per update.
    """
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t = time.perf_counter()
        for _ in range(n):
            update(1)
        wall = time.perf_counter() - t
    self_us = {e.key: e.self_cpu_time_total for e in prof.key_averages()}
    mm = sum(self_us.get(k, 0.0) for k in _MATMUL_OPS) / 1e6
    opt = sum(self_us.get(k, 0.0) for k in _OPTIMIZER_OPS) / 1e6
    return {"matmul": mm / wall, "optimizer": opt / wall, "other": 1.0 - (mm + opt) / wall,
            "wall_s": wall / n}


def _fill_sb3(model: Any, n: int, seed: int) -> None:
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(n):
        act = rng.uniform(-1, 1, size=(1,)).astype(np.float32)
        nxt, r, term, trunc, _ = env.step(2 * act)
        model.replay_buffer.add(obs[None], nxt[None], act[None], np.array([r]),
                                np.array([term]), [{"TimeLimit.truncated": trunc}])
        obs = nxt
        if term or trunc:
            obs, _ = env.reset()


def _timed(fn: Callable[[], object]) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _sb3_models(args: Args) -> tuple[Any, Any, dict[str, Any]]:
    from stable_baselines3 import SAC

    from metapg_gp.train.sb3 import EvolvedSAC, null_logger

    kw: dict[str, Any] = dict(batch_size=args.batch_size, learning_starts=0, seed=args.seed,
                              device="cpu", policy_kwargs={"net_arch": [args.hidden, args.hidden]})
    sb3 = SAC("MlpPolicy", "Pendulum-v1", ent_coef=1.0, **kw)
    evo = EvolvedSAC("MlpPolicy", "Pendulum-v1", loss="sac", **kw)
    for m in (sb3, evo):
        null_logger(m)
        _fill_sb3(m, args.fill, args.seed)
    return sb3, evo, kw


def stock_sb3_updates_per_s(args: Args) -> float:
    """SB3 SAC updates/s in a fresh process with no runtime tuning (stock settings)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--stock-sb3", *flags(args)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return float(json.loads(out.strip().splitlines()[-1])["sb3_stock"])


def _stock_sb3(args: Args) -> float:
    torch.set_num_threads(args.threads)
    sb3, _, _ = _sb3_models(args)
    sb3.train(gradient_steps=args.warmup_updates, batch_size=args.batch_size)
    return max(args.updates / _timed(
        lambda: sb3.train(gradient_steps=args.updates, batch_size=args.batch_size))
        for _ in range(args.rounds))


def run_benchmark(args: Args | None = None, **overrides: Any) -> dict[str, Any]:
    """Run the benchmark; returns the measured numbers (see the module docstring).

    Args:
        args: Settings (defaults: :class:`Args`).
        **overrides: Field overrides of ``args``.
    """
    from stable_baselines3 import SAC

    from metapg_gp.train import runtime
    from metapg_gp.train.hyperparams import SACHyperparams
    from metapg_gp.train.lockstep import LockstepTrainer
    from metapg_gp.train.sb3 import null_logger

    args = dataclasses.replace(args or Args(), **overrides)
    stock = stock_sb3_updates_per_s(args) if args.stock else None
    if args.flush_denormal:  # before any parallel region, so OpenMP threads inherit it
        runtime.flush_denormal(True)
    if args.tune_malloc:
        runtime.tune_malloc()
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        sb3, evo, kw = _sb3_models(args)
        hp = SACHyperparams(batch_size=args.batch_size, hidden=(args.hidden, args.hidden),
                            learning_starts=args.fill)
        # The process-wide settings above already apply to the trainer too.
        lock = LockstepTrainer("sac", lambda s: gym.make("Pendulum-v1"),
                               list(range(args.seed, args.seed + args.seeds)), hp,
                               threads=args.threads,
                               buffer_capacity=args.fill + args.e2e_steps + 1,
                               flush_denormal=False, tune_malloc=args.tune_malloc)
        lock.train(args.fill)  # uniform random actions: fills the buffers, no updates yet

        n = args.updates
        def one_thread(k: int) -> None:
            lock.threads = 1
            try:
                lock.update(k)
            finally:
                lock.threads = args.threads

        engines: dict[str, tuple[Callable[[int], None], int]] = {
            "sb3": (lambda k: sb3.train(gradient_steps=k, batch_size=args.batch_size), 1),
            "evolved": (lambda k: evo.train(gradient_steps=k, batch_size=args.batch_size), 1),
            "lockstep": (lock.update, args.seeds),
        }
        if args.threads > 1:
            engines["lockstep_1t"] = (one_thread, args.seeds)
        for run, _ in engines.values():
            run(args.warmup_updates)
        best = {name: 0.0 for name in engines}
        for _ in range(args.rounds):
            for name, (run, agents) in engines.items():
                rate = agents * n / _timed(functools.partial(run, n))
                best[name] = max(best[name], rate)

        flops = sac_update_flops(3, 1, args.hidden, args.batch_size)
        peaks = peak_gflops(args.hidden, args.batch_size)
        peak = max(peaks.values())
        result: dict[str, Any] = {
            "args": dataclasses.asdict(args), "updates_per_s": best,
            "sb3_stock_updates_per_s": stock,
            "update_mflop": flops / 1e6, "peak_gflops": peaks,
            "peak_gflops_cold_weights": peak_gflops(args.hidden, args.batch_size,
                                                    weight_sets=8),
            "gflops": {k: v * flops / 1e9 for k, v in best.items()},
            "fraction_of_peak": {k: v * flops / 1e9 / peak for k, v in best.items()},
            "lockstep_over_sb3": best["lockstep"] / best["sb3"],
            "evolved_over_sb3": best["evolved"] / best["sb3"],
            "loadavg": os.getloadavg(),
        }
        if args.profile_updates:
            shares = min((update_breakdown(lock.update, args.profile_updates)
                          for _ in range(args.rounds)), key=lambda b: b["wall_s"])
            ceiling = best["lockstep"] / (shares["matmul"] + shares["optimizer"])
            result["lockstep_breakdown"] = shares
            result["lockstep_ceiling"] = {
                "updates_per_s": ceiling, "over_sb3": ceiling / best["sb3"],
                "fraction_of_peak": ceiling * flops / 1e9 / peak}
        if args.e2e_steps:
            steps = args.e2e_steps
            t_lock = _timed(lambda: lock.train(steps))
            sb3_env = SAC("MlpPolicy", "Pendulum-v1", ent_coef=1.0,
                          **{**kw, "learning_starts": 100})
            null_logger(sb3_env)
            sb3_env.learn(200)  # past learning_starts, like the lockstep trainer
            t_sb3 = _timed(lambda: sb3_env.learn(steps, reset_num_timesteps=False))
            result["e2e_env_steps_per_s"] = {
                "lockstep_per_seed": steps / t_lock,
                "lockstep_all_seeds": steps * args.seeds / t_lock,
                "sb3": steps / t_sb3,
            }
        lock.close()
        return result
    finally:
        torch.set_num_threads(prev_threads)
        if args.flush_denormal:
            runtime.flush_denormal(False)


def format_table(res: dict[str, Any]) -> str:
    """The results as a text table."""
    rates, frac, a = res["updates_per_s"], res["fraction_of_peak"], res["args"]
    peak = max(res["peak_gflops"].values())
    lines = [
        f"one SAC update = {res['update_mflop']:.1f} MFLOP; bmm peak GFLOP/s (hot) "
        + ", ".join(f"G={g}: {v:.0f}" for g, v in res["peak_gflops"].items())
        + "; weights from L3 (8 sets) "
        + ", ".join(f"G={g}: {v:.0f}" for g, v in res["peak_gflops_cold_weights"].items()),
        f"threads={a['threads']}, flush_denormal={a['flush_denormal']}, "
        f"tune_malloc={a['tune_malloc']}, loadavg(1 min)={res['loadavg'][0]:.2f}; "
        f"best of {a['rounds']} interleaved rounds of {a['updates']} updates",
        "",
        f"{'engine':<24}{'agent-updates/s':>16}{'x SB3':>8}{'GFLOP/s':>9}"
        f"{'% of ' + format(peak, '.0f'):>10}",
    ]
    names = {"sb3": "SB3 SAC", "evolved": "EvolvedSAC (sac graph)",
             "lockstep": f"lockstep, {a['seeds']} seeds"}
    if "lockstep_1t" in rates:
        names["lockstep_1t"] = f"lockstep, {a['seeds']} seeds, 1 thread"
    for k, label in names.items():
        lines.append(f"{label:<24}{rates[k]:>16.1f}{rates[k] / rates['sb3']:>8.2f}"
                     f"{res['gflops'][k]:>9.1f}{100 * frac[k]:>9.1f}%")
    if "lockstep_1t" in rates:
        lines.append(f"  (one thread, the library default, runs at "
                     f"{rates['lockstep_1t'] / rates['lockstep']:.2f}x the {a['threads']}-thread "
                     f"rate on this machine now)")
    stock = res.get("sb3_stock_updates_per_s")
    if stock:
        lines.append(f"{'SB3 SAC, stock process':<24}{stock:>16.1f}"
                     f"{stock / rates['sb3']:>8.2f}   (fresh process, no runtime tuning; "
                     f"lockstep / this = {rates['lockstep'] / stock:.2f})")
    if "lockstep_breakdown" in res:
        b, c = res["lockstep_breakdown"], res["lockstep_ceiling"]
        lines += ["", f"a lockstep update (torch.profiler, {a['profile_updates']} updates): "
                  f"{100 * b['matmul']:.0f}% batched matmuls, {100 * b['optimizer']:.0f}% Adam + "
                  f"Polyak, {100 * b['other']:.0f}% everything else",
                  f"ceiling if everything else were free: {c['updates_per_s']:.0f} "
                  f"agent-updates/s = {c['over_sb3']:.2f}x SB3 = "
                  f"{100 * c['fraction_of_peak']:.0f}% of peak"]
    if "e2e_env_steps_per_s" in res:
        e = res["e2e_env_steps_per_s"]
        lines += ["", "end to end (env steps + acting + updates), env steps/s:",
                  f"  lockstep: {e['lockstep_per_seed']:.1f} per seed, "
                  f"{e['lockstep_all_seeds']:.1f} for all {a['seeds']} seeds; "
                  f"SB3 learn: {e['sb3']:.1f}"]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry (``metapg bench trainer`` passes its remaining arguments here)."""
    argv, stock_only = pop_switch(argv, "--stock-sb3")
    args = parse_settings(Args, argv, __doc__)
    if stock_only:  # the subprocess of stock_sb3_updates_per_s
        print(json.dumps({"sb3_stock": _stock_sb3(args)}))
        return 0
    res = run_benchmark(args)
    print(format_table(res))
    if args.batched_k:
        from benchmarks.trainer import batched as trainer_batched

        prev = trainer_batched.with_threads(args.threads)
        try:
            rows = trainer_batched.rates(args.batched_k, args.batched_seeds,
                                         args.batched_hidden, args.batch_size, args.updates,
                                         args.rounds)
            evals = [row for spec in args.evaluations for row in trainer_batched.evaluations(
                *_evaluation_spec(spec), ks=args.batched_k)]
        finally:
            torch.set_num_threads(prev)
        sizes = trainer_batched.union_sizes(args.batched_k)
        print("", *trainer_batched.format_lines(rows, evals, sizes), sep="\n")
    print(f"\nre-run: {command('bench_trainer', args)}")
    return 0


def _evaluation_spec(text: str) -> tuple[str, str, int]:
    """``ENV:BUDGET:CANDIDATES`` -> its parts (SystemExit with one line when malformed)."""
    parts = text.split(":")
    if len(parts) != 3 or not parts[2].isdigit() or int(parts[2]) < 1:
        raise SystemExit(f"error: --evaluations wants ENV:BUDGET:CANDIDATES, got {text!r}")
    return parts[0], parts[1], int(parts[2])


if __name__ == "__main__":
    raise SystemExit(main())
