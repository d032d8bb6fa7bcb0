"""Symbolic regression: MetaPG's DAG search against DEAP's classic tree GP at the same budget.
Run: ``python benchmarks/bench_gp.py`` or ``metapg bench gp`` (``--runs 2 --budget 500
--functions nguyen-1`` for a smoke run).

# what is measured
- for each function (Nguyen-1..8, DEAP's 1-D ``salustowicz_1d`` and ``unwrapped_ball``; see
  ``problems.py``) and each method, ``runs`` independent runs (seeds ``seed`` ..
  ``seed + runs - 1``), each stopped at its first success or when ``budget`` evaluations are
  spent:
  - ``dag``: LossGraphs in the ``"symbolic"`` language (``primitives/symbolic.py``), the
    paper's App. B mutation, NSGA-II on (RMSE, active nodes), Algorithm 1 as the library runs
    it (``dag_search.py``);
  - ``dag-dedup``: the same with one individual per expression in P ∪ Q before selection (a
    variant of this benchmark, to show where ``dag`` stalls);
  - ``dag-cgp``: the operators of Cartesian GP practice that the library offers
    (``EvolutionConfig(mutation="active", selection="distinct")``): active mutation
    (Goldman & Punch 2013) and one individual per expression, offspring first (neutral drift),
    with a tournament of ``dag_tournament``;
  - ``tree``: DEAP's tree GP with Koza's settings on the same operations (``tree_search.py``).
- an evaluation is the first time a run scores an expression; repeats (the same expression,
  hash-consed, for both methods alike) are answered from a cache and not counted
  (``evaluations.py``).
- success: a hit on every point, i.e. max absolute error < ``hit`` (0.01, Uy et al. 2011) on
  the function's sample; success rate over the runs.
- median best RMSE over the runs (each run's smallest RMSE), with the quartiles.
- evaluations to success: the evaluation count at the first success, median over the
  successful runs.
- cache hits: the share of candidates answered from the cache; distinct expressions in the
  last population (median over runs; a sign of collapse when small); CPU seconds.
- a run also ends after ``max_candidates x budget`` candidates (evaluated or cached), so a
  stalled population of clones cannot spin for ever; ``mean evals`` below ``budget`` in a
  cell without successes shows it.
"""

from __future__ import annotations

import csv
import dataclasses
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from benchmarks.settings import command, parse_settings
from metapg_gp.train.runtime import torch_threads
from primitives.symbolic import register_symbolic

from .dag_search import DagSettings, run_dag
from .evaluations import Evaluations
from .problems import NAMES, Problem, make_problem
from .tree_search import TreeSettings, run_tree

METHODS = ("dag", "dag-dedup", "dag-cgp", "tree")
RMSE_FLOOR = 1e-12  # exact solutions plot here (their RMSE is rounding noise)


@dataclass
class Args:
    """Benchmark settings."""

    runs: int = 30
    """independent runs per function and method"""
    budget: int = 5000
    """evaluations per run (distinct expressions)"""
    functions: str = "all"
    """comma-separated names, or all"""
    methods: str = "dag,dag-dedup,tree"
    """comma-separated: dag, dag-dedup, dag-cgp, tree"""
    seed: int = 0
    """run k uses seed + k (both methods)"""
    hit: float = 0.01
    """success: max absolute error below this on every point"""
    dag_population: int = 100
    dag_size: int = 16
    """nodes per graph, inputs and output included"""
    dag_tournament: int = 2
    """entrants per parent tournament of the dag-cgp method"""
    tree_population: int = 500
    max_candidates: int = 5
    """stop a run after this many candidates per unit of budget (a population of clones)"""
    out: str = ""
    """directory for runs.csv, summary.csv, table.md and the plot (empty: print only)"""


@dataclass(frozen=True)
class RunResult:
    """One run's outcome."""

    function: str
    method: str
    seed: int
    success: bool
    evals_to_success: int | None
    best_rmse: float
    best_max_abs: float
    evaluations: int
    candidates: int
    wall_s: float
    cpu_s: float
    final_distinct: int
    best_expr: str


