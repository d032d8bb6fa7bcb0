"""The methods of the GP benchmark, their settings, and one run of a method on a function.

Every method runs through the same :class:`~benchmarks.gp.evaluations.Evaluations`: the same
evaluation budget, the same candidate cap, the same success test; :attr:`RunResult.end` says
which of them ended a run.

Methods (the DAG ones are LossGraphs in the symbolic language, ``dag_search.py``):

- ``dag``: the paper's App. B mutation and NSGA-II (Algorithm 1);
- ``dag-dedup``: the same, one individual per expression before selection;
- ``dag-cgp``: active mutation (Goldman & Punch 2013), one per expression (neutral drift),
  tournament of ``tournament``;
- ``dag-rel``: as ``dag-cgp`` with the mutation sized to the active graph (``relative``);
- ``dag-cx``: as ``dag-cgp`` with half the offspring made by the cone crossover (the DAG form
  of subtree crossover; :data:`CROSSOVER_SHARE`, fixed, not a tuned setting);
- ``dag-es``: Miller's (1 + lambda)-ES with neutral drift on the RMSE, active mutation;
- ``dag-es-rel``: the (1 + lambda)-ES with the ``relative`` mutation;
- ``tree``: DEAP's tree GP with Koza's settings (``tree_search.py``).

A *settings file* (written by ``settings_search.py``) gives each method its population (lambda
for the ES), graph size and tournament, with their provenance; methods it does not name run
with the command line's defaults.
"""

from __future__ import annotations

import dataclasses
import json
import random
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .dag_search import DagSettings, run_dag
from .evaluations import Evaluations
from .problems import Problem
from .tree_search import TreeSettings, run_tree

DAG_METHODS: dict[str, dict[str, Any]] = {
    "dag": {"mutation": "paper"},
    "dag-dedup": {"mutation": "paper", "dedup": True},
    "dag-cgp": {"mutation": "active", "dedup": True},
    "dag-rel": {"mutation": "relative", "dedup": True},
    "dag-cx": {"mutation": "active", "dedup": True, "crossover": 0.5},
    "dag-es": {"mutation": "active", "loop": "es"},
    "dag-es-rel": {"mutation": "relative", "loop": "es"},
}
METHODS: tuple[str, ...] = (*DAG_METHODS, "tree")
CROSSOVER_SHARE = DAG_METHODS["dag-cx"]["crossover"]
"""``dag-cx``'s share of crossover offspring: 0.5, DEAP's ``cxpb`` in its GP examples and the
middle of the 0.3-0.7 that Kalkreuth et al. (2017) tried for subgraph crossover."""
TUNED = ("dag-cgp", "dag-rel", "dag-cx")
"""The NSGA-II methods whose tournament size is a setting (``dag``/``dag-dedup`` keep App. B's
binary tournament)."""
SETTING_NAMES = ("population", "max_size", "tournament")
SETTINGS_FORMAT = "metapg-gp-settings/1"


@dataclass(frozen=True)
class Defaults:
    """The settings of a method that a settings file does not name.

    Attributes:
        dag_population: NSGA-II population (offspring per generation too).
        dag_size: Nodes per graph, inputs and output included.
        dag_tournament: Entrants per parent tournament of ``dag-cgp`` and ``dag-rel``.
        es_lambda: Offspring per generation of the (1 + lambda)-ES.
        tree_population: The tree GP's population.
    """

    dag_population: int = 100
    dag_size: int = 16
    dag_tournament: int = 2
    es_lambda: int = 4
    tree_population: int = 500


def method_settings(method: str, defaults: Defaults, chosen: Mapping[str, Mapping[str, int]],
                    constants: bool = False) -> DagSettings | TreeSettings:
    """The settings ``method`` runs with: ``chosen[method]`` over ``defaults``.

    Args:
        method: One of :data:`METHODS`.
        defaults: The command line's settings.
        chosen: Per method, settings from a settings file (may be empty).
        constants: The constants setting (ephemeral constants / a constant input).

    Raises:
        ValueError: unknown method.
    """
    own = dict(chosen.get(method, {}))
    if method == "tree":
        return TreeSettings(population=own.get("population", defaults.tree_population),
                            constants=constants)
    if method not in DAG_METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of: {', '.join(METHODS)}")
    base = DAG_METHODS[method]
    es = base.get("loop") == "es"
    return DagSettings(
        population=own.get("population", defaults.es_lambda if es else defaults.dag_population),
        max_size=own.get("max_size", defaults.dag_size),
        tournament=own.get("tournament", defaults.dag_tournament) if method in TUNED else 2,
        constants=constants, **base)


@dataclass(frozen=True)
class RunResult:
    """One run's outcome (``end``: ``success``, ``budget`` or ``cap``)."""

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
    end: str


def run_constant(seed: int) -> float:
    """The value of the DAG's constant input ``c`` in run ``seed``: ``U[-1, 1]``, drawn from
    the run's seed (the range of the tree's ephemeral constants)."""
    return random.Random(f"constant-{seed}").uniform(-1.0, 1.0)


def run_one(problem: Problem, method: str, seed: int, settings: DagSettings | TreeSettings, *,
            budget: int, hit: float, max_candidates: int) -> RunResult:
    """One run of ``method`` on ``problem``.

    Args:
        problem: The target.
        method: One of :data:`METHODS` (its name is recorded).
        seed: The run's seed.
        settings: From :func:`method_settings`.
        budget: Evaluations allowed.
        hit: Success threshold (every point within it).
        max_candidates: The candidate cap, the same for every method.
    """
    if isinstance(settings, DagSettings) and settings.constants:
        problem = dataclasses.replace(
            problem, context=problem.context.with_constant(run_constant(seed)))
    evals = Evaluations(problem, budget, hit, max_candidates)
    wall, cpu = time.perf_counter(), time.process_time()
    if isinstance(settings, TreeSettings):
        distinct = run_tree(evals, settings, seed)
    else:
        distinct = run_dag(evals, settings, seed)
    return RunResult(problem.name, method, seed, evals.success_at is not None, evals.success_at,
                     evals.best.rmse, evals.best.max_abs, evals.evaluations, evals.candidates,
                     time.perf_counter() - wall, time.process_time() - cpu, distinct,
                     evals.best_expr, evals.end)


def load_settings(paths: str) -> dict[str, dict[str, int]]:
    """The chosen settings of one or more settings files, per method (a later file's method
    replaces an earlier one's).

    Args:
        paths: Comma-separated JSON files written by ``settings_search.py``.

    Raises:
        SystemExit: not such a file, or it names an unknown method or setting (one line).
    """
    chosen: dict[str, dict[str, int]] = {}
    for path in paths.split(","):
        chosen.update(_load_one(path))
    return chosen


def _load_one(path: str) -> dict[str, dict[str, int]]:
    """The chosen settings of one settings file (see :func:`load_settings`)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f"cannot read settings file {path}: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != SETTINGS_FORMAT:
        raise SystemExit(f"settings file {path}: expected format {SETTINGS_FORMAT!r}")
    chosen = data.get("chosen", {})
    for method, values in chosen.items():
        if method not in METHODS:
            raise SystemExit(f"settings file {path}: unknown method {method!r}")
        bad = set(values) - set(SETTING_NAMES)
        if bad:
            raise SystemExit(f"settings file {path}: unknown setting {sorted(bad)[0]!r} "
                             f"of {method}; expected {', '.join(SETTING_NAMES)}")
    return {m: {k: int(v) for k, v in values.items()} for m, values in chosen.items()}
