"""Which cheap rung stands in for an env's paper budget? The fidelity study a ladder is chosen
from (``metapg bench fidelity``; the Walker discovery issue, item 1).

Run: ``python benchmarks/bench_fidelity.py --run-dir runs/fidelity --out DIR`` (cells live in
the run store, so a killed run resumes at the cell; re-running a finished study prints its
table in seconds).

# what is measured
Candidates: the zoo losses of :data:`FIDELITY_LOSSES` and ``mutants`` seeded random App. B
mutants of the padded SAC warm start (distinct valid fingerprints, as ``bench_proxy``).
Each is evaluated, without a hurdle, on the same ``seeds`` training seeds (S_train: 0, 1, ...)
at every cheap rung of ``rungs`` (budget names) and at the ``reference`` budget (the paper's).
The reference is costly, so it is run for every candidate that *learns at a rung*
(f_perf_adj >= ``rung_learned`` at any rung), every zoo loss, and at least ``non_learners``
candidates that learn at no rung (those with the highest mean rung score, the likeliest false
negatives). Per rung, printed: CPU-s per candidate (mean over its records) and how many times
cheaper than the reference it is; the *separation* AUC: the probability that a candidate that
learns at the reference (f_perf_adj >= ``learned``) outranks one that does not at this rung,
over the candidates with a reference; the false negatives at ``rung_learned`` (reference
learners that this rung calls non-learners); Spearman's rho among the reference learners; and
the reference's own retest rho among them (two single-seed scores; its reliability on all
seeds by Spearman-Brown), the ceiling of any rung's rho. Failed evaluations take the failure
score (below every working one).

Stages (``--stage``), all on one store: ``zoo-reference`` runs the zoo's reference cells (the
long ones, started first); ``rungs`` the cheap rungs of every candidate; ``reference`` the
chosen reference cells (needs every rung cell); ``all`` the three in that order, then the
table; ``table`` trains nothing and prints what the store holds (a missing cell is
``pending``).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from benchmarks.bench_proxy import bootstrap_rho, candidates, mean_pair_rho, percentile_interval
from benchmarks.settings import command, parse_settings

Stage = Literal["all", "zoo-reference", "rungs", "reference", "table"]


@dataclasses.dataclass
class Args:
    """Benchmark settings."""

    env: str = "walker"
    """registered env name"""
    seeds: int = 2
    """training seeds per cell (S_train 0 .. n-1, the same at every rung)"""
    mutants: int = 20
    """random mutants of the padded SAC warm start, beside the zoo losses"""
    seed: int = 0
    """seed of the mutants"""
    rungs: tuple[str, ...] = ("medium", "walker-small-60", "walker-paper-50")
    """budgets of the cheap rungs, cheapest first"""
    reference: str = "paper"
    """the budget the rungs stand in for"""
    learned: float = 0.2
    """reference f_perf_adj at or above which a candidate learns"""
    rung_learned: float = 0.1
    """rung f_perf_adj at or above which a candidate learns at that rung"""
    non_learners: int = 6
    """candidates that learn at no rung given a reference cell anyway (false negatives)"""
    stage: Stage = "all"
    """what to run (see the module docstring)"""
    workers: int = 1
    """evaluation workers"""
    backend: str = "serial"
    """serial, process or ray"""
    run_dir: str = "runs/fidelity"
    """run store of the cells (a killed run resumes from it)"""
    out: str = ""
    """folder for fidelity.json and fidelity.txt (empty: print only)"""
    evaluator: str = ""
    """evaluator import path (default: the real evaluate; tests pass the surrogate)"""
    resamples: int = 2000
    """bootstrap resamples for rho's interval"""


FIDELITY_LOSSES = ("walker_perf", "walker_gen_targ", "cartpole_perf", "cartpole_gen",
                   "pendulum_perf", "pendulum_gen", "sac", "walker_gen")
"""The zoo losses of the study (the paper's six RWRL and Gym losses, our reading of the Walker
generalizer and the warm start), the likeliest learners first: the reference runs in this
order."""


