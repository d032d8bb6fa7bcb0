"""What the GP benchmark reports: per function and method (:class:`Summary`), per method over
all functions (:class:`MethodSummary`: pooled successes with Fisher's exact p against DEAP's
tree GP, functions with the lower median error, CPU per evaluation, runs ended by the cap),
and the issue's targets; tables, CSV and the plot.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .methods import RunResult

RMSE_FLOOR = 1e-12  # exact solutions plot here (their RMSE is rounding noise)
BASELINE = "tree"


@dataclass(frozen=True)
class Summary:
    """One function and method over its runs (``capped``: runs the candidate cap ended)."""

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
    capped: int
    cpu_ms_per_eval: float


def summarize(results: Sequence[RunResult]) -> Summary:
    """Success rate, best-error quartiles and evaluations to success of one cell.

    Args:
        results: The runs of one function and method.
    """
    best = sorted(r.best_rmse for r in results)
    q = statistics.quantiles(best, n=4, method="inclusive") if len(best) > 1 else best * 3
    hits = [r.evals_to_success for r in results if r.evals_to_success is not None]
    candidates = sum(r.candidates for r in results)
    evaluations = sum(r.evaluations for r in results)
    cpu = sum(r.cpu_s for r in results)
    return Summary(results[0].function, results[0].method, len(results), len(hits),
                   statistics.median(best), q[0], q[2],
                   statistics.median(hits) if hits else None,
                   evaluations / len(results), 1 - evaluations / max(candidates, 1),
                   statistics.median(r.final_distinct for r in results), cpu,
                   sum(r.end == "cap" for r in results), 1000 * cpu / max(evaluations, 1))


@dataclass(frozen=True)
class MethodSummary:
    """One method over all functions.

    Attributes:
        fisher_p: Two-sided Fisher's exact p of its pooled successes against the tree GP's
            (None for the tree itself or when it did not run).
        lower_median: Functions on which its median best RMSE is below the tree's.
        cpu_ms_per_eval: Its CPU milliseconds per evaluation, pooled over its runs.
        ends: Runs ended by success, budget and cap.
    """

    method: str
    runs: int
    successes: int
    fisher_p: float | None
    lower_median: int | None
    functions: int
    cpu_ms_per_eval: float
    ends: dict[str, int]


def method_summaries(results: Sequence[RunResult], summaries: Sequence[Summary]
                     ) -> list[MethodSummary]:
    """Pooled figures per method, each against DEAP's tree GP (:data:`BASELINE`).

    Args:
        results: Every run.
        summaries: Every cell (:func:`summarize`).
    """
    from scipy.stats import fisher_exact

    methods = list(dict.fromkeys(r.method for r in results))
    cell = {(s.function, s.method): s for s in summaries}
    functions = list(dict.fromkeys(s.function for s in summaries))
    base = [r for r in results if r.method == BASELINE]
    base_hits = sum(r.success for r in base)
    out = []
    for method in methods:
        runs = [r for r in results if r.method == method]
        hits = sum(r.success for r in runs)
        p = lower = None
        if base and method != BASELINE:
            p = float(fisher_exact([[hits, len(runs) - hits],
                                    [base_hits, len(base) - base_hits]])[1])
            lower = sum(cell[f, method].median_best_rmse < cell[f, BASELINE].median_best_rmse
                        for f in functions if (f, method) in cell and (f, BASELINE) in cell)
        evaluations = sum(r.evaluations for r in runs)
        out.append(MethodSummary(
            method, len(runs), hits, p, lower, len(functions),
            1000 * sum(r.cpu_s for r in runs) / max(evaluations, 1),
            {e: sum(r.end == e for r in runs) for e in ("success", "budget", "cap")}))
    return out


def targets(summaries: Sequence[MethodSummary]) -> list[str]:
    """The issue's targets for each DAG method against the tree: at least its pooled
    successes, the lower median error on at least 6 of 10 functions (60 %), CPU per evaluation
    within 2x; one line per method.

    Args:
        summaries: From :func:`method_summaries`.
    """
    base = next((m for m in summaries if m.method == BASELINE), None)
    if base is None:
        return []
    lines = []
    for m in summaries:
        if m.method == BASELINE or m.lower_median is None:
            continue
        ratio = m.cpu_ms_per_eval / max(base.cpu_ms_per_eval, 1e-12)
        met = (m.successes >= base.successes, m.lower_median >= 0.6 * m.functions, ratio <= 2)
        lines.append(
            f"{m.method}: successes {m.successes} vs {base.successes} "
            f"({'met' if met[0] else 'missed'}); lower median error on {m.lower_median}/"
            f"{m.functions} ({'met' if met[1] else 'missed'}); CPU/eval {ratio:.1f}x the tree's "
            f"({'met' if met[2] else 'missed'})")
    return lines


def _fmt(x: float | None, spec: str = ".0f") -> str:
    return "-" if x is None else format(x, spec)


COLUMNS = ("function", "method", "success", "median best RMSE [q1, q3]",
           "evals to success (median)", "mean evals", "cache hits", "distinct in last pop.",
           "CPU s", "capped runs", "CPU ms/eval")
METHOD_COLUMNS = ("method", "successes", "Fisher p vs tree", "lower median RMSE than tree",
                  "CPU ms/eval", "ended: success/budget/cap")


def table_rows(summaries: Sequence[Summary]) -> list[tuple[str, ...]]:
    """The table's cells, one row per function and method."""
    return [(s.function, s.method, f"{s.successes}/{s.runs} ({s.successes / s.runs:.0%})",
             f"{s.median_best_rmse:.3g} [{s.q1_best_rmse:.3g}, {s.q3_best_rmse:.3g}]",
             _fmt(s.median_evals_to_success), f"{s.mean_evaluations:.0f}",
             f"{s.cache_hit_rate:.0%}", f"{s.median_final_distinct:.0f}", f"{s.cpu_s:.0f}",
             str(s.capped), f"{s.cpu_ms_per_eval:.2f}")
            for s in summaries]


