"""The lockstep trainer's alternatives, measured against it in one run (the evidence behind the
trainer's formulation choices; see the README's performance section).

Run: ``python benchmarks/bench_alternatives.py`` (about 2 minutes on 2 cores) or a part of it
with ``--only squash|compile|processes|vector-env|adam``.

# what is measured
- ``squash``: forward + backward of the squashed Gaussian's sample and log-density for
  ``[seeds, batch, 1]`` tensors: the fused autograd node (``nets.squash_sample_log_prob``)
  against the generic composition (``squash_sample`` then ``squash_log_prob``), microseconds per
  call, best of ``rounds``.
- ``compile``: ``torch.compile`` of the two compiled losses (critic and policy, on stacked
  parameters, autograd and the same Adam/Polyak around them) against the eager lockstep update,
  both at ``seeds`` x 256x256, batch 64: seconds to compile (first call) and agent-updates/s.
- ``processes``: one process with ``seeds`` seeds on ``threads`` intra-op threads against two
  processes with half the seeds each on one thread, run at the same time: agent-updates/s of
  the whole machine.
- ``vector-env``: stepping ``seeds`` gymnasium Pendulum-v1 envs one by one (as the trainer
  does) against one ``VectorPendulum`` step, microseconds per lockstep step.
- ``adam``: the trainer's ``StackedAdam`` (one ``torch._fused_adam_`` call, no per-step Python)
  against ``torch.optim.Adam(fused=True)`` and ``torch.optim.Adam(foreach=True)`` on the same
  stacked actor and critic tensors: microseconds per step of both optimizers, and the whole
  lockstep update's agent-updates/s with each.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from benchmarks.settings import command, flags, parse_settings, pop_switch


@dataclasses.dataclass
class Args:
    """Benchmark settings."""

    seeds: int = 10
    """lockstep seeds"""
    hidden: int = 256
    """hidden units of both networks' two layers"""
    updates: int = 200
    """timed updates per round"""
    rounds: int = 3
    """timing rounds; each measurement keeps its best"""
    threads: int = 2
    """torch threads"""
    only: str = ""
    """one of squash, compile, processes, vector-env, adam (empty: all)"""


def _trainer(seeds: int, hidden: int, threads: int) -> Any:
    from metapg_gp.train.hyperparams import SACHyperparams
    from metapg_gp.train.lockstep import LockstepTrainer

    hp = SACHyperparams(batch_size=64, hidden=(hidden, hidden), learning_starts=1000)
    lock = LockstepTrainer("sac", lambda s: gym.make("Pendulum-v1"), list(range(seeds)), hp,
                           threads=threads, buffer_capacity=1001)
    lock.train(1000)  # fills the buffers with random actions, no updates
    return lock


def _best_rate(run: Callable[[int], None], n: int, rounds: int, agents: int) -> float:
    best = 0.0
    for _ in range(rounds):
        t = time.perf_counter()
        run(n)
        best = max(best, agents * n / (time.perf_counter() - t))
    return best


def _best_us(fn: Callable[[], object], rounds: int, calls: int = 1000) -> float:
    """Best of ``rounds`` mean microseconds per call over ``calls`` calls."""
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t) / calls)
    return best * 1e6


def bench_squash(args: Args) -> dict[str, float]:
    from metapg_gp.language.nets import (
        DistParams,
        squash_log_prob,
        squash_sample,
        squash_sample_log_prob,
    )

    torch.set_num_threads(args.threads)
    mean = torch.randn(args.seeds, 64, 1, requires_grad=True)
    log_std = torch.randn(args.seeds, 64, 1, requires_grad=True)
    noise = torch.randn(args.seeds, 64, 1)

    def generic() -> None:
        d = DistParams(mean, log_std)
        a, u = squash_sample(d, noise)
        (a.sum() + squash_log_prob(d, u).sum()).backward()

    def fused() -> None:
        a, lp = squash_sample_log_prob(DistParams(mean, log_std), noise)
        (a.sum() + lp.sum()).backward()

    return {"generic_us": _best_us(generic, args.rounds), "fused_us": _best_us(fused, args.rounds)}


