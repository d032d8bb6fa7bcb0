"""What an evaluation is: :class:`EvalSpec` (how one phase evaluates graphs) and
:class:`EvalTask` (one request), run by :func:`run_task` on any backend.

docs/design.md "Evaluation backends". An evaluation is a pure function of an :class:`EvalTask`
(graph JSON, env, seeds, budget, evaluator import path), so a task re-run after a worker dies
gives the same record (paper Sec. 3.3: individuals are evaluated in parallel). The backends in
:mod:`metapg_gp.search.backends` run any callable; :func:`run_task` is the one the cache hands
them. The cache key of an evaluation is (fingerprint, env, seeds, budget, evaluator signature);
the signature holds every evaluator option that changes what is computed (kappa, hurdle,
protocol, hyperparameters) and none that does not (device, threads).
"""

from __future__ import annotations

import importlib
import inspect
import json
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import Any

from metapg_gp.errors import ConfigError
from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.records import EvalResult, Status
from metapg_gp.search.keys import eval_key

DEFAULT_EVALUATOR = "metapg_gp.scoring.evaluate:evaluate"
# Evaluator paths of the first, flat package layout, so run stores made then still resume.
_MOVED = {"metapg_gp.evaluate:evaluate": DEFAULT_EVALUATOR,
          "metapg_gp.surrogate:evaluate": "metapg_gp.scoring.surrogate:evaluate",
          "metapg_gp.surrogate:slow_evaluate": "metapg_gp.scoring.surrogate:slow_evaluate"}
# Options that do not change what an evaluation computes, so not part of its cache key.
NOT_IN_KEY = frozenset({"device", "threads"})


@dataclass(frozen=True, kw_only=True)
class EvalTask:
    """One evaluation request; plain data, safe to pickle and to retry.

    Args:
        graph_json: The graph (``LossGraph.to_json()``).
        env: Env name (paper App. C).
        seeds: Training seeds (S_train, S_valid or S_test, paper Sec. 4).
        budget: Budget name understood by the evaluator ("quick", "paper").
        evaluator: Import path ``"module:function"`` of an ``evaluate``-compatible function.
        options: Keyword arguments for the evaluator (kappa, hurdle, device, ...).
        fingerprint: The graph's fingerprint digest when the driver already computed it
            (passed on as ``fingerprint=`` to evaluators that take it).
        checkpoint: A scratch file where the evaluation may checkpoint its training and resume
            from after a kill (passed on as ``checkpoint=`` to evaluators that take it; the
            run store's driver names one per evaluation key beside the store).
    """

    graph_json: str
    env: str
    seeds: tuple[int, ...]
    budget: str
    evaluator: str = DEFAULT_EVALUATOR
    options: dict[str, Any] = field(default_factory=dict)
    fingerprint: str | None = None
    checkpoint: str | None = None


@dataclass(frozen=True, kw_only=True)
class EvalSpec:
    """How graphs are evaluated in one phase: the part of the cache key besides the graph.

    Args:
        env: Env name.
        seeds: The phase's seed set (S_train, S_valid or S_test; paper Sec. 4).
        budget: Budget name.
        evaluator: Import path of the fitness function.
        phase: ``train``, ``validate`` or ``test``.
        options: Evaluator keyword arguments (kappa, hurdle, device).
        labels: Entries the driver adds to the ``extra`` of every record it stores for this
            spec (the fidelity rung); neither given to the evaluator nor part of the key.
    """

    env: str
    seeds: tuple[int, ...]
    budget: str
    evaluator: str
    phase: str = "train"
    options: dict[str, Any] = field(default_factory=dict)
    labels: dict[str, Any] = field(default_factory=dict)

    @property
    def signature(self) -> str:
        """Evaluator identity in the key (options in :data:`NOT_IN_KEY` left out)."""
        opts = {k: v for k, v in sorted(self.options.items()) if k not in NOT_IN_KEY}
        return f"{self.evaluator}{json.dumps(opts, sort_keys=True)}"

    def key(self, fingerprint: str) -> str:
        return eval_key(fingerprint, self.env, self.seeds, self.budget, self.signature)

    @property
    def kappa(self) -> float:
        """The stability penalty of the phase (the failure floor of its records)."""
        return float(self.options.get("kappa", 1.0))

    def task(self, graph_json: str, digest: str | None = None,
             checkpoint: str | None = None) -> EvalTask:
        """The task evaluating ``graph_json`` (with its already computed fingerprint
        ``digest``, so the worker does not hash the graph again, and its ``checkpoint``
        file)."""
        return EvalTask(graph_json=graph_json, env=self.env, seeds=self.seeds,
                        budget=self.budget, evaluator=self.evaluator, options=dict(self.options),
                        fingerprint=digest, checkpoint=checkpoint)


@cache
def load_evaluator(path: str) -> Callable[..., EvalResult]:
    """The function named by ``"module:function"``.

    Raises:
        ConfigError: one line when the path is malformed or cannot be imported.
    """
    module, _, name = _MOVED.get(path, path).partition(":")
    if not module or not name:
        raise ConfigError(f"evaluator {path!r} must look like 'module:function'")
    try:
        fn = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"evaluator {path!r} cannot be loaded: {exc}") from None
    if not callable(fn):
        raise ConfigError(f"evaluator {path!r} is not callable")
    return fn


