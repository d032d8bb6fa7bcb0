"""``evaluate(graph, env, seeds, budget) -> EvalResult``: the paper's Eval(L, E) (Sec. 3.2-3.3).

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
from functools import partial
from typing import Any

import numpy as np

from metapg_gp import __version__
from metapg_gp.envs import get_env
from metapg_gp.envs.grid import evaluate_policy_grid
from metapg_gp.envs.spec import EnvSpec
from metapg_gp.errors import ConfigError, MetaPGError
from metapg_gp.genome.fingerprint import fingerprint as graph_fingerprint
from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring import fitness
from metapg_gp.scoring.budgets import Budget, Hurdle, get_budget
from metapg_gp.scoring.records import EvalResult, Status
from metapg_gp.train import runtime
from metapg_gp.train.hyperparams import SACHyperparams
from metapg_gp.zoo import get_loss

TRAIN_CHUNKS = 20  # the CPU limit is checked between chunks of training
ENGINES = ("lockstep", "sb3")


class _EvaluationError(Exception):
    def __init__(self, status: Status, message: str) -> None:
        super().__init__(message)
        self.status = status


def _is_physics_error(exc: BaseException) -> bool:
    return type(exc).__name__ == "PhysicsError"  # dm_control.rl.control, without importing it


class _CPUDeadline:
    """A limit on the CPU seconds of this process (None: no limit)."""

    def __init__(self, limit_s: float | None) -> None:
        self.limit_s = limit_s
        self.start = time.process_time()
        self.before = 0.0  # CPU seconds spent before a checkpoint this run resumed from

    def used(self) -> float:
        return time.process_time() - self.start + self.before

    def check(self, done: int, total: int) -> None:
        if self.limit_s is None or done >= total:
            return
        used = self.used()
        if used > self.limit_s:
            raise _EvaluationError(Status.TIMED_OUT,
                                   f"CPU budget exceeded: {used:.0f} CPU-s after {done} of "
                                   f"{total} training steps (limit {self.limit_s:.0f} CPU-s)")


def _train_graph(graph: LossGraph, spec: EnvSpec, seeds: Sequence[int], episodes: int,
                 hp: SACHyperparams, device: str, deadline: _CPUDeadline, engine: str,
                 threads: int | None, checkpoint: Any = None) -> Any:
    """Train all seeds; raises _EvaluationError for non-finite seeds or a spent CPU limit.

    With ``checkpoint``, lockstep training starts from its file when it holds this run and
    saves itself there after every chunk but the last (:mod:`metapg_gp.train.checkpoint`).
    """
    if engine == "sb3":
        from metapg_gp.train.baselines import train_sb3

        run = train_sb3("evolved-sac", spec, seeds, episodes, hp, graph=graph, threads=threads)
        if any(s is not Status.OK for s in run.status):
            raise _EvaluationError(Status.NONFINITE, next(m for m in run.messages if m))
        return run
    from metapg_gp.train.lockstep import LockstepTrainer

    total = episodes * spec.episode_length
    resumed = checkpoint.load() if checkpoint is not None else None
    if resumed is not None:
        trainer, meta = resumed
        done, deadline.before = int(meta["done"]), float(meta["cpu_s"])
    else:
        trainer = LockstepTrainer(graph, partial(_make_env, spec), seeds, hp, device=device,
                                  threads=threads, buffer_capacity=min(hp.buffer_size, total))
        done = 0
    try:
        chunk = max(1, math.ceil(total / TRAIN_CHUNKS))
        while done < total:
            step = min(chunk - done % chunk, total - done)  # chunk boundaries, resumed or not
            result = trainer.train(step)
            done += step
            if any(s is not Status.OK for s in result.status):
                bad = [m for m in result.messages if m]
                raise _EvaluationError(Status.NONFINITE, bad[0] if bad else "non-finite training")
            deadline.check(done, total)
            if checkpoint is not None and done < total:
                checkpoint.save(trainer, done, deadline.used())
        return result
    finally:
        trainer.close()


def _make_env(spec: EnvSpec, seed: int) -> Any:
    return spec.make(seed=seed)  # a module function: vector envs keep it, checkpoints pickle it


def _normalized_grid(policy: Any, spec: EnvSpec, configs: list[dict[str, float]],
                     episodes: int, seeds: Sequence[int]) -> np.ndarray:
    """Normalized returns ``[n_seeds, n_configs, episodes]``; raises on divergence."""
    raw = evaluate_policy_grid(policy, spec, configs, episodes, list(seeds),
                               n_policies=len(seeds), max_batch=512)
    if not np.isfinite(raw).all():
        raise _EvaluationError(Status.SIMULATOR_DIVERGED, "non-finite returns in evaluation")
    return spec.normalize(raw)


def _hurdle(graph: LossGraph, hurdle: Hurdle, env: str | None, device: str,
            deadline: _CPUDeadline, threads: int | None) -> float:
    spec = get_env(env or hurdle.env, protocol=hurdle.protocol)
    hp = spec.hyperparams.with_(**hurdle.hyperparams)
    result = _train_graph(graph, spec, hurdle.seeds, hurdle.train_episodes, hp, device, deadline,
                          "lockstep", threads)
    norm = _normalized_grid(result.policy, spec, [spec.config()], hurdle.eval_episodes,
                            hurdle.seeds)
    return float(fitness.f_perf(norm[:, 0]).mean())


def _score(run: Any, spec: EnvSpec, seeds: Sequence[int], budget: Budget, kappa: float,
           reference_std: tuple[float, float] | None
           ) -> tuple[dict[str, float], dict[str, list[float]], dict[str, Any]]:
    """Eq. 1-3 from a trained run's deterministic policies on the training config and grid."""
    grid = budget.grid(spec)  # the spec's grid, thinned by some budgets
    configs = [spec.config()] + [cfg for _, _, cfg in grid]
    norm = _normalized_grid(run.policy, spec, configs, budget.eval_episodes_for(spec),
                            seeds)
    perf = fitness.f_perf(norm[:, 0])
    by_param: dict[str, list[int]] = {}
    for k, (param, _, _) in enumerate(grid, start=1):
        by_param.setdefault(param, []).append(k)
    gen = fitness.f_gen({p: norm[:, idx] for p, idx in by_param.items()})
    per_config = {}
    for p, idx in by_param.items():
        per_seed = norm[:, idx].mean(axis=-1)  # [seeds, values]
        values = [grid[k - 1][1] for k in idx]
        per_config[p] = {"values": [list(v) if isinstance(v, tuple) else v for v in values],
                         "mean": per_seed.mean(axis=0).tolist(),
                         "std": per_seed.std(axis=0).tolist(),
                         "per_seed": per_seed.tolist()}
    extra = {"per_config": per_config, "curves": [list(r) for r in run.episode_returns],
             "train_wall_time_s": run.wall_time_s, "env_steps": run.env_steps,
             "updates": run.updates, "diagnostics": getattr(run, "diagnostics", {})}
    scores = fitness.summarize(perf, gen, kappa=kappa, reference_std=reference_std)
    return scores, {"f_perf": perf.tolist(), "f_gen": gen.tolist()}, extra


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
            1/:data:`TRAIN_CHUNKS` of its steps and resumes from when it holds this same
            evaluation (the run store's driver passes one per evaluation key); deleted when
            training ends. A resumed evaluation gives the record of an uninterrupted one
            (``cpu_s`` counts both parts) with ``extra["resumed_at_step"]``; an env that does
            not pickle trains on without checkpoints (``extra["checkpoint_off"]``).

    Returns:
        The record: scores ``f_perf``, ``f_gen``, their stds, ``f_perf_adj``, ``f_gen_adj``
        (objectives) and, with ``reference_std``, ``instability_*``; per-seed raw scores;
        ``extra["per_config"]`` (normalized return per perturbation value: mean, std and per
        seed), ``extra["curves"]`` (training episode returns per seed),
        ``extra["diagnostics"]`` (entropy and actor gradient norm over training).
    """
    start, cpu0 = time.monotonic(), time.process_time()
    record: dict[str, Any] = {"env": str(env), "budget": getattr(budget, "name", str(budget))}
    digest = fingerprint
    hurdle_score: float | None = None  # kept in a rejected record (the population plot's x)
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
        deadline = _CPUDeadline(plan.cpu_limit_s(spec, len(seeds)))
        saver: Any = None  # a metapg_gp.train.checkpoint.Checkpoint
        if algorithm == "graph":
            graph = get_loss(graph)
            if digest is None:
                fp = graph_fingerprint(graph)
                if not fp.valid:
                    raise _EvaluationError(fp.status, fp.reason or "invalid graph")
                digest = fp.digest
            if hurdle and plan.hurdle is not None:
                score = hurdle_score = _hurdle(graph, plan.hurdle, hurdle_env, device,
                                               deadline, threads)
                extra["hurdle_f_perf"] = score
                if score < plan.hurdle.threshold:
                    raise _EvaluationError(
                        Status.HURDLE_FAILED, f"hurdle {hurdle_env or plan.hurdle.env}: "
                                              f"normalized return {score:.3f} < "
                                              f"{plan.hurdle.threshold}")
            if checkpoint is not None and engine == "lockstep":
                from metapg_gp.train.checkpoint import Checkpoint

                saver = Checkpoint(str(checkpoint), {
                    "metapg": __version__, "fingerprint": digest, "env": str(env),
                    "task": task, "protocol": spec.protocol, "seeds": list(seeds),
                    "budget": plan.name, "hyperparams": hp.to_dict(),
                    "episodes": plan.episodes(spec), "device": str(device)})
            try:
                run = _train_graph(graph, spec, seeds, plan.episodes(spec), hp, device,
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
                raise _EvaluationError(Status.NONFINITE, next(m for m in run.messages if m))
        with runtime.torch_threads(threads):
            scores, per_seed, more = _score(run, spec, seeds, plan, kappa, reference_std)
        extra.update(more)
        extra["cpu_s"] = time.process_time() - cpu0 + deadline.before
        return EvalResult(fingerprint=digest, status=Status.OK, scores=scores,
                          per_seed=per_seed, extra=extra,
                          wall_time=time.monotonic() - start, **record)
    except _EvaluationError as exc:
        kept = {} if hurdle_score is None else {"hurdle_f_perf": hurdle_score}
        return EvalResult.failure(exc.status, str(exc), fingerprint=digest, extra=kept,
                                  wall_time=time.monotonic() - start, **record)
    except MetaPGError as exc:  # bad arguments: one line, no traceback
        return EvalResult.failure(Status.ERROR, f"{type(exc).__name__}: {exc}",
                                  fingerprint=digest, wall_time=time.monotonic() - start,
                                  **record)
    except Exception as exc:  # noqa: BLE001 - never raises (docs/design.md "Failure rules")
        status = Status.SIMULATOR_DIVERGED if _is_physics_error(exc) else Status.ERROR
        text = f"{type(exc).__name__}: {exc}"
        if status is Status.ERROR:
            text += "\n" + traceback.format_exc(limit=5)
        return EvalResult.failure(status, text, fingerprint=digest,
                                  wall_time=time.monotonic() - start, **record)
