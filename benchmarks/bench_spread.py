"""How reproducible is a quick-budget score? SAC's float-level spread over seed sets and threads.

# what is measured
The warm-start SAC graph evaluated at a budget (default ``quick``, the quick evolution's
fitness, no hurdle, no CPU-time limit) on ``env`` in several *contexts*: each seed set of
``--seed-sets`` (the seeds are trained together in one lockstep batch) with each thread count
of ``--threads``.
Each context's record gives f_perf_adj, f_gen_adj and every seed's raw f_perf / f_gen. Printed:

- one row per context;
- per seed, the range of its f_perf and f_gen over the contexts it appears in. Over seed
  sets at one thread count it is 0: a seed trains bit for bit the same whatever shares its
  lockstep batch (docs/design.md "Many candidates in one lockstep"; before that fix, SAC's
  seed 1 scored 0.950 alone and 0.813 in a batch of four, ``docs/results/spread``). Over
  thread counts it need not be: a different split of the same sums rounds differently, and
  RL training turns last-bit float differences into different trajectories;
- per seed set, the range of f_perf_adj / f_gen_adj over thread counts.

Repeating one context gives bitwise the same record (checked here with ``--repeat``); what is
reproducible is therefore (seed, budget, thread count, machine's kernels). A difference
between two losses smaller than these ranges is noise.

Run: ``python benchmarks/bench_spread.py`` (8 quick evaluations, ~5 CPU-minutes) or
``python benchmarks/bench_spread.py --out docs/results/spread``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from benchmarks.settings import command, parse_settings


@dataclasses.dataclass
class Args:
    """Benchmark settings."""

    env: str = "pendulum"
    """env name"""
    budget: str = "quick"
    """training budget"""
    seed_sets: tuple[str, ...] = ("0", "1", "0,1", "1,0", "0,1,2", "0,1,2,3")
    """seed sets, each trained as one lockstep batch (comma-separated seeds)"""
    threads: tuple[int, ...] = (1, 2)
    """torch thread counts (each seed set runs with each)"""
    full_threads_for: tuple[str, ...] = ("0,1",)
    """seed sets run at every thread count; the others run at the first one only"""
    repeat: bool = True
    """run the first context twice and check that its record is bitwise the same"""
    loss: str = "sac"
    """zoo loss"""
    out: str = ""
    """folder for spread.json and spread.txt (empty: print only)"""


def _context(args: Args, seeds: list[int], threads: int) -> dict[str, Any]:
    from metapg_gp.scoring.budgets import get_budget
    from metapg_gp.scoring.evaluate import evaluate

    # no CPU-time limit: several threads on a busy machine spin, and the limit counts that
    budget = dataclasses.replace(get_budget(args.budget), cpu_s_per_seed_step=None)
    start = time.process_time()
    rec = evaluate(args.loss, args.env, seeds, budget, hurdle=False, threads=threads)
    if rec.status.failed:
        raise SystemExit(f"{args.loss} on seeds {seeds}: {rec.status.value}: {rec.error}")
    return {"seeds": seeds, "threads": threads, "f_perf_adj": rec.scores["f_perf_adj"],
            "f_gen_adj": rec.scores["f_gen_adj"], "f_perf": rec.per_seed["f_perf"],
            "f_gen": rec.per_seed["f_gen"], "cpu_s": time.process_time() - start}


def measure(args: Args) -> dict[str, Any]:
    """Every context's scores, the repeat check and the spreads."""
    contexts = []
    for text in args.seed_sets:
        seeds = [int(s) for s in text.split(",")]
        for t in (args.threads if text in args.full_threads_for else args.threads[:1]):
            contexts.append(_context(args, seeds, t))
            print(f"  seeds {text:<9} threads {t}: f_perf_adj {contexts[-1]['f_perf_adj']:.4f}",
                  flush=True)
    repeat = None
    if args.repeat and contexts:
        first = contexts[0]
        again = _context(args, first["seeds"], first["threads"])
        repeat = all(again[k] == first[k] for k in ("f_perf", "f_gen", "f_perf_adj"))
    per_seed: dict[int, dict[str, list[float]]] = {}
    for c in contexts:
        for i, s in enumerate(c["seeds"]):
            d = per_seed.setdefault(s, {"f_perf": [], "f_gen": []})
            d["f_perf"].append(c["f_perf"][i])
            d["f_gen"].append(c["f_gen"][i])
    by_set: dict[str, list[dict[str, Any]]] = {}
    for c in contexts:
        by_set.setdefault(",".join(map(str, c["seeds"])), []).append(c)
    return {"contexts": contexts, "repeat_identical": repeat,
            "per_seed": {str(s): {k: [min(v), max(v), len(v)] for k, v in d.items()}
                         for s, d in sorted(per_seed.items())},
            "threads": {k: {m: [min(c[m] for c in v), max(c[m] for c in v)]
                            for m in ("f_perf_adj", "f_gen_adj")}
                        for k, v in by_set.items() if len(v) > 1}}


def format_result(res: dict[str, Any], args: Args) -> str:
    lines = [f"{args.loss} on {args.env}, budget {args.budget}, no hurdle: one row per context "
             "(seed set trained as one lockstep batch, torch threads)",
             f"{'seeds':<10}{'threads':>8}{'f_perf_adj':>12}{'f_gen_adj':>11}  per-seed f_perf"]
    for c in res["contexts"]:
        seeds = ",".join(map(str, c["seeds"]))
        per = " ".join(f"{x:.4f}" for x in c["f_perf"])
        lines.append(f"{seeds:<10}{c['threads']:>8}{c['f_perf_adj']:>12.4f}"
                     f"{c['f_gen_adj']:>11.4f}  {per}")
    lines.append("a seed's raw score over the contexts it appears in: [min, max] (contexts)")
    for s, d in res["per_seed"].items():
        (pl, ph, n), (gl, gh, _) = d["f_perf"], d["f_gen"]
        lines.append(f"  seed {s}: f_perf [{pl:.4f}, {ph:.4f}] range {ph - pl:.4f}; "
                     f"f_gen [{gl:.4f}, {gh:.4f}] range {gh - gl:.4f} ({n})")
    for k, d in res["threads"].items():
        (al, ah), (bl, bh) = d["f_perf_adj"], d["f_gen_adj"]
        lines.append(f"seed set {k} over threads {', '.join(map(str, args.threads))}: "
                     f"f_perf_adj [{al:.4f}, {ah:.4f}], f_gen_adj [{bl:.4f}, {bh:.4f}]")
    if res["repeat_identical"] is not None:
        lines.append("the first context run again: " +
                     ("bitwise the same record" if res["repeat_identical"] else "DIFFERENT"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_settings(Args, argv, __doc__)
    res = measure(args)
    text = format_result(res, args) + f"\ncommand: {command('bench_spread', args)}"
    print(text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "spread.json").write_text(json.dumps(res, indent=1) + "\n")
        (out / "spread.txt").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
