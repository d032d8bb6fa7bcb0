"""Is the quick budget a faithful proxy of the paper budget?

Run: ``python benchmarks/bench_proxy.py`` or ``metapg bench proxy`` (``--out DIR`` writes the
table and a scatter plot; cells live in a run store, ``--run-dir``, so a killed run resumes).

# what is measured
The 11 losses of :data:`PROXY_LOSSES` (the warm start, the paper's eight published losses and
our two Brax readings) and ``mutants`` random App. B mutants of the padded SAC warm start
(distinct valid fingerprints, neutral mutants skipped; seeded) on Pendulum, each evaluated on
the same ``seeds`` seeds under the ``quick`` budget and under the ``paper`` budget (the env's
paper protocol unless ``--protocol`` names another, e.g. a cheaper one), no hurdle. Printed:
Spearman's rank correlation (its p-value and a bootstrap interval over the losses) between
the two budgets' f_perf_adj and f_gen_adj over all losses, and each loss's four scores. Failed
evaluations take the failure score (below every working one) in both rankings.

A proxy can fail in two ways, told apart here: it can mistake a loss that does not learn for
one that does (the *separation*: the probability that a loss that learns at the paper budget,
f_perf_adj >= ``learned``, outranks one that does not, at the cheap budget: the AUC), or it can
order the losses that learn wrongly (Spearman's rho among those alone). The second is bounded
by the paper budget's own noise: the *retest* rho is the mean, over pairs of seeds, of the
rank correlation between two single-seed paper scores (the per-seed f_perf / f_gen), among
the losses that learn; by Spearman-Brown the paper ranking over all ``seeds`` seeds has
reliability ``k r / (1 + (k - 1) r)``, and no proxy's rho against it is expected above that
reliability's square root. The mutants' formulas are written with the table.
"""

from __future__ import annotations

import dataclasses
import random
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks.settings import command, parse_settings


@dataclasses.dataclass
class Args:
    """Benchmark settings."""

    env: str = "pendulum"
    """registered env name"""
    seeds: int = 3
    """seeds per cell (the same seeds under both budgets)"""
    mutants: int = 20
    """random mutants of the padded SAC warm start, beside the 11 zoo losses"""
    seed: int = 0
    """seed of the mutants"""
    protocol: str = ""
    """protocol of the paper-budget cells (empty: the env's paper protocol)"""
    quick_protocol: str = ""
    """protocol of the quick-budget cells (empty: the env's paper protocol)"""
    workers: int = 2
    """evaluation workers"""
    backend: str = "process"
    """serial, process or ray"""
    run_dir: str = "runs/proxy"
    """run store of the cells (a killed run resumes from it)"""
    out: str = ""
    """folder for the table, JSON and scatter plot (empty: print only)"""
    quick_budget: str = "quick"
    """the cheap budget"""
    paper_budget: str = "paper"
    """the budget it stands in for"""
    evaluator: str = ""
    """evaluator import path (default: the real evaluate; tests pass the surrogate)"""
    learned: float = 0.5
    """paper-budget f_perf_adj at or above which a loss counts as one that learns"""
    resamples: int = 2000
    """bootstrap resamples of the losses for rho's interval"""


PROXY_LOSSES = ("sac", "cartpole_perf", "cartpole_gen", "walker_perf", "walker_gen",
                "pendulum_perf", "pendulum_gen", "ant_perf", "humanoid_perf", "ant_perf_at",
                "humanoid_perf_at")
"""The zoo losses of the proxy cell (the zoo as it was when the cell ran; a reading added to
the zoo later is not one of them, so the committed store answers the command)."""


def losses(args: Args) -> list[tuple[str, Any]]:
    """The :data:`PROXY_LOSSES` and ``args.mutants`` mutants (:func:`candidates`)."""
    return candidates(PROXY_LOSSES, args.mutants, args.seed)


def candidates(names: Sequence[str], mutants: int, seed: int) -> list[tuple[str, Any]]:
    """The zoo losses ``names`` and ``mutants`` distinct valid mutants of the padded warm
    start (``mutant00``, ...; neutral mutants and repeats skipped), drawn from ``seed``."""
    from metapg_gp.genome.fingerprint import fingerprint
    from metapg_gp.genome.mutation import mutate
    from metapg_gp.genome.sampling import pad
    from metapg_gp.zoo import ZOO, sac

    out = [(name, ZOO[name]()) for name in names]
    seen = {fingerprint(g).digest for _, g in out}
    rng = random.Random(seed)
    warm = sac()
    made = 0
    while made < mutants:
        child = mutate(pad(warm, rng), rng)
        fp = fingerprint(child)
        if fp.valid and fp.digest not in seen:
            seen.add(fp.digest)
            out.append((f"mutant{made:02d}", child))
            made += 1
    return out


