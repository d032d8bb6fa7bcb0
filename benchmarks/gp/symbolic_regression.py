"""Symbolic regression: MetaPG's DAG search against DEAP's classic tree GP at the same budget.
Run: ``python benchmarks/bench_gp.py`` or ``metapg bench gp`` (``--runs 2 --budget 500
--functions nguyen-1`` for a smoke run); ``--part settings`` chooses each method's settings on
functions that are never reported (``settings_search.py``), ``--settings FILE`` runs with them.

# what is measured
- for each function (Nguyen-1..8, DEAP's 1-D ``salustowicz_1d`` and ``unwrapped_ball``; see
  ``problems.py``) and each method, ``runs`` independent runs (seeds ``seed`` ..
  ``seed + runs - 1``), each stopped at its first success or when ``budget`` evaluations are
  spent:
  - ``dag``, ``dag-dedup``, ``dag-cgp``, ``dag-rel``, ``dag-cx``, ``dag-es``, ``dag-es-rel``:
    LossGraphs in the ``"symbolic"`` language (``primitives/symbolic.py``) under the
    library's loops and operators, from the paper's App. B mutation and NSGA-II (``dag``) to
    Miller's (1 + lambda)-ES with active mutation (``dag-es``); ``methods.py`` lists them;
  - ``tree``: DEAP's tree GP with Koza's settings on the same operations (``tree_search.py``);
  - ``--constants``: the tree gets ephemeral random constants ``U[-1, 1]``, the DAG a constant
    input ``c`` drawn from ``U[-1, 1]`` per run.
- an evaluation is the first time a run scores an expression; repeats (the same expression,
  hash-consed, for both methods alike) are answered from a cache and not counted
  (``evaluations.py``).
- success: a hit on every point, i.e. max absolute error < ``hit`` (0.01, Uy et al. 2011) on
  the function's sample; success rate over the runs.
- median best RMSE over the runs (each run's smallest RMSE), with the quartiles.
- evaluations to success: the evaluation count at the first success, median over the
  successful runs.
- cache hits: the share of candidates answered from the cache; distinct expressions in the
  last population (median over runs; a sign of collapse when small); CPU seconds and CPU
  milliseconds per evaluation.
- a run also ends after ``max_candidates x budget`` candidates (every offspring of every
  method, evaluated or cached, the tree's unchanged copies included), so a stalled population
  of clones cannot spin for ever; ``capped runs`` counts the runs it ended.
- per method over all functions: pooled successes with Fisher's exact p (two-sided) against
  the tree GP's, the functions on which its median best RMSE is lower than the tree's, CPU per
  evaluation, and how its runs ended (success / budget / cap); then the search issue's targets.

# resuming
With ``--out``, each run is written to ``OUT/cells/`` as it ends (``runlog.py``): a killed
benchmark or settings search, re-run with the same command, reuses the finished runs of the
same settings and runs the rest.
"""

from __future__ import annotations

import shlex
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.settings import command, parse_settings
from metapg_gp.train.runtime import torch_threads
from primitives.symbolic import register_symbolic

from . import report, settings_search
from .dag_search import DagSettings
from .methods import METHODS, Defaults, RunResult, load_settings, method_settings, run_one
from .problems import NAMES, SETTINGS_NAMES, make_problem
from .runlog import CellLog, cell_config
from .tree_search import TreeSettings

PARTS = ("benchmark", "settings")