def bench_compile(args: Args) -> dict[str, float]:
    from metapg_gp.language.nets import LossInputs
    from metapg_gp.train.learner import loss_grads
    from metapg_gp.train.stacked import StackedNetworks, detached

    lock = _trainer(args.seeds, args.hidden, args.threads)
    learner, params = lock.learner, lock.learner.params
    K, A = params.n_critics, params.act_dim

    def loss_fn(output: str) -> Callable[..., torch.Tensor]:
        def f(actor: list[torch.Tensor], critic: list[torch.Tensor], target: list[torch.Tensor],
              batch: tuple[torch.Tensor, ...], noise: torch.Tensor) -> torch.Tensor:
            nets = StackedNetworks(actor, critic, target, K, A)
            return learner.loss.loss(output, nets, LossInputs(*batch), noise)
        return f

    critic_c = torch.compile(loss_fn("critic_loss"), dynamic=False)
    policy_c = torch.compile(loss_fn("policy_loss"), dynamic=False)

    def compiled_update(n: int) -> None:
        # LockstepTrainer._update + LockstepLearner.update with the losses swapped for their
        # compiled versions (no non-finite masking: the SAC graph stays finite here)
        with lock._runtime():
            for _ in range(n):
                batch = tuple(lock.buffer.sample(lock._gens))
                for k, gen in enumerate(lock._gens):
                    lock._noise[k].normal_(generator=gen)
                loss = critic_c(detached(params.actor), params.critic, detached(params.target),
                                batch, lock._noise)
                learner.critic_opt.step(loss_grads(loss, params.critic))
                loss = policy_c(params.actor, detached(params.critic), detached(params.target),
                                batch, lock._noise)
                learner.actor_opt.step(loss_grads(loss, params.actor))
                torch._foreach_lerp_(learner._target, learner._critic_alias, learner.tau)

    t = time.perf_counter()
    compiled_update(1)
    compile_s = time.perf_counter() - t
    lock.update(20)
    compiled_update(20)
    eager = _best_rate(lock.update, args.updates, args.rounds, args.seeds)
    compiled = _best_rate(compiled_update, args.updates, args.rounds, args.seeds)
    lock.close()
    return {"compile_s": compile_s, "eager_updates_per_s": eager,
            "compiled_updates_per_s": compiled}


def _worker(args: Args) -> float:
    """One process's agent-updates/s (``--worker``)."""
    lock = _trainer(args.seeds, args.hidden, args.threads)
    lock.update(20)
    rate = _best_rate(lock.update, args.updates, args.rounds, args.seeds)
    lock.close()
    return rate


def _spawn(args: Args, seeds: int, threads: int, copies: int) -> float:
    """Sum of ``copies`` concurrent worker processes' rates."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    worker = flags(dataclasses.replace(args, seeds=seeds, threads=threads, only=""))
    procs = [subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker", *worker],
                              stdout=subprocess.PIPE, text=True, env=env)
             for _ in range(copies)]
    outs = [p.communicate()[0] for p in procs]
    if any(p.returncode for p in procs):
        raise RuntimeError("a worker process failed")
    return sum(json.loads(o.strip().splitlines()[-1])["rate"] for o in outs)


def bench_processes(args: Args) -> dict[str, float]:
    half = max(args.seeds // 2, 1)
    return {"one_process": _spawn(args, args.seeds, args.threads, 1),
            "two_processes": _spawn(args, half, 1, 2)}


def bench_vector_env(args: Args) -> dict[str, float]:
    from metapg_gp.envs import get_env

    spec = get_env("pendulum")
    envs = [spec.make(seed=s) for s in range(args.seeds)]
    for i, e in enumerate(envs):
        e.reset(seed=i)
    vec = spec.make_vector([spec.config()] * args.seeds)
    vec.reset(seed=0)  # sub-env i gets seed i
    actions = np.zeros((args.seeds, 1), dtype=np.float32)

    def one_by_one() -> None:
        for i, e in enumerate(envs):
            _, _, term, trunc, _ = e.step(actions[i])
            if term or trunc:
                e.reset()

    return {"gym_us": _best_us(one_by_one, args.rounds),
            "vector_us": _best_us(lambda: vec.step(actions), args.rounds)}


class _TorchAdam:
    """``torch.optim.Adam`` behind the trainer's optimizer interface (``step(grads)``)."""

    def __init__(self, params: list[torch.Tensor], **kw: Any) -> None:
        self.params = params
        self.opt = torch.optim.Adam(params, lr=3e-4, **kw)

    def step(self, grads: list[torch.Tensor]) -> None:
        for p, g in zip(self.params, grads, strict=True):
            p.grad = g
        self.opt.step()

    def sweep_tiny(self) -> None:  # torch's Adam has no denormal sweep
        pass