def run(args: Args) -> dict[str, Any]:
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.cache import CachedEvaluation
    from metapg_gp.search.cells import default_seeds
    from metapg_gp.search.store import RunStore
    from metapg_gp.search.tasks import DEFAULT_EVALUATOR, EvalSpec

    seeds = default_seeds(args.seeds)
    graphs = losses(args)

    def spec(budget: str, protocol: str) -> EvalSpec:
        opts: dict[str, Any] = {"kappa": 1.0, "hurdle": False, "threads": 1}
        if protocol:
            opts["protocol"] = protocol
        return EvalSpec(env=args.env, seeds=seeds, budget=budget,
                        evaluator=args.evaluator or DEFAULT_EVALUATOR, phase="proxy",
                        options=opts)

    quick = spec(args.quick_budget, args.quick_protocol)
    paper = spec(args.paper_budget, args.protocol)
    run_dir = Path(args.run_dir)
    store = (RunStore.open(run_dir) if (run_dir / "run.sqlite").exists()
             else RunStore.create(run_dir, {"format": "metapg-proxy/1"}))
    with store, make_backend(args.backend, workers=args.workers) as be:
        cache = CachedEvaluation(quick, store=store, map=be.map)
        items = [g for _, g in graphs] * 2
        outcomes = cache(items, specs=[quick] * len(graphs) + [paper] * len(graphs),
                         on_item=lambda o: print(f"  {o.source} {o.record.status.value} "
                                                 f"{o.record.budget}", file=sys.stderr,
                                                 flush=True))
    n = len(graphs)
    table = []
    for k, (name, _) in enumerate(graphs):
        q, p = outcomes[k].record, outcomes[n + k].record
        table.append({"loss": name, "quick_status": q.status.value,
                      "paper_status": p.status.value,
                      **{f"quick_{m}": q.objective(m) for m in ("f_perf_adj", "f_gen_adj")},
                      **{f"paper_{m}": p.objective(m) for m in ("f_perf_adj", "f_gen_adj")},
                      "quick_cpu_s": q.extra.get("cpu_s", 0.0),
                      "paper_cpu_s": p.extra.get("cpu_s", 0.0),
                      "paper_per_seed": {m: list(p.per_seed.get(m, ()))
                                         for m in ("f_perf", "f_gen")}})
    from metapg_gp.formulas import readable_many

    formulas = dict(zip([name for name, _ in graphs],
                        readable_many([g for _, g in graphs]), strict=True))
    return {"table": table, "spearman": spearman(table),
            "agreement": agreement(table, learned=args.learned, resamples=args.resamples,
                                   seed=args.seed),
            "seeds": list(seeds), "paper_protocol": outcomes[n].record.protocol,
            "quick_protocol": outcomes[0].record.protocol, "formulas": formulas}


def spearman(table: list[dict[str, Any]]) -> dict[str, tuple[float, float]]:
    """Spearman's rho and its p-value between the budgets, per adjusted score."""
    from scipy.stats import spearmanr

    out = {}
    for m in ("f_perf_adj", "f_gen_adj"):
        res = spearmanr([r[f"quick_{m}"] for r in table], [r[f"paper_{m}"] for r in table])
        out[m] = (float(res.statistic), float(res.pvalue))
    return out


def mean_pair_rho(rows: list[list[float]]) -> float | None:
    """Mean Spearman rho between the columns (seeds) of ``rows`` (losses x seeds), taken
    pair by pair; None with fewer than 3 rows or 2 columns."""
    from itertools import combinations

    from scipy.stats import spearmanr

    if len(rows) < 3 or min(len(r) for r in rows) < 2:
        return None
    k = min(len(r) for r in rows)
    rhos = [spearmanr([r[a] for r in rows], [r[b] for r in rows]).statistic
            for a, b in combinations(range(k), 2)]
    rhos = [float(r) for r in rhos if r == r]
    return sum(rhos) / len(rhos) if rhos else None


def bootstrap_rho(q: Any, p: Any, rng: Any, resamples: int) -> list[float]:
    """Spearman's rho of ``resamples`` bootstrap resamples of the pairs (undefined ones,
    from a resample of ties, dropped)."""
    from scipy.stats import spearmanr

    boot = [spearmanr(q[i], p[i]).statistic
            for i in (rng.integers(0, len(q), len(q)) for _ in range(resamples))]
    return [float(b) for b in boot if b == b]


def percentile_interval(boot: list[float]) -> list[float] | None:
    """The 95 % percentile interval of ``boot`` (None when empty)."""
    import numpy as np

    return [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))] if boot \
        else None