@cache
def _takes(path: str, name: str) -> bool:
    """Whether the evaluator at ``path`` has a parameter ``name``."""
    try:
        return name in inspect.signature(load_evaluator(path)).parameters
    except (TypeError, ValueError):
        return False


def run_task(task: EvalTask) -> EvalResult:
    """Run one evaluation; never raises (errors become an ``error`` record).

    The record's ``extra`` gets ``cpu_s`` (the worker's CPU-seconds, unless the evaluator set
    it) and ``busy``: ``[start, end]`` wall-clock seconds (:mod:`metapg_gp.search.busy`).
    """
    start, cpu, began = time.perf_counter(), time.process_time(), time.time()
    try:
        graph = LossGraph.from_json(task.graph_json)
        options = dict(task.options)
        if task.fingerprint is not None and _takes(task.evaluator, "fingerprint"):
            options["fingerprint"] = task.fingerprint
        if task.checkpoint is not None and _takes(task.evaluator, "checkpoint"):
            options["checkpoint"] = task.checkpoint
        record = load_evaluator(task.evaluator)(graph, task.env, list(task.seeds), task.budget,
                                                **options)
        if not isinstance(record, EvalResult):
            raise TypeError(f"evaluator {task.evaluator} returned {type(record).__name__}, "
                            "expected EvalResult")
    except Exception as exc:  # a pure function of the task: report, never crash the run
        return EvalResult.failure(Status.ERROR, f"{type(exc).__name__}: {exc}", env=task.env,
                                  seeds=list(task.seeds), budget=task.budget,
                                  kappa=_kappa(task.options),
                                  wall_time=time.perf_counter() - start,
                                  extra={"traceback": traceback.format_exc(limit=8),
                                         "busy": [began, time.time()]})
    if not record.wall_time:
        record.wall_time = time.perf_counter() - start
    record.extra.setdefault("cpu_s", time.process_time() - cpu)  # all threads of the worker
    record.extra["busy"] = [began, time.time()]
    return record


BATCHED = {DEFAULT_EVALUATOR: "metapg_gp.scoring.evaluate:evaluate_many",
           "metapg_gp.scoring.surrogate:evaluate": "metapg_gp.scoring.surrogate:evaluate_many"}
"""Evaluators that have a batched counterpart (K graphs in one call, each record equal to
the evaluator's own; docs/design.md "Many candidates in one lockstep"); a group of tasks of
another evaluator runs one task after the other."""


def batches(evaluator: str) -> bool:
    """Whether ``evaluator`` has a batched counterpart (:data:`BATCHED`): groups of its tasks
    pay; others run one task at a time (and so commit one record at a time)."""
    return _MOVED.get(evaluator, evaluator) in BATCHED


def run_group(tasks: Sequence[EvalTask]) -> list[EvalResult]:
    """Run tasks that differ only in their graph as one batched evaluation (the evaluator's
    :data:`BATCHED` counterpart), or one by one when it has none; never raises. Each
    record's ``cpu_s`` is its share of the group's (the batched evaluator's), and its
    ``busy`` interval its share of the group's wall-clock interval.

    Raises:
        ValueError: tasks of different specs (a driver's error, not an evaluation's).
    """
    tasks = list(tasks)
    if len({(t.env, t.seeds, t.budget, t.evaluator, json.dumps(t.options, sort_keys=True))
            for t in tasks}) > 1:
        raise ValueError("a group's tasks must share env, seeds, budget, evaluator and options")
    many = BATCHED.get(_MOVED.get(tasks[0].evaluator, tasks[0].evaluator)) if tasks else None
    if many is None or len(tasks) < 2:
        return [run_task(t) for t in tasks]
    began, start = time.time(), time.perf_counter()
    try:
        graphs = [LossGraph.from_json(t.graph_json) for t in tasks]
        options = {k: v for k, v in tasks[0].options.items() if k != "checkpoint"}
        batched: Callable[..., list[EvalResult]] = load_evaluator(many)  # type: ignore[assignment]
        records = batched(graphs, tasks[0].env, list(tasks[0].seeds), tasks[0].budget,
                          fingerprints=[t.fingerprint for t in tasks], **options)
    except Exception:  # noqa: BLE001 - a group that cannot run: each task on its own
        return [run_task(t) for t in tasks]
    wall, end = time.perf_counter() - start, time.time()
    step = (end - began) / len(tasks)
    for i, record in enumerate(records):
        record.wall_time = record.wall_time or wall
        record.extra["busy"] = [began + i * step, began + (i + 1) * step]
    return records


def crashed(task: EvalTask, exc: BaseException) -> EvalResult:
    """The stand-in record of a task whose worker died past the retries (a backend's
    ``on_error``)."""
    return EvalResult.failure(Status.ERROR, f"worker died: {type(exc).__name__}: {exc}",
                              env=task.env, seeds=list(task.seeds), budget=task.budget,
                              kappa=float(task.options.get("kappa", 1.0)))


def _kappa(options: dict[str, Any]) -> float:
    """The task's kappa for a failure record's floor (1.0 if it is not a usable number)."""
    k = options.get("kappa", 1.0)
    return float(k) if isinstance(k, (int, float)) and k == k and abs(k) != float("inf") else 1.0