@dataclass
class Args:
    """Benchmark settings."""

    part: str = "benchmark"
    """benchmark (the reported functions) or settings (choose settings on the others)"""
    runs: int = 30
    """independent runs per function and method (per grid point with --part settings)"""
    budget: int = 5000
    """evaluations per run (distinct expressions)"""
    functions: str = "all"
    """comma-separated names, or all (the reported ones; with --part settings the settings ones)"""
    methods: str = "dag,dag-dedup,tree"
    """comma-separated: dag, dag-dedup, dag-cgp, dag-rel, dag-cx, dag-es, dag-es-rel, tree"""
    seed: int = 0
    """run k uses seed + k (every method)"""
    hit: float = 0.01
    """success: max absolute error below this on every point"""
    settings: str = ""
    """settings.json files from --part settings, comma-separated (their methods' settings
    replace the defaults)"""
    constants: bool = False
    """ephemeral random constants for the tree, a constant input c for the DAG"""
    dag_population: int = 100
    dag_size: int = 16
    """nodes per graph, inputs and output included"""
    dag_tournament: int = 2
    """entrants per parent tournament of dag-cgp, dag-rel and dag-cx"""
    es_lambda: int = 4
    """offspring per generation of dag-es and dag-es-rel"""
    tree_population: int = 500
    max_candidates: int = 5
    """stop a run after this many candidates per unit of budget (a population of clones)"""
    grid_sizes: tuple[int, ...] = (16, 32)
    """--part settings: graph sizes tried"""
    grid_populations: tuple[int, ...] = (50, 100)
    """--part settings: NSGA-II populations tried"""
    grid_tournaments: tuple[int, ...] = (2, 4)
    """--part settings: tournament sizes tried (dag-cgp, dag-rel, dag-cx)"""
    grid_lambdas: tuple[int, ...] = (1, 4, 8)
    """--part settings: ES lambdas tried"""
    grid_tree_populations: tuple[int, ...] = (100, 500)
    """--part settings: tree populations tried"""
    merge: str = ""
    """runs.csv files of earlier runs or folders of them (a running benchmark's OUT/cells),
    comma-separated: report their finished runs together, run nothing"""
    out: str = ""
    """directory for the outputs (empty: print only); each finished run is kept in OUT/cells/
    and a later command with the same --out reuses the runs of the same settings (resume)"""


def _functions(args: Args) -> list[str]:
    allowed = SETTINGS_NAMES if args.part == "settings" else NAMES
    functions = list(allowed) if args.functions == "all" else args.functions.split(",")
    bad = [f for f in functions if f not in allowed]
    if bad:
        kind = "settings" if args.part == "settings" else "reported"
        raise SystemExit(f"{bad[0]!r} is not a {kind} function; expected one of: "
                         f"{', '.join(allowed)}")
    return functions


def _defaults(args: Args) -> Defaults:
    return Defaults(args.dag_population, args.dag_size, args.dag_tournament, args.es_lambda,
                    args.tree_population)


def _runs(function: str, method: str, settings: DagSettings | TreeSettings, args: Args,
          log: CellLog | None = None) -> tuple[list[RunResult], int]:
    """The cell's runs, each kept in ``log`` as it ends, and how many came from ``log``."""
    problem = make_problem(function)
    done = log.finished() if log else {}
    runs, reused = [], 0
    for seed in range(args.seed, args.seed + args.runs):
        if seed in done:
            reused += 1
        else:
            done[seed] = run_one(problem, method, seed, settings, budget=args.budget,
                                 hit=args.hit, max_candidates=args.max_candidates * args.budget)
            if log:
                log.add(done[seed])
        runs.append(done[seed])
    return runs, reused


def _log(function: str, method: str, settings: DagSettings | TreeSettings, args: Args
         ) -> CellLog | None:
    """The cell's run log under ``--out`` (none without ``--out``)."""
    if not args.out:
        return None
    return CellLog(Path(args.out), cell_config(
        function, method, settings, budget=args.budget, hit=args.hit,
        max_candidates=args.max_candidates * args.budget))