def bench_adam(args: Args) -> dict[str, float]:
    from metapg_gp.train.optim import StackedAdam

    torch.set_num_threads(args.threads)
    lock = _trainer(args.seeds, args.hidden, args.threads)
    learner, params = lock.learner, lock.learner.params
    groups = [params.critic, params.actor]
    grads = [[torch.randn_like(p) * 1e-3 for p in g] for g in groups]

    def copies() -> list[list[torch.Tensor]]:
        return [[p.detach().clone() for p in g] for g in groups]

    ours = [StackedAdam(g) for g in copies()]
    fused = [_TorchAdam(g, fused=True) for g in copies()]
    foreach = [_TorchAdam(g, foreach=True) for g in copies()]

    def stepper(opts: list[Any]) -> Callable[[], None]:
        def f() -> None:
            for o, g in zip(opts, grads, strict=True):
                o.step(g)
        return f

    out = {f"{name}_step_us": _best_us(stepper(opts), args.rounds, calls=200)
           for name, opts in (("stacked", ours), ("fused", fused), ("foreach", foreach))}
    lock.update(20)
    out["stacked_updates_per_s"] = _best_rate(lock.update, args.updates, args.rounds,
                                              args.seeds)
    for name, kw in (("fused", {"fused": True}), ("foreach", {"foreach": True})):
        learner.critic_opt = _TorchAdam(params.critic, **kw)  # type: ignore[assignment]
        learner.actor_opt = _TorchAdam(params.actor, **kw)  # type: ignore[assignment]
        lock.update(20)
        out[f"{name}_updates_per_s"] = _best_rate(lock.update, args.updates, args.rounds,
                                                  args.seeds)
    lock.close()
    return out


PARTS: dict[str, Callable[[Args], dict[str, float]]] = {
    "squash": bench_squash, "compile": bench_compile, "processes": bench_processes,
    "vector-env": bench_vector_env, "adam": bench_adam}


def format_part(name: str, r: dict[str, float], args: Args) -> str:
    if name == "squash":
        return (f"squash, [{args.seeds},64,1] fwd+bwd: generic {r['generic_us']:.1f} us, fused "
                f"{r['fused_us']:.1f} us ({r['generic_us'] / r['fused_us']:.2f}x faster)")
    if name == "compile":
        return (f"torch.compile of both losses: {r['compile_s']:.1f} s to compile; "
                f"{r['compiled_updates_per_s']:.0f} agent-updates/s vs eager "
                f"{r['eager_updates_per_s']:.0f} "
                f"({r['compiled_updates_per_s'] / r['eager_updates_per_s']:.2f}x)")
    if name == "processes":
        return (f"{args.seeds} seeds: one process on {args.threads} threads "
                f"{r['one_process']:.0f} agent-updates/s; two 1-thread processes of "
                f"{max(args.seeds // 2, 1)} seeds {r['two_processes']:.0f} "
                f"({r['two_processes'] / r['one_process']:.2f}x)")
    if name == "adam":
        return (f"Adam on the stacked actor+critic tensors ({args.seeds} seeds x "
                f"{args.hidden}x{args.hidden}): StackedAdam {r['stacked_step_us']:.0f} us/step, "
                f"torch.optim.Adam(fused=True) {r['fused_step_us']:.0f} us, foreach "
                f"{r['foreach_step_us']:.0f} us; whole update {r['stacked_updates_per_s']:.0f} "
                f"vs {r['fused_updates_per_s']:.0f} (fused) vs {r['foreach_updates_per_s']:.0f} "
                f"(foreach) agent-updates/s "
                f"({r['stacked_updates_per_s'] / r['fused_updates_per_s']:.2f}x over fused)")
    return (f"Pendulum, {args.seeds} envs per lockstep step: one by one {r['gym_us']:.1f} us, "
            f"VectorPendulum {r['vector_us']:.1f} us")


def main(argv: list[str] | None = None) -> int:
    argv, worker = pop_switch(argv, "--worker")  # a process of the ``processes`` part
    args = parse_settings(Args, argv, __doc__)
    if worker:
        torch.set_num_threads(args.threads)
        print(json.dumps({"rate": _worker(args)}))
        return 0
    if args.only and args.only not in PARTS:
        raise SystemExit(f"--only must be one of {', '.join(PARTS)}, got {args.only!r}")
    prev = torch.get_num_threads()
    try:
        for name, fn in PARTS.items():
            if not args.only or args.only == name:
                print(format_part(name, fn(args), args), flush=True)
    finally:
        torch.set_num_threads(prev)
    print(f"command: {command('bench_alternatives', args)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