@dataclass(frozen=True)
class Summary:
    """One function and method over its runs."""

    function: str
    method: str
    runs: int
    successes: int
    median_best_rmse: float
    q1_best_rmse: float
    q3_best_rmse: float
    median_evals_to_success: float | None
    mean_evaluations: float
    cache_hit_rate: float
    median_final_distinct: float
    cpu_s: float


def run_one(problem: Problem, method: str, seed: int, args: Args) -> RunResult:
    """One run of ``method`` on ``problem``.

    Args:
        problem: The target.
        method: ``dag``, ``dag-dedup``, ``dag-cgp`` or ``tree``.
        seed: The run's seed.
        args: Budget and settings.
    """
    evals = Evaluations(problem, args.budget, args.hit, args.max_candidates * args.budget)
    wall, cpu = time.perf_counter(), time.process_time()
    if method == "tree":
        distinct = run_tree(evals, TreeSettings(population=args.tree_population), seed)
    else:
        cgp = method == "dag-cgp"
        distinct = run_dag(evals, DagSettings(
            population=args.dag_population, max_size=args.dag_size,
            dedup=method in ("dag-dedup", "dag-cgp"), mutation="active" if cgp else "paper",
            tournament=args.dag_tournament if cgp else 2), seed)
    return RunResult(problem.name, method, seed, evals.success_at is not None, evals.success_at,
                     evals.best.rmse, evals.best.max_abs, evals.evaluations, evals.candidates,
                     time.perf_counter() - wall, time.process_time() - cpu, distinct,
                     evals.best_expr)


def summarize(results: Sequence[RunResult]) -> Summary:
    """Success rate, best-error quartiles and evaluations to success of one cell.

    Args:
        results: The runs of one function and method.
    """
    best = sorted(r.best_rmse for r in results)
    q = statistics.quantiles(best, n=4, method="inclusive") if len(best) > 1 else best * 3
    hits = [r.evals_to_success for r in results if r.evals_to_success is not None]
    candidates = sum(r.candidates for r in results)
    return Summary(results[0].function, results[0].method, len(results), len(hits),
                   statistics.median(best), q[0], q[2],
                   statistics.median(hits) if hits else None,
                   statistics.fmean(r.evaluations for r in results),
                   1 - sum(r.evaluations for r in results) / max(candidates, 1),
                   statistics.median(r.final_distinct for r in results),
                   sum(r.cpu_s for r in results))


