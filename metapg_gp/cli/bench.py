"""``metapg bench ...``: each subcommand runs a script of ``benchmarks/`` with the arguments
it was given. Registered on the ``bench`` group by :mod:`metapg_gp.cli`."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from metapg_gp.cli.base import fail, user_errors

PASS_ARGS: dict[str, Any] = {"allow_extra_args": True, "ignore_unknown_options": True}
"""Context settings of a forwarding command: every argument goes to the script."""

BENCHMARKS: tuple[tuple[str, str, str], ...] = (
    ("trainer", "bench_trainer",
     "Updates/s of SB3 SAC, EvolvedSAC and the lockstep trainer (args go to the script)."),
    ("alternatives", "bench_alternatives",
     "The lockstep trainer against its alternatives (args go to the script)."),
    ("evaluate", "bench_evaluate",
     "One paper-budget Pendulum evaluation, lockstep vs SB3 (args go to the script)."),
    ("proxy", "bench_proxy",
     "Spearman correlation of quick- and paper-budget scores (args go to the script)."),
    ("hurdle", "bench_hurdle",
     "Does the warm start pass a budget's hurdle on every seed (args go to the script)."),
    ("fidelity", "bench_fidelity",
     "Which cheap rung stands in for an env's paper budget (args go to the script)."),
    ("search", "bench_search",
     "Generational vs async NSGA-II, and NSGA-II vs random search and regularized "
     "evolution (args go to the script)."),
    ("gp", "bench_gp",
     "Symbolic regression: MetaPG's DAG search vs DEAP's tree GP (args go to the script)."),
    ("nsga", "bench_nsga",
     "NSGA-II selection: the library's array sort vs DEAP's (args go to the script)."),
    ("spread", "bench_spread",
     "Float-level spread of a quick score over seed sets and threads (args go to the "
     "script)."),
)
"""(subcommand, script under ``benchmarks/``, help) of every ``metapg bench`` subcommand."""


def run_benchmark_script(name: str, args: list[str]) -> None:
    """Run ``benchmarks/<name>.py`` of this checkout with ``args``."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "benchmarks" / f"{name}.py"
    if not path.exists():
        raise fail(f"benchmark script {path} not found (benchmarks ship with the source "
                   "checkout, not the wheel)")
    spec = importlib.util.spec_from_file_location(f"metapg_bench_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve string annotations through it
    spec.loader.exec_module(module)
    module.main(args)


def forwarder(script: str, doc: str) -> Callable[[typer.Context], None]:
    """A command (help ``doc``) that runs ``benchmarks/<script>.py`` with its arguments."""
    def command(ctx: typer.Context) -> None:
        run_benchmark_script(script, list(ctx.args))

    command.__doc__ = doc
    return user_errors(command)