def agreement(table: list[dict[str, Any]], *, learned: float = 0.5, resamples: int = 2000,
              seed: int = 0) -> dict[str, dict[str, Any]]:
    """Per adjusted score: rho's bootstrap interval, the separation (AUC) of the losses that
    learn at the paper budget from the rest, rho among those that learn, and the paper
    budget's own retest rho among them (see the module docstring)."""
    import numpy as np
    from scipy.stats import spearmanr

    rng = np.random.default_rng(seed)
    good = np.array([r["paper_f_perf_adj"] >= learned for r in table], dtype=bool)
    out: dict[str, dict[str, Any]] = {}
    for m, per_seed in (("f_perf_adj", "f_perf"), ("f_gen_adj", "f_gen")):
        q = np.array([r[f"quick_{m}"] for r in table], dtype=float)
        p = np.array([r[f"paper_{m}"] for r in table], dtype=float)
        boot = bootstrap_rho(q, p, rng, resamples)
        pos, neg = q[good], q[~good]
        auc = (float(((pos[:, None] > neg[None, :]) + 0.5 * (pos[:, None] == neg[None, :]))
                     .mean()) if len(pos) and len(neg) else None)
        inside = (float(spearmanr(q[good], p[good]).statistic) if good.sum() >= 4 else None)
        inside_boot = bootstrap_rho(q[good], p[good], rng, resamples) if inside is not None \
            else []
        rows = [r["paper_per_seed"][per_seed] for r, g in zip(table, good)
                if g and r["paper_per_seed"].get(per_seed)]
        retest = mean_pair_rho(rows)
        k = min((len(r) for r in rows), default=0)  # the seeds the retest rho pairs
        reliability = (k * retest / (1 + (k - 1) * retest)
                       if retest is not None and retest > 0 and k else None)
        out[m] = {"rho_interval": percentile_interval(boot),
                  "learned": int(good.sum()), "auc": auc, "rho_learned": inside,
                  "rho_learned_interval": percentile_interval(inside_boot),
                  "retest_rho_learned": retest, "reliability_learned": reliability}
    return out


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def format_result(res: dict[str, Any], args: Args) -> str:
    t = res["table"]
    lines = [f"{len(t)} losses on {args.env}, seeds {res['seeds']}: {args.quick_budget} "
             f"budget (protocol {res['quick_protocol']}, the 'quick' columns) vs "
             f"{args.paper_budget} budget (protocol {res['paper_protocol']})",
             *[f"Spearman rho of {m}: {rho:.3f} (p = {p:.2g})"
               for m, (rho, p) in res["spearman"].items()], ""]
    for m, a in res["agreement"].items():
        lo_hi, inner = a["rho_interval"], a["rho_learned_interval"]
        lines.append(
            f"{m}: rho 95% bootstrap interval "
            f"[{_fmt(lo_hi and lo_hi[0])}, {_fmt(lo_hi and lo_hi[1])}]; "
            f"{a['learned']} losses learn at the paper budget (f_perf_adj >= {args.learned}): "
            f"separation AUC {_fmt(a['auc'])}, rho among them {_fmt(a['rho_learned'])} "
            f"[{_fmt(inner and inner[0])}, {_fmt(inner and inner[1])}], "
            f"the paper budget's retest rho among them {_fmt(a['retest_rho_learned'])} "
            f"(reliability of its {len(res['seeds'])}-seed ranking "
            f"{_fmt(a['reliability_learned'])})")
    lines += ["",
             f"{'loss':<15}{'quick perf':>11}{'paper perf':>11}{'quick gen':>11}"
             f"{'paper gen':>11}  status"]
    for r in t:
        status = "ok" if r["quick_status"] == r["paper_status"] == "ok" else \
            f"{r['quick_status']}/{r['paper_status']}"
        lines.append(f"{r['loss']:<15}{r['quick_f_perf_adj']:>11.3f}"
                     f"{r['paper_f_perf_adj']:>11.3f}{r['quick_f_gen_adj']:>11.3f}"
                     f"{r['paper_f_gen_adj']:>11.3f}  {status}")
    cpu_q = sum(r["quick_cpu_s"] for r in t)
    cpu_p = sum(r["paper_cpu_s"] for r in t)
    lines.append(f"CPU: quick {cpu_q:.0f} s, paper {cpu_p:.0f} s "
                 f"({cpu_p / max(cpu_q, 1e-9):.1f}x)")
    lines += ["", "formulas of the mutants:"]
    for name, f in res.get("formulas", {}).items():
        if name.startswith("mutant"):
            lines += [f"{name}:", *[f"  {v}" for v in f.values()]]
    return "\n".join(lines)


def _plot(res: dict[str, Any], path: Path) -> Path:
    from metapg_gp.reports.plots import new_figure, save_figure

    fig = new_figure(2)
    for j, m in enumerate(("f_perf_adj", "f_gen_adj")):
        ax = fig.add_subplot(1, 2, j + 1)
        ok = [r for r in res["table"] if r["quick_status"] == r["paper_status"] == "ok"]
        ax.scatter([r[f"quick_{m}"] for r in ok], [r[f"paper_{m}"] for r in ok], s=14)
        for r in ok:
            if not r["loss"].startswith("mutant"):
                ax.annotate(r["loss"], (r[f"quick_{m}"], r[f"paper_{m}"]), fontsize=6)
        rho, p = res["spearman"][m]
        ax.set(xlabel=f"quick budget {m}", ylabel=f"paper budget {m}",
               title=f"Spearman rho {rho:.2f} (p={p:.1g}); failures not drawn")
        ax.grid(alpha=0.3)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    args = parse_settings(Args, argv, __doc__)
    res = run(args)
    text = format_result(res, args)
    print(text)
    rerun = command("bench_proxy", args)
    print(f"command: {rerun}")
    if args.out:
        import json

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "proxy.json").write_text(json.dumps(res, indent=1) + "\n")
        (out / "proxy.txt").write_text(text + f"\ncommand: {rerun}\n")
        print(f"wrote {_plot(res, out / 'proxy.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