def _fmt_evals(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


COLUMNS = ("function", "method", "success", "median best RMSE [q1, q3]",
           "evals to success (median)", "mean evals", "cache hits", "distinct in last pop.",
           "CPU s")


def table_rows(summaries: Sequence[Summary]) -> list[tuple[str, ...]]:
    """The table's cells, one row per function and method.

    Args:
        summaries: From :func:`summarize`.
    """
    return [(s.function, s.method, f"{s.successes}/{s.runs} ({s.successes / s.runs:.0%})",
             f"{s.median_best_rmse:.3g} [{s.q1_best_rmse:.3g}, {s.q3_best_rmse:.3g}]",
             _fmt_evals(s.median_evals_to_success), f"{s.mean_evaluations:.0f}",
             f"{s.cache_hit_rate:.0%}", f"{s.median_final_distinct:.0f}", f"{s.cpu_s:.0f}")
            for s in summaries]


def format_table(summaries: Sequence[Summary]) -> str:
    """The summary as a fixed-width text table.

    Args:
        summaries: From :func:`summarize`.
    """
    rows = [COLUMNS, *table_rows(summaries)]
    widths = [max(len(r[k]) for r in rows) for k in range(len(COLUMNS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def markdown_table(summaries: Sequence[Summary]) -> str:
    """The summary as a Markdown table.

    Args:
        summaries: From :func:`summarize`.
    """
    rows = [COLUMNS, tuple("---" for _ in COLUMNS), *table_rows(summaries)]
    return "\n".join("| " + " | ".join(r) + " |" for r in rows)


def _write_csv(path: Path, rows: Sequence[object]) -> None:
    dicts = [dataclasses.asdict(r) for r in rows]  # type: ignore[call-overload]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dicts[0]))
        writer.writeheader()
        writer.writerows(dicts)


def plot(summaries: Sequence[Summary], path: Path) -> None:
    """Success rate and median best RMSE (with quartiles) per function, both methods.

    Args:
        summaries: From :func:`summarize`.
        path: PNG to write.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    functions = list(dict.fromkeys(s.function for s in summaries))
    methods = list(dict.fromkeys(s.method for s in summaries))
    cell = {(s.function, s.method): s for s in summaries}
    fig = Figure(figsize=(11, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax_rate, ax_err = fig.subplots(1, 2)
    width = 0.8 / len(methods)
    label = {"dag": "DAG genome + NSGA-II (MetaPG, Alg. 1)",
             "dag-dedup": "DAG genome + NSGA-II, one per expression",
             "dag-cgp": "DAG genome + NSGA-II, active mutation, one per expression",
             "tree": "DEAP tree GP (Koza)"}
    for k, method in enumerate(methods):
        xs = [i + (k - (len(methods) - 1) / 2) * width for i in range(len(functions))]
        cells = [cell[f, method] for f in functions]
        ax_rate.bar(xs, [c.successes / c.runs for c in cells], width, label=label[method])
        med = [max(c.median_best_rmse, RMSE_FLOOR) for c in cells]
        lo = [m - max(c.q1_best_rmse, RMSE_FLOOR) for m, c in zip(med, cells)]
        hi = [max(c.q3_best_rmse, RMSE_FLOOR) - m for m, c in zip(med, cells)]
        ax_err.errorbar(xs, med, yerr=[lo, hi], fmt="o", capsize=3, label=label[method])
    for ax in (ax_rate, ax_err):
        ax.set_xticks(range(len(functions)), functions, rotation=45, ha="right")
    ax_rate.set_title(f"success rate over {summaries[0].runs} runs (every point a hit)")
    ax_rate.set_ylim(0, 1.05)
    ax_rate.legend(loc="upper right", fontsize=8)
    ax_err.set_title("best RMSE of each run: median and quartiles")
    ax_err.set_yscale("log")
    ax_err.set_ylabel(f"RMSE (exact fits drawn at {RMSE_FLOOR:g})")
    fig.savefig(path, dpi=120)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry (``metapg bench gp`` passes its remaining arguments here).

    Args:
        argv: Command-line arguments (default: ``sys.argv[1:]``).
    """
    args = parse_settings(Args, argv, __doc__)
    functions = list(NAMES) if args.functions == "all" else args.functions.split(",")
    methods = args.methods.split(",")
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SystemExit(f"unknown method {bad[0]!r}; expected one of: {', '.join(METHODS)}")
    register_symbolic()
    problems = [make_problem(f) for f in functions]
    print(f"symbolic regression, {args.runs} runs x {args.budget} evaluations, hit < "
          f"{args.hit} on every point; dag: population {args.dag_population}, "
          f"{args.dag_size} nodes; tree: population {args.tree_population}, Koza settings; "
          f"a run stops after {args.max_candidates} x budget candidates")
    wall, cpu = time.perf_counter(), time.process_time()
    results: list[RunResult] = []
    summaries: list[Summary] = []
    with torch_threads(1):
        for problem in problems:
            for method in methods:
                cell = [run_one(problem, method, args.seed + k, args) for k in range(args.runs)]
                results += cell
                summaries.append(summarize(cell))
                s = summaries[-1]
                print(f"  {problem.name:<15} {method:<9} {s.successes}/{s.runs} successes, "
                      f"median best RMSE {s.median_best_rmse:.3g}, {s.cpu_s:.0f} CPU s",
                      flush=True)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print()
    print(format_table(summaries))
    total = {m: sum(s.successes for s in summaries if s.method == m) for m in methods}
    runs = {m: sum(s.runs for s in summaries if s.method == m) for m in methods}
    print("\nsuccesses over all functions: "
          + ", ".join(f"{m} {total[m]}/{runs[m]}" for m in methods))
    print(f"wall {wall:.0f} s, CPU {cpu:.0f} s")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _write_csv(out / "runs.csv", results)
        _write_csv(out / "summary.csv", summaries)
        (out / "table.md").write_text(markdown_table(summaries) + "\n")
        plot(summaries, out / "success_and_error.png")
        print(f"wrote {out}/runs.csv, summary.csv, table.md, success_and_error.png")
    print(f"\nre-run: {command('bench_gp', args)}")
    return 0
