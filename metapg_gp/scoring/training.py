"""What an evaluation trains and how its policies are scored (the parts of
:func:`~metapg_gp.scoring.evaluate.evaluate` and
:func:`~metapg_gp.scoring.evaluate.evaluate_many`): the CPU limit, lockstep training of one or
K graphs (:mod:`metapg_gp.train.lockstep`, K x N agents at once), the hurdle (App. A "Hurdle
evaluations"), the deterministic evaluation on the training config and the generalization
grid, and the scores of Eq. 1-3.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from functools import partial
from typing import Any

import numpy as np

from metapg_gp.envs import get_env
from metapg_gp.envs.grid import evaluate_policy_grid
from metapg_gp.envs.spec import EnvSpec
from metapg_gp.genome.graph import LossGraph
from metapg_gp.scoring import fitness
from metapg_gp.scoring.budgets import Budget, Hurdle
from metapg_gp.scoring.records import Status
from metapg_gp.train.hyperparams import SACHyperparams

TRAIN_CHUNKS = 20  # the CPU limit is checked between chunks of training


class EvaluationError(Exception):
    """An evaluation that ends with a failure status (its record says which and why)."""

    def __init__(self, status: Status, message: str) -> None:
        super().__init__(message)
        self.status = status


def is_physics_error(exc: BaseException) -> bool:
    """dm_control's ``PhysicsError`` (a diverged simulator), without importing dm_control."""
    return type(exc).__name__ == "PhysicsError"


class CPUDeadline:
    """A limit on the CPU seconds of this process (None: no limit)."""

    def __init__(self, limit_s: float | None) -> None:
        self.limit_s = limit_s
        self.start = time.process_time()
        self.before = 0.0  # CPU seconds spent before a checkpoint this run resumed from

    def used(self) -> float:
        return time.process_time() - self.start + self.before

    def check(self, done: int, total: int) -> None:
        """Raises EvaluationError (``timed_out``) once the limit is spent before ``total``."""
        if self.limit_s is None or done >= total:
            return
        used = self.used()
        if used > self.limit_s:
            raise EvaluationError(Status.TIMED_OUT,
                                  f"CPU budget exceeded: {used:.0f} CPU-s after {done} of "
                                  f"{total} training steps (limit {self.limit_s:.0f} CPU-s)")


def make_env(spec: EnvSpec, seed: int) -> Any:
    """``spec``'s env for ``seed`` (a module function: vector envs keep it, checkpoints
    pickle it)."""
    return spec.make(seed=seed)


def train_lockstep(graphs: Sequence[LossGraph], spec: EnvSpec, seeds: Sequence[int],
                   episodes: int, hp: SACHyperparams, device: str, deadline: CPUDeadline,
                   threads: int | None, checkpoint: Any = None) -> list[Any]:
    """Train every graph on every seed at once; each graph's
    :class:`~metapg_gp.train.lockstep.LockstepResult` (a graph with a non-finite seed keeps
    its status; the others are not affected). Training stops early once every graph has a
    non-finite seed. Raises EvaluationError when the CPU limit is spent.

    With ``checkpoint``, training starts from its file when it holds this run and saves
    itself there after every chunk but the last (:mod:`metapg_gp.train.checkpoint`).
    """
    from metapg_gp.train.lockstep import LockstepTrainer

    total = episodes * spec.episode_length
    resumed = checkpoint.load() if checkpoint is not None else None
    if resumed is not None:
        trainer, meta = resumed
        done, deadline.before = int(meta["done"]), float(meta["cpu_s"])
    else:
        trainer = LockstepTrainer(list(graphs), partial(make_env, spec), seeds, hp,
                                  device=device, threads=threads,
                                  buffer_capacity=min(hp.buffer_size, total))
        done = 0
    try:
        chunk = max(1, math.ceil(total / TRAIN_CHUNKS))
        while done < total:
            step = min(chunk - done % chunk, total - done)  # chunk boundaries, resumed or not
            trainer.train(step)
            done += step
            status, n = trainer.status, len(trainer.seeds)
            if all(any(x is not Status.OK for x in status[k * n:(k + 1) * n])
                   for k in range(len(graphs))):
                break  # every graph has a non-finite seed: each one's record is a failure
            deadline.check(done, total)
            if checkpoint is not None and done < total:
                checkpoint.save(trainer, done, deadline.used())
        return [trainer.result_of(k) for k in range(len(graphs))]
    finally:
        trainer.close()