class Study:
    """The candidates, the cells' specs and the store of one fidelity study."""

    def __init__(self, args: Args) -> None:
        from metapg_gp.search.tasks import DEFAULT_EVALUATOR, EvalSpec

        self.args = args
        self.graphs = candidates(FIDELITY_LOSSES, args.mutants, args.seed)
        seeds = tuple(range(args.seeds))
        # the options of a ladder rung's spec (hurdle off, protocol named), so that a search
        # over the same seeds can read these cells with --cache-from
        def spec(budget: str) -> EvalSpec:
            from metapg_gp.scoring.budgets import get_budget

            protocol = get_budget(budget).spec(args.env).protocol
            return EvalSpec(env=args.env, seeds=seeds, budget=budget,
                            evaluator=args.evaluator or DEFAULT_EVALUATOR, phase="fidelity",
                            options={"kappa": 1.0, "hurdle": False, "threads": 1,
                                     "protocol": protocol})

        self.rung_specs = [spec(b) for b in args.rungs]
        self.reference_spec = spec(args.reference)

    def cells(self, cache: Any, names: Sequence[str], specs: Sequence[Any], *,
              train: bool) -> dict[tuple[str, str], Any]:
        """The records of ``names`` x ``specs`` (``(name, budget)`` -> record), trained in
        that order (candidate-major) when ``train``, else only those stored."""
        from metapg_gp.search.cache import Pending

        by_name = dict(self.graphs)
        pairs = [(n, s) for n in names for s in specs]
        if train:
            outcomes = cache([by_name[n] for n, _ in pairs], specs=[s for _, s in pairs],
                             on_item=lambda o: print(
                                 f"  {o.record.budget} {o.source} {o.record.status.value} "
                                 f"f_perf_adj {o.record.objective('f_perf_adj'):.3f} "
                                 f"({o.record.extra.get('cpu_s', 0.0):.0f} CPU-s)",
                                 file=sys.stderr, flush=True))
            return {(n, s.budget): o.record for (n, s), o in zip(pairs, outcomes, strict=True)}
        out = {}
        for n, s in pairs:
            got = cache.prepare(by_name[n], generation=0, spec=s)
            if not isinstance(got, Pending):
                out[(n, s.budget)] = got.record
        return out

    def reference_set(self, rung_cells: dict[tuple[str, str], Any]) -> list[str] | None:
        """The candidates given a reference cell (see the module docstring), or None while a
        rung cell is missing."""
        a = self.args
        names = [n for n, _ in self.graphs]
        if any((n, b) not in rung_cells for n in names for b in a.rungs):
            return None
        def score(n: str) -> list[float]:
            return [rung_cells[(n, b)].objective("f_perf_adj") for b in a.rungs]
        learners = [n for n in names if max(score(n)) >= a.rung_learned]
        rest = sorted((n for n in names if n not in learners),
                      key=lambda n: -sum(score(n)) / len(a.rungs))  # stable: order kept
        rest_zoo = [n for n in rest if n in FIDELITY_LOSSES]
        extra = [n for n in rest if n not in FIDELITY_LOSSES][:max(0, a.non_learners
                                                                   - len(rest_zoo))]
        chosen = set(learners) | set(FIDELITY_LOSSES) | set(extra)
        return [n for n in names if n in chosen]


def run(args: Args) -> dict[str, Any]:
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.cache import CachedEvaluation
    from metapg_gp.search.store import RunStore

    study = Study(args)
    names = [n for n, _ in study.graphs]
    run_dir = Path(args.run_dir)
    fresh = not (run_dir / "run.sqlite").exists()
    if fresh and args.stage == "table":
        from metapg_gp.errors import ConfigError

        raise ConfigError(f"{run_dir} holds no fidelity study yet (run a stage first)")
    store = (RunStore.create(run_dir, {"format": "metapg-fidelity/1"}) if fresh
             else RunStore.open(run_dir, readonly=args.stage == "table"))
    with store, make_backend(args.backend, workers=args.workers) as be:
        cache = CachedEvaluation(study.reference_spec, store=store, map=be.map)
        ref = [study.reference_spec]
        if args.stage in ("all", "zoo-reference"):
            study.cells(cache, list(FIDELITY_LOSSES), ref, train=True)
        rung_cells = study.cells(cache, names, study.rung_specs,
                                 train=args.stage in ("all", "rungs"))
        chosen = study.reference_set(rung_cells)
        if args.stage in ("all", "reference"):
            if chosen is None:
                from metapg_gp.errors import ConfigError

                raise ConfigError("the reference cells are chosen from the rung cells: run "
                                  "--stage rungs first")
            study.cells(cache, chosen, ref, train=True)
        ref_cells = study.cells(cache, names, ref, train=False)
    from metapg_gp.formulas import readable_many

    mutants = [(n, g) for n, g in study.graphs if n not in FIDELITY_LOSSES]
    formulas = dict(zip([n for n, _ in mutants], readable_many([g for _, g in mutants]),
                        strict=True))
    return summarize(args, names, rung_cells, ref_cells, chosen) | {"formulas": formulas}