def method_rows(summaries: Sequence[MethodSummary]) -> list[tuple[str, ...]]:
    """The per-method table's cells."""
    return [(m.method, f"{m.successes}/{m.runs}", _fmt(m.fisher_p, ".3g"),
             "-" if m.lower_median is None else f"{m.lower_median}/{m.functions}",
             f"{m.cpu_ms_per_eval:.2f}",
             f"{m.ends['success']}/{m.ends['budget']}/{m.ends['cap']}") for m in summaries]


def format_table(columns: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A fixed-width text table."""
    rows = [tuple(columns), *rows]
    widths = [max(len(r[k]) for r in rows) for k in range(len(columns))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)


def markdown_table(columns: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table."""
    lines = [tuple(columns), tuple("---" for _ in columns), *rows]
    return "\n".join("| " + " | ".join(r) + " |" for r in lines)


def read_runs(paths: Sequence[str | Path]) -> list[RunResult]:
    """The runs of ``runs.csv`` files (:func:`write_csv` of :class:`RunResult` rows), in order.

    Args:
        paths: The files (e.g. of two processes that ran different functions), or folders
            whose ``*.csv`` files are read in name order (a benchmark's ``OUT/cells/``, so
            that a benchmark still running can be reported on its finished runs). A last row
            cut short by a kill is dropped, as the run log drops it.
    """
    out = []
    for path in paths:
        path = Path(path)
        for file in sorted(path.glob("*.csv")) if path.is_dir() else [path]:
            text = file.read_text()
            text = text[:text.rfind("\n") + 1]  # whole rows only
            out += [parse_run(row) for row in csv.DictReader(io.StringIO(text, newline=""))]
    return out


def parse_run(row: dict[str, str]) -> RunResult:
    """One CSV row of :func:`write_csv` as a :class:`RunResult`.

    Raises:
        ValueError: when a cell does not parse as its field's type.
    """
    return RunResult(**{k: _parse(v, _FIELD_TYPES[k]) for k, v in row.items()})


_FIELD_TYPES = {f.name: str(f.type) for f in dataclasses.fields(RunResult)}


def _parse(text: str, kind: str) -> Any:
    """A CSV cell as the field's type (``int | None`` empty is None)."""
    if kind == "str":
        return text
    if text == "":
        return None
    if kind == "bool":
        return text == "True"
    return int(text) if kind.startswith("int") else float(text)


def write_csv(path: Path, rows: Sequence[object]) -> None:
    """Dataclass rows as CSV (one column per field)."""
    dicts = [dataclasses.asdict(r) for r in rows]  # type: ignore[call-overload]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dicts[0]))
        writer.writeheader()
        writer.writerows(dicts)


LABELS = {"dag": "DAG + NSGA-II (MetaPG, Alg. 1)",
          "dag-dedup": "DAG + NSGA-II, one per expression",
          "dag-cgp": "DAG + NSGA-II, active mutation, one per expression",
          "dag-rel": "DAG + NSGA-II, relative mutation, one per expression",
          "dag-cx": "DAG + NSGA-II, active mutation and cone crossover, one per expression",
          "dag-es": "DAG + (1+lambda)-ES, active mutation",
          "dag-es-rel": "DAG + (1+lambda)-ES, relative mutation",
          "tree": "DEAP tree GP (Koza)"}


def plot(summaries: Sequence[Summary], path: Path) -> None:
    """Success rate and median best RMSE (with quartiles) per function and method.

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
    for k, method in enumerate(methods):
        at = [(i + (k - (len(methods) - 1) / 2) * width, cell[f, method])
              for i, f in enumerate(functions) if (f, method) in cell]  # a partial merge
        xs, cells = [x for x, _ in at], [c for _, c in at]              # may lack cells
        ax_rate.bar(xs, [c.successes / c.runs for c in cells], width,
                    label=LABELS.get(method, method))
        med = [max(c.median_best_rmse, RMSE_FLOOR) for c in cells]
        lo = [m - max(c.q1_best_rmse, RMSE_FLOOR) for m, c in zip(med, cells)]
        hi = [max(c.q3_best_rmse, RMSE_FLOOR) - m for m, c in zip(med, cells)]
        ax_err.errorbar(xs, med, yerr=[lo, hi], fmt="o", capsize=3,
                        label=LABELS.get(method, method))
    for ax in (ax_rate, ax_err):
        ax.set_xticks(range(len(functions)), functions, rotation=45, ha="right")
    runs = sorted({s.runs for s in summaries})
    ax_rate.set_title(f"success rate over {'/'.join(map(str, runs))} runs (every point a hit)")
    ax_rate.set_ylim(0, 1.05)
    ax_rate.legend(loc="upper right", fontsize=7)
    ax_err.set_title("best RMSE of each run: median and quartiles")
    ax_err.set_yscale("log")
    ax_err.set_ylabel(f"RMSE (exact fits drawn at {RMSE_FLOOR:g})")
    fig.savefig(path, dpi=120)
