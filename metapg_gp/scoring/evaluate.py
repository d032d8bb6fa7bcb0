"""``evaluate(graph, env, seeds, budget) -> EvalResult``: the paper's Eval(L, E) (Sec. 3.2-3.3).

:func:`evaluate_many` evaluates K graphs at once, trained together as K x N agents of one
lockstep (docs/design.md "Many candidates in one lockstep"), each record equal in its scores to
the graph's own :func:`evaluate`.

One call: consistency and learning-signal checks (no training for graphs that cannot learn),
the hurdle (App. A "Hurdle evaluations"), training of all seeds on the training config,
deterministic zero-shot evaluation on the training config and the generalization grid, then
the scores of Eq. 1-3. It never raises: every failure, a bad argument included, is a record
with a status and the worst fitness (:func:`~metapg_gp.scoring.records.failure_score`), so a
broken candidate cannot stop a run. It is a pure function of its arguments, so a retried
evaluation (Ray) gives the same record.

What is trained is an ``algorithm``: ``graph`` (the loss graph, by the lockstep trainer or by
``EvolvedSAC``), or a baseline of :mod:`metapg_gp.train.baselines` (SB3's own SAC with its
defaults, SB3's PPO) through the same env steps, seeds, grids and scores.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from metapg_gp import __version__
from metapg_gp.errors import ConfigError, MetaPGError
from metapg_gp.genome.fingerprint import fingerprint as graph_fingerprint
from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring.budgets import Budget, get_budget
from metapg_gp.scoring.records import EvalResult, Status
from metapg_gp.scoring.training import (
    CPUDeadline,
    EvaluationError,
    failed,
    hurdle_score,
    hurdle_spec,
    is_physics_error,
    score,
    train_graph,
    train_lockstep,
)
from metapg_gp.train import runtime
from metapg_gp.train.numerics import stamp
from metapg_gp.zoo import get_loss

ENGINES = ("lockstep", "sb3")


def _check_seeds(seeds: Any) -> list[int]:
    try:
        out = list(seeds)
    except TypeError:
        raise ConfigError(f"seeds must be a list of integers, got {seeds!r}") from None
    if not out or not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool)
                          and s >= 0 for s in out):
        raise ConfigError(f"seeds must be a non-empty list of non-negative integers, "
                          f"got {out!r}")
    return [int(s) for s in out]


def _check_kappa(kappa: Any) -> float:
    if not isinstance(kappa, (int, float)) or isinstance(kappa, bool) or \
            not math.isfinite(kappa) or kappa < 0:
        raise ConfigError(f"kappa must be a finite number >= 0, got {kappa!r}")
    return float(kappa)


def evaluate(graph: LossGraph | str, env: str, seeds: Sequence[int],
             budget: str | Budget = "quick", *, kappa: float = 1.0, hurdle: bool = True,
             device: str = "cpu", reference_std: tuple[float, float] | None = None,
             engine: str = "lockstep", protocol: str | None = None,
             threads: int | None = runtime.DEFAULT_THREADS,
             hyperparams: Mapping[str, Any] | None = None, algorithm: str = "graph",
             hurdle_env: str | None = None, task: str | None = None,
             fingerprint: str | None = None, checkpoint: str | None = None) -> EvalResult:
    """Train on ``env`` with every seed and score the policies; never raises.

    Every record carries ``extra["stamp"]``: the package version, the git commit and the
    numerics fingerprint of the code that made it (:mod:`metapg_gp.train.numerics`).

    Args:
        graph: A loss graph, a zoo name or a graph JSON path (ignored by baselines).
        env: Env name (see :data:`metapg_gp.envs.ENV_SPECS`).
        seeds: Training seeds (N); also the evaluation episodes' seeds.
        budget: ``"quick"``, ``"paper"`` or a :class:`~metapg_gp.scoring.budgets.Budget`.
        kappa: Stability penalty of Eq. 3 (finite, >= 0).
        hurdle: Run the budget's hurdle first (if it has one; graphs only).
        device: Torch device for training.
        reference_std: The warm start's (f_perf, f_gen) stds on the same seeds, for the
            instability scores sigma / sigma_WS.
        engine: ``"lockstep"`` (all seeds at once) or ``"sb3"`` (``EvolvedSAC``, seed by seed).
        protocol: Episode-length protocol of the env (None: the budget's default for the env,
            :meth:`Budget.spec`; ``"paper"``: the env's paper protocol).
        threads: Torch intra-op threads (default 1; see :mod:`metapg_gp.train.runtime`).
        hyperparams: Overrides of the env's and budget's SAC hyperparameters (tuning).
        algorithm: ``"graph"`` or a baseline name (:data:`metapg_gp.train.baselines.BASELINES`).
        hurdle_env: The hurdle's env (None: the budget's).
        task: Task variant of the env (None: its default).
        fingerprint: The graph's fingerprint digest when already computed (the run store's
            driver passes it, so the graph is not hashed twice).
        checkpoint: A file where lockstep training saves itself after every
            1/:data:`~metapg_gp.scoring.training.TRAIN_CHUNKS` of its steps and resumes
            from when it holds this same evaluation (the run store's driver passes one per
            evaluation key); deleted when training ends. A resumed evaluation gives the
            record of an uninterrupted one (``cpu_s`` counts both parts) with
            ``extra["resumed_at_step"]``; an env that does not pickle trains on without
            checkpoints (``extra["checkpoint_off"]``).

    Returns:
        The record: scores ``f_perf``, ``f_gen``, their stds, ``f_perf_adj``, ``f_gen_adj``
        (objectives) and, with ``reference_std``, ``instability_*``; per-seed raw scores;
        ``extra["per_config"]`` (normalized return per perturbation value: mean, std and per
        seed), ``extra["curves"]`` (training episode returns per seed),
        ``extra["diagnostics"]`` (entropy and actor gradient norm over training).
    """
    record = _evaluate(graph, env, seeds, budget, kappa=kappa, hurdle=hurdle, device=device,
                       reference_std=reference_std, engine=engine, protocol=protocol,
                       threads=threads, hyperparams=hyperparams, algorithm=algorithm,
                       hurdle_env=hurdle_env, task=task, fingerprint=fingerprint,
                       checkpoint=checkpoint)
    record.extra["stamp"] = stamp()
    return record


def _evaluate(graph: LossGraph | str, env: str, seeds: Sequence[int], budget: str | Budget, *,
              kappa: float, hurdle: bool, device: str,
              reference_std: tuple[float, float] | None, engine: str, protocol: str | None,
              threads: int | None, hyperparams: Mapping[str, Any] | None, algorithm: str,
              hurdle_env: str | None, task: str | None, fingerprint: str | None,
              checkpoint: str | None) -> EvalResult:
    """:func:`evaluate` without the stamp."""
    start, cpu0 = time.monotonic(), time.process_time()
    record: dict[str, Any] = {"env": str(env), "budget": getattr(budget, "name", str(budget))}
    digest = fingerprint
    kept_hurdle: float | None = None  # kept in a rejected record (the population plot's x)
    try:
        record["seeds"] = seeds = _check_seeds(seeds)
        record["kappa"] = kappa = _check_kappa(kappa)
        if engine not in ENGINES:
            raise ConfigError(f"unknown engine {engine!r}; expected one of: {', '.join(ENGINES)}")
        plan = get_budget(budget)
        record["budget"] = plan.name
        spec = plan.spec(env, task=task, protocol=protocol)
        record["protocol"] = spec.protocol
        hp = plan.hp(spec).with_(**dict(hyperparams or {}))
        extra: dict[str, Any] = {"budget": plan.describe(spec), "protocol": spec.protocol,
                                 "hyperparams": hp.to_dict(), "algorithm": algorithm}
        deadline = CPUDeadline(plan.cpu_limit_s(spec, len(seeds)))
        saver: Any = None  # a metapg_gp.train.checkpoint.Checkpoint
        if algorithm == "graph":
            graph = get_loss(graph)
            if digest is None:
                fp = graph_fingerprint(graph)
                if not fp.valid:
                    raise EvaluationError(fp.status, fp.reason or "invalid graph")
                digest = fp.digest
            if hurdle and plan.hurdle is not None:
                h_spec, h_hp = hurdle_spec(plan.hurdle, hurdle_env)
                h_run = train_graph(graph, h_spec, plan.hurdle.seeds,
                                    plan.hurdle.train_episodes, h_hp, device, deadline,
                                    "lockstep", threads)
                kept_hurdle = hurdle_f = hurdle_score(h_run, plan.hurdle, h_spec)
                extra["hurdle_f_perf"] = hurdle_f
                if hurdle_f < plan.hurdle.threshold:
                    raise EvaluationError(
                        Status.HURDLE_FAILED, f"hurdle {hurdle_env or plan.hurdle.env}: "
                                              f"normalized return {hurdle_f:.3f} < "
                                              f"{plan.hurdle.threshold}")
            if checkpoint is not None and engine == "lockstep":
                from metapg_gp.train.checkpoint import Checkpoint

                saver = Checkpoint(str(checkpoint), {
                    "metapg": __version__, "fingerprint": digest, "env": str(env),
                    "task": task, "protocol": spec.protocol, "seeds": list(seeds),
                    "budget": plan.name, "hyperparams": hp.to_dict(),
                    "episodes": plan.episodes(spec), "device": str(device)})
            try:
                run = train_graph(graph, spec, seeds, plan.episodes(spec), hp, device,
                                  deadline, engine, threads, saver)
            except Exception:  # training ended (an interrupt keeps the checkpoint)
                if saver is not None:
                    saver.remove()
                raise
            if saver is not None:
                saver.remove()
                extra.update(saver.notes())
        else:
            from metapg_gp.train.baselines import BASELINES, train_sb3

            if algorithm not in BASELINES:
                raise ConfigError(f"unknown algorithm {algorithm!r}; expected graph or one of: "
                                  f"{', '.join(BASELINES)}")
            digest = algorithm
            run = train_sb3(algorithm, spec, seeds, plan.episodes(spec), hp, threads=threads)
            if any(s is not Status.OK for s in run.status):
                raise EvaluationError(Status.NONFINITE, next(m for m in run.messages if m))
        with runtime.torch_threads(threads):
            scores, per_seed, more = score(run, spec, seeds, plan, kappa, reference_std)
        extra.update(more)
        extra["cpu_s"] = time.process_time() - cpu0 + deadline.before
        return EvalResult(fingerprint=digest, status=Status.OK, scores=scores,
                          per_seed=per_seed, extra=extra,
                          wall_time=time.monotonic() - start, **record)
    except EvaluationError as exc:
        kept = {} if kept_hurdle is None else {"hurdle_f_perf": kept_hurdle}
        return EvalResult.failure(exc.status, str(exc), fingerprint=digest, extra=kept,
                                  wall_time=time.monotonic() - start, **record)
    except MetaPGError as exc:  # bad arguments: one line, no traceback
        return EvalResult.failure(Status.ERROR, f"{type(exc).__name__}: {exc}",
                                  fingerprint=digest, wall_time=time.monotonic() - start,
                                  **record)
    except Exception as exc:  # noqa: BLE001 - never raises (docs/design.md "Failure rules")
        status = Status.SIMULATOR_DIVERGED if is_physics_error(exc) else Status.ERROR
        text = f"{type(exc).__name__}: {exc}"
        if status is Status.ERROR:
            text += "\n" + traceback.format_exc(limit=5)
        return EvalResult.failure(status, text, fingerprint=digest,
                                  wall_time=time.monotonic() - start, **record)


def evaluate_many(graphs: Sequence[LossGraph | str], env: str, seeds: Sequence[int],
                  budget: str | Budget = "quick", *, kappa: float = 1.0, hurdle: bool = True,
                  device: str = "cpu", reference_std: tuple[float, float] | None = None,
                  protocol: str | None = None, threads: int | None = runtime.DEFAULT_THREADS,
                  hyperparams: Mapping[str, Any] | None = None, hurdle_env: str | None = None,
                  task: str | None = None,
                  fingerprints: Sequence[str | None] | None = None) -> list[EvalResult]:
    """:func:`evaluate` of K graphs (lockstep engine), trained together; never raises.

    The hurdle trains every valid graph at once, then the main training every graph that
    passed, K x N agents in one lockstep: a graph's slots train bit for bit as they do alone
    (:mod:`metapg_gp.genome.batch`), so each record's scores equal those of its own
    :func:`evaluate`, and a graph that goes non-finite fails alone. CPU seconds are shared
    out equally among the graphs each phase trained (``extra["cpu_s"]``; ``extra["batch"]``
    says how many shared it). A batch whose training fails as a whole (past the sum of its
    graphs' CPU limits, a simulator that diverged) is evaluated again graph by graph, so a
    slow or diverging graph fails only itself. No checkpoints (batches are for the short
    evaluations of a search's cheap rungs).

    Args:
        graphs: The K loss graphs (zoo names or JSON paths too).
        fingerprints: Each graph's fingerprint digest when already computed.
        env, seeds, budget, kappa, hurdle, device, reference_std, protocol, threads,
            hyperparams, hurdle_env, task: As :func:`evaluate`.

    Returns:
        One record per graph, in order (stamped as :func:`evaluate`'s).
    """
    records = _evaluate_many(graphs, env, seeds, budget, kappa=kappa, hurdle=hurdle,
                             device=device, reference_std=reference_std, protocol=protocol,
                             threads=threads, hyperparams=hyperparams, hurdle_env=hurdle_env,
                             task=task, fingerprints=fingerprints)
    for r in records:
        r.extra["stamp"] = stamp()
    return records


def _evaluate_many(graphs: Sequence[LossGraph | str], env: str, seeds: Sequence[int],
                   budget: str | Budget, *, kappa: float, hurdle: bool, device: str,
                   reference_std: tuple[float, float] | None, protocol: str | None,
                   threads: int | None, hyperparams: Mapping[str, Any] | None,
                   hurdle_env: str | None, task: str | None,
                   fingerprints: Sequence[str | None] | None) -> list[EvalResult]:
    """:func:`evaluate_many` without the stamps."""
    graphs = list(graphs)
    digests = list(fingerprints) if fingerprints is not None else [None] * len(graphs)
    alone = dict(kappa=kappa, hurdle=hurdle, device=device, reference_std=reference_std,
                 protocol=protocol, threads=threads, hyperparams=hyperparams,
                 hurdle_env=hurdle_env, task=task)
    if len(graphs) < 2:
        return [evaluate(g, env, seeds, budget, fingerprint=d, **alone)  # type: ignore[arg-type]
                for g, d in zip(graphs, digests, strict=True)]
    start = time.monotonic()
    try:
        seeds = _check_seeds(seeds)
        kappa = _check_kappa(kappa)
        plan = get_budget(budget)
        spec = plan.spec(env, task=task, protocol=protocol)
        hp = plan.hp(spec).with_(**dict(hyperparams or {}))
    except MetaPGError:  # every graph gets evaluate's one-line record
        return [evaluate(g, env, seeds, budget, fingerprint=d, **alone)  # type: ignore[arg-type]
                for g, d in zip(graphs, digests, strict=True)]
    base: dict[str, Any] = {"env": str(env), "budget": plan.name, "seeds": seeds,
                            "kappa": kappa, "protocol": spec.protocol}
    out: list[EvalResult | None] = [None] * len(graphs)
    live: list[tuple[int, LossGraph, str, dict[str, Any]]] = []
    for i, (g, digest) in enumerate(zip(graphs, digests, strict=True)):
        try:
            graph = get_loss(g)
            if digest is None:
                fp = graph_fingerprint(graph)
                if not fp.valid:
                    raise EvaluationError(fp.status, fp.reason or "invalid graph")
                digest = fp.digest
        except (EvaluationError, MetaPGError) as exc:
            status = exc.status if isinstance(exc, EvaluationError) else Status.ERROR
            out[i] = EvalResult.failure(status, str(exc), fingerprint=digest, **base)
            continue
        live.append((i, graph, str(digest), {"budget": plan.describe(spec),
                                             "protocol": spec.protocol,
                                             "hyperparams": hp.to_dict(), "algorithm": "graph",
                                             "cpu_s": 0.0}))
    limit = plan.cpu_limit_s(spec, len(seeds))
    deadline = CPUDeadline(None if limit is None else limit * len(live))
    try:
        if hurdle and plan.hurdle is not None and live:
            live = _hurdle_many(live, plan.hurdle, hurdle_env, device, deadline, threads, out,
                                base)
        if live:
            cpu = time.process_time()
            runs = train_lockstep([g for _, g, _, _ in live], spec, seeds, plan.episodes(spec),
                                  hp, device, deadline, threads)
            share = (time.process_time() - cpu) / len(live)
            for (i, _, digest, extra), run in zip(live, runs, strict=True):
                extra["cpu_s"] += share
                extra["batch"] = len(live)
                out[i] = _scored(run, spec, seeds, plan, kappa, reference_std, threads, digest,
                                 extra, base, start)
    except Exception:  # noqa: BLE001 - the CPU limit, a diverged simulator: one by one
        for i, _, digest, _ in live:
            if out[i] is None:
                out[i] = evaluate(graphs[i], env, seeds, budget, fingerprint=digest,
                                  **alone)  # type: ignore[arg-type]
    return [r for r in out if r is not None]


def _hurdle_many(live: list[tuple[int, LossGraph, str, dict[str, Any]]], hurdle: Any,
                 env: str | None, device: str, deadline: CPUDeadline, threads: int | None,
                 out: list[EvalResult | None], base: dict[str, Any]
                 ) -> list[tuple[int, LossGraph, str, dict[str, Any]]]:
    """The hurdle of every live graph, trained together; those that pass (the others' records
    go into ``out``)."""
    spec, hp = hurdle_spec(hurdle, env)
    cpu = time.process_time()
    runs = train_lockstep([g for _, g, _, _ in live], spec, hurdle.seeds,
                          hurdle.train_episodes, hp, device, deadline, threads)
    share = (time.process_time() - cpu) / len(live)
    passed = []
    for (i, graph, digest, extra), run in zip(live, runs, strict=True):
        cpu = time.process_time()
        extra["cpu_s"] += share
        try:
            f = hurdle_score(run, hurdle, spec)
        except EvaluationError as exc:
            extra["cpu_s"] += time.process_time() - cpu
            out[i] = EvalResult.failure(exc.status, str(exc), fingerprint=digest,
                                        extra={"cpu_s": extra["cpu_s"]}, **base)
            continue
        extra["cpu_s"] += time.process_time() - cpu
        extra["hurdle_f_perf"] = f
        if f < hurdle.threshold:
            out[i] = EvalResult.failure(
                Status.HURDLE_FAILED, f"hurdle {env or hurdle.env}: normalized return "
                                      f"{f:.3f} < {hurdle.threshold}", fingerprint=digest,
                extra={"hurdle_f_perf": f, "cpu_s": extra["cpu_s"]}, **base)
        else:
            passed.append((i, graph, digest, extra))
    return passed


def _scored(run: Any, spec: Any, seeds: list[int], plan: Budget, kappa: float,
            reference_std: tuple[float, float] | None, threads: int | None, digest: str,
            extra: dict[str, Any], base: dict[str, Any], start: float) -> EvalResult:
    """The record of one trained graph of a batch (its failure when it went non-finite or
    its evaluation diverged)."""
    cpu = time.process_time()
    try:
        error = failed(run)
        if error is not None:
            raise error
        with runtime.torch_threads(threads):
            scores, per_seed, more = score(run, spec, seeds, plan, kappa, reference_std)
        extra.update(more)
        extra["cpu_s"] += time.process_time() - cpu
        return EvalResult(fingerprint=digest, status=Status.OK, scores=scores, per_seed=per_seed,
                          extra=extra, wall_time=time.monotonic() - start, **base)
    except EvaluationError as exc:
        extra["cpu_s"] += time.process_time() - cpu
        kept = {k: extra[k] for k in ("hurdle_f_perf", "cpu_s", "batch") if k in extra}
        return EvalResult.failure(exc.status, str(exc), fingerprint=digest, extra=kept,
                                  wall_time=time.monotonic() - start, **base)
    except Exception as exc:  # noqa: BLE001 - never raises (docs/design.md "Failure rules")
        extra["cpu_s"] += time.process_time() - cpu
        status = Status.SIMULATOR_DIVERGED if is_physics_error(exc) else Status.ERROR
        return EvalResult.failure(status, f"{type(exc).__name__}: {exc}", fingerprint=digest,
                                  extra={"cpu_s": extra["cpu_s"]},
                                  wall_time=time.monotonic() - start, **base)