def _auc(pos: Sequence[float], neg: Sequence[float]) -> float | None:
    """P(a positive outranks a negative), ties counting half; None without both."""
    if not pos or not neg:
        return None
    wins = sum((p > n) + 0.5 * (p == n) for p in pos for n in neg)
    return wins / (len(pos) * len(neg))


def summarize(args: Args, names: Sequence[str], rung_cells: dict[tuple[str, str], Any],
              ref_cells: dict[tuple[str, str], Any], chosen: Sequence[str] | None
              ) -> dict[str, Any]:
    """The study's table and per-rung figures from its records (any cell may be missing)."""
    import numpy as np
    from scipy.stats import spearmanr

    rng = np.random.default_rng(args.seed)
    ref_b = args.reference

    def perf(rec: Any) -> float:
        return float(rec.objective("f_perf_adj"))

    rows = []
    for n in names:
        # None while the choice is not made (a rung cell is missing)
        row: dict[str, Any] = {"loss": n,
                               "reference_chosen": None if chosen is None else n in chosen}
        for b in (*args.rungs, ref_b):
            rec = rung_cells.get((n, b)) or ref_cells.get((n, b))
            row[b] = None if rec is None else {
                "status": rec.status.value, "f_perf_adj": perf(rec),
                "f_gen_adj": float(rec.objective("f_gen_adj")),
                "cpu_s": float(rec.extra.get("cpu_s", 0.0)),
                "per_seed": {m: list(rec.per_seed.get(m, ())) for m in ("f_perf", "f_gen")}}
        rows.append(row)
    with_ref = [r for r in rows if r[ref_b] is not None]
    good = [r for r in with_ref if r[ref_b]["f_perf_adj"] >= args.learned]
    ref_cpu = [r[ref_b]["cpu_s"] for r in with_ref]
    per_seed = [r[ref_b]["per_seed"]["f_perf"] for r in good if r[ref_b]["per_seed"]["f_perf"]]
    retest = mean_pair_rho(per_seed)
    k = min((len(s) for s in per_seed), default=0)
    reliability = (k * retest / (1 + (k - 1) * retest)
                   if retest is not None and retest > 0 and k else None)
    rungs = []
    for b in args.rungs:
        done = [r for r in rows if r[b] is not None]
        both = [r for r in with_ref if r[b] is not None]
        pos = [r[b]["f_perf_adj"] for r in both if r[ref_b]["f_perf_adj"] >= args.learned]
        neg = [r[b]["f_perf_adj"] for r in both if r[ref_b]["f_perf_adj"] < args.learned]
        inner = [r for r in both if r[ref_b]["f_perf_adj"] >= args.learned]
        q = np.array([r[b]["f_perf_adj"] for r in inner], dtype=float)
        p = np.array([r[ref_b]["f_perf_adj"] for r in inner], dtype=float)
        rho = float(spearmanr(q, p).statistic) if len(inner) >= 4 else None
        boot = bootstrap_rho(q, p, rng, args.resamples) if rho is not None else []
        cpu = [r[b]["cpu_s"] for r in done]
        mean_cpu = sum(cpu) / len(cpu) if cpu else None
        rungs.append({
            "budget": b, "cells": len(done), "cpu_s_per_candidate": mean_cpu,
            "cheaper": (sum(ref_cpu) / len(ref_cpu) / mean_cpu
                        if ref_cpu and mean_cpu else None),
            "learn_here": sum(r[b]["f_perf_adj"] >= args.rung_learned for r in done),
            "auc": _auc(pos, neg), "positives": len(pos), "negatives": len(neg),
            "false_negatives": sum(x < args.rung_learned for x in pos),
            "rho_learned": rho,
            "rho_learned_interval": percentile_interval(boot) if boot else None})
    return {"rows": rows, "rungs": rungs, "seeds": list(range(args.seeds)),
            "reference": {"budget": ref_b, "cells": len(with_ref), "learned": len(good),
                          "cpu_s_per_candidate": (sum(ref_cpu) / len(ref_cpu)
                                                  if ref_cpu else None),
                          "retest_rho_learned": retest, "reliability_learned": reliability},
            "chosen": list(chosen) if chosen is not None else None}


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def format_result(res: dict[str, Any], args: Args) -> str:
    ref = res["reference"]
    lines = [f"{len(res['rows'])} candidates on {args.env}, seeds {res['seeds']}, no hurdle; "
             f"reference budget {ref['budget']}: {ref['cells']} cells, {ref['learned']} learn "
             f"(f_perf_adj >= {args.learned}), {_fmt(ref['cpu_s_per_candidate'], '.0f')} "
             f"CPU-s per candidate; its retest rho among them "
             f"{_fmt(ref['retest_rho_learned'])} (reliability of the {len(res['seeds'])}-seed "
             f"score {_fmt(ref['reliability_learned'])})", "",
             f"{'rung':<18}{'cells':>6}{'CPU-s':>8}{'cheaper':>9}{'learn':>7}{'AUC':>7}"
             f"{'(+/-)':>8}{'false neg':>11}{'rho learners':>14}  interval"]
    for r in res["rungs"]:
        iv = r["rho_learned_interval"]
        lines.append(
            f"{r['budget']:<18}{r['cells']:>6}{_fmt(r['cpu_s_per_candidate'], '.0f'):>8}"
            f"{_fmt(r['cheaper'], '.1f') + ('x' if r['cheaper'] else ''):>9}"
            f"{r['learn_here']:>7}{_fmt(r['auc']):>7}"
            f"{str(r['positives']) + '/' + str(r['negatives']):>8}{r['false_negatives']:>11}"
            f"{_fmt(r['rho_learned']):>14}  "
            f"[{_fmt(iv and iv[0])}, {_fmt(iv and iv[1])}]")
    lines += ["", f"'learn': candidates with f_perf_adj >= {args.rung_learned} at the rung; "
              f"'false neg': reference learners under {args.rung_learned} at the rung", ""]
    budgets = (*args.rungs, ref["budget"])
    lines.append(f"{'loss':<17}" + "".join(f"{b[:16]:>17}" for b in budgets)
                 + "   (f_perf_adj / f_gen_adj)")
    for row in res["rows"]:
        cells = []
        for b in budgets:
            c = row[b]
            unchosen = b == ref["budget"] and row["reference_chosen"] is False
            cells.append(("not chosen" if unchosen else "pending") if c is None else
                         f"{c['f_perf_adj']:.3f}/{c['f_gen_adj']:.3f}"
                         + ("" if c["status"] == "ok" else "!"))
        lines.append(f"{row['loss']:<17}" + "".join(f"{c:>17}" for c in cells))
    lines.append("('!': a failed evaluation, given the failure score)")
    if res.get("formulas"):
        lines += ["", "formulas of the mutants:"]
        for name, f in res["formulas"].items():
            lines += [f"{name}:", *[f"  {v}" for v in f.values()]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_settings(Args, argv, __doc__)
    from metapg_gp.errors import ConfigError

    try:
        res = run(args)
    except ConfigError as exc:  # one line, exit 2, as the metapg commands
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    text = format_result(res, args)
    rerun = command("bench_fidelity", args)
    print(text)
    print(f"command: {rerun}")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "fidelity.json").write_text(json.dumps(res, indent=1) + "\n")
        (out / "fidelity.txt").write_text(text + f"\ncommand: {rerun}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