def failed(run: Any) -> EvaluationError | None:
    """The failure of a trained run with a non-finite seed (None when every seed is OK)."""
    if all(s is Status.OK for s in run.status):
        return None
    bad = [m for m in run.messages if m]
    return EvaluationError(Status.NONFINITE, bad[0] if bad else "non-finite training")


def train_graph(graph: LossGraph, spec: EnvSpec, seeds: Sequence[int], episodes: int,
                hp: SACHyperparams, device: str, deadline: CPUDeadline, engine: str,
                threads: int | None, checkpoint: Any = None) -> Any:
    """Train all seeds of one graph; raises EvaluationError for non-finite seeds or a spent
    CPU limit (``engine``: ``lockstep`` or ``sb3``)."""
    if engine == "sb3":
        from metapg_gp.train.baselines import train_sb3

        run = train_sb3("evolved-sac", spec, seeds, episodes, hp, graph=graph, threads=threads)
    else:
        run = train_lockstep([graph], spec, seeds, episodes, hp, device, deadline, threads,
                             checkpoint)[0]
    error = failed(run)
    if error is not None:
        raise error
    return run


def normalized_grid(policy: Any, spec: EnvSpec, configs: list[dict[str, float]],
                    episodes: int, seeds: Sequence[int]) -> np.ndarray:
    """Normalized returns ``[n_seeds, n_configs, episodes]``; raises on divergence."""
    raw = evaluate_policy_grid(policy, spec, configs, episodes, list(seeds),
                               n_policies=len(seeds), max_batch=512)
    if not np.isfinite(raw).all():
        raise EvaluationError(Status.SIMULATOR_DIVERGED, "non-finite returns in evaluation")
    return spec.normalize(raw)


def hurdle_spec(hurdle: Hurdle, env: str | None) -> tuple[EnvSpec, SACHyperparams]:
    """The hurdle's env spec and hyperparameters (``env``: another hurdle env)."""
    spec = get_env(env or hurdle.env, protocol=hurdle.protocol)
    return spec, spec.hyperparams.with_(**hurdle.hyperparams)


def hurdle_score(run: Any, hurdle: Hurdle, spec: EnvSpec) -> float:
    """A hurdle run's mean normalized return on the hurdle env's training config."""
    error = failed(run)
    if error is not None:
        raise error
    norm = normalized_grid(run.policy, spec, [spec.config()], hurdle.eval_episodes,
                           hurdle.seeds)
    return float(fitness.f_perf(norm[:, 0]).mean())


def score(run: Any, spec: EnvSpec, seeds: Sequence[int], budget: Budget, kappa: float,
          reference_std: tuple[float, float] | None
          ) -> tuple[dict[str, float], dict[str, list[float]], dict[str, Any]]:
    """Eq. 1-3 from a trained run's deterministic policies on the training config and grid."""
    grid = budget.grid(spec)  # the spec's grid, thinned by some budgets
    configs = [spec.config()] + [cfg for _, _, cfg in grid]
    norm = normalized_grid(run.policy, spec, configs, budget.eval_episodes_for(spec), seeds)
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


__all__ = ["TRAIN_CHUNKS", "CPUDeadline", "EvaluationError", "failed", "hurdle_score",
           "hurdle_spec", "is_physics_error", "make_env", "normalized_grid", "score",
           "train_graph", "train_lockstep"]
