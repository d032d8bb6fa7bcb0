"""Choosing each method's settings on functions that are never reported (``--part settings``).

# what is measured
- for each method, every point of a small grid (NSGA-II DAG methods: graph size x population
  x tournament; the (1 + lambda)-ES: graph size x lambda; the tree GP: population), ``runs``
  runs on each settings function (Koza-2, Koza-3, Keijzer-1: ``problems.SETTINGS_NAMES``) at
  the benchmark's budget, cap and success test;
- the chosen point: the most successes pooled over the settings functions; ties broken by the
  smaller mean over functions of log10(median best RMSE); then the first in grid order (the
  smaller, cheaper settings come first);
- written with its provenance (the command, date, functions, runs, budget, seeds, the rule and
  every grid point's figures) to ``settings.json``, which ``--settings FILE`` reads, and
  ``settings.md``.
"""

from __future__ import annotations

import itertools
import json
import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .methods import DAG_METHODS, SETTINGS_FORMAT, TUNED, RunResult
from .report import RMSE_FLOOR

RunCell = Callable[[str, str, Mapping[str, int]], list[RunResult]]
"""``(function, method, settings) -> runs``: one cell of the grid."""


def grid(method: str, sizes: Sequence[int], populations: Sequence[int],
         tournaments: Sequence[int], lambdas: Sequence[int],
         tree_populations: Sequence[int]) -> list[dict[str, int]]:
    """The grid points of ``method``, in the order ties are broken (first wins).

    Args:
        method: A benchmark method.
        sizes: Graph sizes (DAG methods).
        populations: NSGA-II populations.
        tournaments: Tournament sizes (``dag-cgp``, ``dag-rel``, ``dag-cx``).
        lambdas: Offspring per generation of the ES methods.
        tree_populations: The tree GP's populations.
    """
    if method == "tree":
        return [{"population": p} for p in tree_populations]
    if DAG_METHODS[method].get("loop") == "es":
        return [{"max_size": s, "population": lam} for s, lam in itertools.product(sizes, lambdas)]
    rounds = tournaments if method in TUNED else (2,)
    return [{"max_size": s, "population": p, "tournament": t}
            for s, p, t in itertools.product(sizes, populations, rounds)]


def _log_error(rmse: float) -> float:
    return math.log10(max(rmse, RMSE_FLOOR)) if math.isfinite(rmse) else math.log10(1e10)


def score(runs: Sequence[RunResult]) -> dict[str, Any]:
    """A grid point's figures: pooled successes, per-function median best RMSE, the ranking
    key (successes, then mean log10 median error), CPU seconds.

    Args:
        runs: Its runs on every settings function.
    """
    functions = list(dict.fromkeys(r.function for r in runs))
    medians = {f: statistics.median(r.best_rmse for r in runs if r.function == f)
               for f in functions}
    return {"successes": sum(r.success for r in runs), "runs": len(runs),
            "median_best_rmse": medians,
            "mean_log10_median_rmse": statistics.fmean(_log_error(m) for m in medians.values()),
            "capped": sum(r.end == "cap" for r in runs),
            "cpu_s": round(sum(r.cpu_s for r in runs), 1)}


def choose(methods: Sequence[str], functions: Sequence[str],
           grids: Mapping[str, list[dict[str, int]]], run_cell: RunCell,
           log: Callable[[str], object] = print,
           on_method: Callable[[dict[str, dict[str, int]], list[dict[str, Any]]], object]
           = lambda chosen, rows: None
           ) -> tuple[dict[str, dict[str, int]], list[dict[str, Any]]]:
    """Run every grid point of every method on every settings function and choose.

    Args:
        methods: Methods to choose settings for.
        functions: The settings functions.
        grids: Per method, its grid (:func:`grid`).
        run_cell: Runs one (function, method, settings) cell.
        log: Progress lines.
        on_method: Called with the choices and rows so far after each method (e.g. to write
            them, so a stopped search keeps its finished methods).

    Returns:
        The chosen settings per method and one row per grid point (its figures).
    """
    chosen: dict[str, dict[str, int]] = {}
    rows: list[dict[str, Any]] = []
    for method in methods:
        best: tuple[float, float] | None = None
        for point in grids[method]:
            runs = [r for f in functions for r in run_cell(f, method, point)]
            row = {"method": method, "settings": point, **score(runs)}
            rows.append(row)
            log(f"  {method:<10} {json.dumps(point):<48} {row['successes']}/{row['runs']} "
                f"successes, mean log10 median RMSE {row['mean_log10_median_rmse']:.2f}, "
                f"{row['cpu_s']:.0f} CPU s")
            key = (-row["successes"], row["mean_log10_median_rmse"])
            if best is None or key < best:
                best, chosen[method] = key, dict(point)
        on_method(chosen, rows)
    return chosen, rows


RULE = ("most successes pooled over the settings functions; ties: smaller mean over functions "
        "of log10(median best RMSE); then the first grid point (grid order)")


def write(out: Path, chosen: Mapping[str, Mapping[str, int]], rows: Sequence[Mapping[str, Any]],
          provenance: Mapping[str, Any]) -> None:
    """``settings.json`` (what ``--settings`` reads) and ``settings.md`` under ``out``.

    Args:
        out: A directory (created).
        chosen: The chosen settings per method.
        rows: Every grid point's figures.
        provenance: Command, functions, runs, budget, seeds.
    """
    out.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    data = {"format": SETTINGS_FORMAT, "chosen": chosen,
            "provenance": {**provenance, "date": stamp, "rule": RULE, "grid": list(rows)}}
    (out / "settings.json").write_text(json.dumps(data, indent=1) + "\n")
    lines = [f"# Settings chosen on {', '.join(provenance['functions'])} (never reported)", "",
             f"{stamp}; `{provenance['command']}`", "", f"Rule: {RULE}.", "",
             "| method | settings | chosen | successes | mean log10 median RMSE | capped | "
             "CPU s |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        mark = "**yes**" if dict(chosen.get(r["method"], {})) == r["settings"] else ""
        lines.append(f"| {r['method']} | `{json.dumps(r['settings'])}` | {mark} | "
                     f"{r['successes']}/{r['runs']} | {r['mean_log10_median_rmse']:.2f} | "
                     f"{r['capped']} | {r['cpu_s']:.0f} |")
    (out / "settings.md").write_text("\n".join(lines) + "\n")