def _settings_part(args: Args, functions: list[str], methods: list[str]) -> int:
    grids = {m: settings_search.grid(m, args.grid_sizes, args.grid_populations,
                                     args.grid_tournaments, args.grid_lambdas,
                                     args.grid_tree_populations) for m in methods}
    print(f"settings search on {', '.join(functions)}: {args.runs} runs x {args.budget} "
          f"evaluations per grid point; {sum(len(g) for g in grids.values())} points")

    def cell(function: str, method: str, point: Mapping[str, int]) -> list[RunResult]:
        settings = method_settings(method, _defaults(args), {method: point}, args.constants)
        return _runs(function, method, settings, args, _log(function, method, settings, args))[0]

    line = command("bench_gp", args)

    def save(chosen: dict[str, dict[str, int]], rows: list[dict[str, Any]]) -> None:
        if args.out:
            settings_search.write(Path(args.out), chosen, rows, {
                "command": line, "functions": functions, "runs": args.runs,
                "budget": args.budget, "seeds": [args.seed, args.seed + args.runs - 1],
                "hit": args.hit, "max_candidates": args.max_candidates,
                "constants": args.constants})

    cpu = time.process_time()
    with torch_threads(1):
        chosen, _ = settings_search.choose(methods, functions, grids, cell, on_method=save)
    print("\nchosen: " + "; ".join(f"{m} {chosen[m]}" for m in methods))
    print(f"CPU {time.process_time() - cpu:.0f} s")
    if args.out:
        print(f"wrote {args.out}/settings.json, settings.md (after each method)")
    print(f"\nre-run: {line}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry (``metapg bench gp`` passes its remaining arguments here).

    Args:
        argv: Command-line arguments (default: ``sys.argv[1:]``).
    """
    args = parse_settings(Args, argv, __doc__)
    if args.part not in PARTS:
        raise SystemExit(f"unknown part {args.part!r}; expected one of: {', '.join(PARTS)}")
    methods = args.methods.split(",")
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SystemExit(f"unknown method {bad[0]!r}; expected one of: {', '.join(METHODS)}")
    if args.merge:
        merged = report.read_runs(args.merge.split(","))
        cells: dict[tuple[str, str], list[RunResult]] = {}
        for r in merged:
            cells.setdefault((r.function, r.method), []).append(r)
        _report(merged, [report.summarize(c) for c in cells.values()], args, None)
        return 0
    functions = _functions(args)
    register_symbolic()
    if args.part == "settings":
        return _settings_part(args, functions, methods)
    chosen = load_settings(args.settings) if args.settings else {}
    plan = {m: method_settings(m, _defaults(args), chosen, args.constants) for m in methods}
    print(f"symbolic regression, {args.runs} runs x {args.budget} evaluations, hit < "
          f"{args.hit} on every point, a run stops after {args.max_candidates} x budget "
          f"candidates; constants: {'yes' if args.constants else 'no'}")
    for m, setting in plan.items():
        print(f"  {m}: {setting}" + (f"  (from {args.settings})" if m in chosen else ""))
    wall, cpu = time.perf_counter(), time.process_time()
    results: list[RunResult] = []
    summaries: list[report.Summary] = []
    with torch_threads(1):
        for function in functions:
            for method in methods:
                log = _log(function, method, plan[method], args)
                cell, reused = _runs(function, method, plan[method], args, log)
                results += cell
                summaries.append(report.summarize(cell))
                last = summaries[-1]
                print(f"  {function:<15} {method:<10} {last.successes}/{last.runs} successes, "
                      f"median best RMSE {last.median_best_rmse:.3g}, {last.cpu_s:.0f} CPU s"
                      + (f" ({reused} runs from {log.path})" if log and reused else ""),
                      flush=True)
    _report(results, summaries, args,
            (time.perf_counter() - wall, time.process_time() - cpu))
    return 0


def _rerun(args: Args) -> str:
    """The command that writes this report again: with ``--merge`` only the files merged
    and the output folder (no other setting applies to a merge)."""
    if args.merge:
        merged = ["--merge", args.merge, *(["--out", args.out] if args.out else [])]
        return f"python benchmarks/bench_gp.py {shlex.join(merged)}"
    return command("bench_gp", args)


def _report(results: list[RunResult], summaries: list[report.Summary], args: Args,
            spent: tuple[float, float] | None) -> None:
    """Print the tables and the targets; write the outputs under ``args.out``."""
    print()
    print(report.format_table(report.COLUMNS, report.table_rows(summaries)))
    per_method = report.method_summaries(results, summaries)
    print("\nsuccesses over all functions: "
          + ", ".join(f"{m.method} {m.successes}/{m.runs}" for m in per_method))
    print()
    print(report.format_table(report.METHOD_COLUMNS, report.method_rows(per_method)))
    for line in report.targets(per_method):
        print(f"target {line}")
    if spent is not None:
        print(f"wall {spent[0]:.0f} s, CPU {spent[1]:.0f} s")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        report.write_csv(out / "runs.csv", results)
        report.write_csv(out / "summary.csv", summaries)
        (out / "table.md").write_text(
            report.markdown_table(report.COLUMNS, report.table_rows(summaries)) + "\n\n"
            + report.markdown_table(report.METHOD_COLUMNS, report.method_rows(per_method))
            + f"\n\nRe-run: `{_rerun(args)}`\n")
        report.plot(summaries, out / "success_and_error.png")
        print(f"wrote {out}/runs.csv, summary.csv, table.md, success_and_error.png")
    print(f"\nre-run: {_rerun(args)}")
    sys.stdout.flush()
