"""Lockstep trainer: N seeds of one loss graph, or of each of K graphs, trained at once in one
process (docs/design.md "Compile and train"; the paper trains every candidate loss on several
seeds, Sec. 3.3).

**Many candidates.** Given K graphs and S seeds the trainer runs K x S agents, slot
``k * S + s`` being graph ``k`` with seed ``s`` (its env, buffer, networks, Adam state and
random streams are those seed ``s`` has alone), and the graphs' losses are one batched
function (:class:`~metapg_gp.genome.batch.CompiledBatch`). A slot trains bit for bit as its
graph and seed train alone (``tests/test_batch.py``); :meth:`LockstepTrainer.result_of` gives
each graph's result.

Each seed has its own environment (``make_env(seed)``), replay buffer, networks and Adam
state, and its own random streams (init, exploration, minibatches, loss noise), so a seed's
run does not depend on which other seeds share the process. Per environment step, as SB3's
``SAC.learn`` with ``train_freq=1``: act (uniform random actions in the env bounds before
``learning_starts``, then a squashed Gaussian sample rescaled to the bounds) -> step all
environments -> store -> ``gradient_steps`` updates (see
:class:`~metapg_gp.train.learner.LockstepLearner` for the update, which matches
:class:`~metapg_gp.train.sb3.EvolvedSAC`'s).

**Parallel envs per seed** (the Brax training table, App. C: 128 per seed). A seed may step E
envs as one batch: ``make_env(seed)`` returns a :class:`gymnasium.vector.VectorEnv` with
``num_envs = E`` (autoreset ``same_step``: an ended sub-env is reset within the step and
``info["final_obs"]`` holds its last observation), or ``envs_per_seed = E`` (or a
hyperparameter object with an ``envs_per_seed`` field) asks for E copies of the single env
``make_env(seed)`` in a ``SyncVectorEnv``. Then one step acts for all N x E observations at
once (one forward pass), stores the seed's E transitions in its buffer (sub-env order) and runs
``gradient_steps`` updates, as Brax's SAC does per ``grad_updates_per_step``. Step counts
(``train(steps)``, ``learning_starts``, ``env_steps``, episode ends) are transitions per seed,
E per batched step; ``train(steps)`` runs batched steps until the seed has collected at least
``steps`` more transitions (cumulatively, so chunked calls add up to the same run). The envs,
their seeding and their stepping are :class:`~metapg_gp.train.seed_envs.SeedEnvs`: sub-env j
of seed s first resets with seed :func:`~metapg_gp.train.seed_envs.sub_env_seeds` ``(s, E)[j]``
(drawn from a child of ``SeedSequence(s)`` that no other stream uses); later episodes continue
each sub-env's own generator. With one env per seed (E = 1, a plain ``gymnasium.Env``) every
array, random draw and update is the one-env trainer's, bit for bit.

Updates run in the calling thread on ``threads`` intra-op threads, one by default (see
:mod:`metapg_gp.train.runtime`: more threads are faster only on an otherwise idle machine).
Denormals are flushed (:mod:`metapg_gp.train.runtime`; Adam's moments are also swept of
values below 1e-30 every ``sweep_every`` updates, since OpenMP threads created before the
trainer keep their own floating-point mode); glibc's allocator can be tuned against page
faults (``tune_malloc``, opt-in).

Every ``log_every`` updates each seed logs its policy entropy and actor gradient norm (the
paper's analysis figure, Sec. 4.3), defined as :class:`~metapg_gp.train.sb3.EvolvedSAC` logs
them, with a private per-seed generator, so logging changes no training stream.

**Checkpoints.** A trainer pickles whole (networks, Adam moments, replay buffers, every random
stream, the environments and the training curves; the compiled loss is compiled again from
the graph), so training stopped after ``train(k)`` and continued from the pickle with
``train(n - k)`` gives the same run as ``train(n)``, bit for bit
(:mod:`metapg_gp.train.checkpoint`).

A seed whose loss (or, checked every ``check_every`` updates and at the end, a parameter)
becomes non-finite is frozen with status ``"nonfinite"``; the others train on.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import VectorEnv
from torch import Tensor

from metapg_gp.genome.batch import compile_batch
from metapg_gp.genome.graph import LossGraph
from metapg_gp.status import Status
from metapg_gp.train import runtime
from metapg_gp.train.buffer import StackedReplayBuffer
from metapg_gp.train.hyperparams import SACHyperparams
from metapg_gp.train.learner import LockstepLearner
from metapg_gp.train.mlp import mlp_forward
from metapg_gp.train.seed_envs import SeedEnvs, seed_streams
from metapg_gp.train.stacked import StackedParams
from metapg_gp.zoo import get_loss


class StackedPolicy:
    """Deterministic policies of N seeds, batched: ``act(obs[N, M, S]) -> [N, M, A]``.

    Actions are ``tanh(mu(s))`` in [-1, 1] (SB3's ``predict(deterministic=True)`` before
    rescaling); :meth:`to_env` rescales them to the environment's bounds.

    Args:
        actor: Stacked actor layers (copied).
        act_dim: A.
        low: Lower action bounds of the environment ``[A]``.
        high: Upper action bounds ``[A]``.
    """

    def __init__(self, actor: Sequence[Tensor], act_dim: int, low: np.ndarray,
                 high: np.ndarray) -> None:
        self.layers = [t.detach().to("cpu", copy=True) for t in actor]
        self.act_dim = act_dim
        self.low = np.asarray(low, dtype=np.float32)
        self.high = np.asarray(high, dtype=np.float32)

    @property
    def n_seeds(self) -> int:
        return self.layers[0].shape[0]

    def __call__(self, obs: np.ndarray | Tensor) -> np.ndarray | Tensor:
        """Actions for observations ``[N, M, S]`` (or ``[N, S]``); numpy in, numpy out."""
        x = torch.as_tensor(obs, dtype=torch.float32)
        flat = x.dim() == 2
        if flat:
            x = x[:, None]
        with torch.no_grad():
            a = torch.tanh(mlp_forward(self.layers, x)[..., :self.act_dim])
        if flat:
            a = a[:, 0]
        return a.numpy() if isinstance(obs, np.ndarray) else a

    act = __call__

    def to_env(self, action: np.ndarray) -> np.ndarray:
        """Rescale [-1, 1] actions to the environment's bounds (SB3's ``unscale_action``)."""
        return self.low + 0.5 * (action + 1.0) * (self.high - self.low)

    def seed(self, i: int) -> StackedPolicy:
        """Seed ``i`` alone, as a one-seed ``StackedPolicy``."""
        return StackedPolicy([t[i:i + 1] for t in self.layers], self.act_dim, self.low,
                             self.high)


@dataclass(frozen=True)
class LockstepResult:
    """What a lockstep run returns.

    Attributes:
        seeds: The seeds, in order.
        status: Per seed, ``"ok"`` or ``"nonfinite"``.
        messages: Per seed, empty or what became non-finite when.
        episode_returns: Per seed, the return of every finished training episode (unscaled
            rewards): the training curve.
        episode_ends: Per seed, the environment step (1-based; transitions of the seed) at
            which each episode ended.
        policy: The deterministic policies, batched over seeds.
        env_steps: Environment steps per seed (transitions: batched steps x envs per seed).
        updates: Gradient updates per seed.
        wall_time_s: Seconds spent in :meth:`LockstepTrainer.train`.
        diagnostics: Entropy and actor gradient norm per seed over training
            (:attr:`LockstepTrainer.diagnostics`).
    """

    seeds: tuple[int, ...]
    status: tuple[Status, ...]
    messages: tuple[str, ...]
    episode_returns: tuple[tuple[float, ...], ...]
    episode_ends: tuple[tuple[int, ...], ...]
    policy: StackedPolicy
    env_steps: int
    updates: int
    wall_time_s: float
    diagnostics: dict[str, list] = field(default_factory=dict)


class LockstepTrainer:
    """Train N seeds of one loss graph together (see the module docstring).

    Args:
        graph: Loss graph, zoo name or graph JSON path, or a list of K of them (see the module
            docstring: K x N agents).
        make_env: ``make_env(seed) -> gymnasium.Env`` with Box observation and action spaces,
            or a ``same_step`` :class:`gymnasium.vector.VectorEnv` of E such envs (see the
            module docstring).
        seeds: One seed per agent of each graph (N = its length); also seeds each env's
            first reset.
        hyperparams: SAC hyperparameters (paper defaults).
        device: Torch device of networks and buffers (CPU is the default and tested path).
        threads: Torch intra-op threads while training (default 1; None: torch's current
            setting); restored when training returns.
        buffer_capacity: Transitions kept per seed (default ``hyperparams.buffer_size``).
        check_every: Updates between per-seed checks of parameter finiteness.
        flush_denormal: Flush denormals to zero while training (see
            :mod:`metapg_gp.train.runtime`).
        sweep_every: Updates between sweeps of Adam moments below 1e-30 to zero (0: never).
        tune_malloc: Raise glibc's mmap/trim thresholds for this process (once, for good),
            so the update's temporaries are not page-faulted in again every step (see
            :mod:`metapg_gp.train.runtime`); off by default.
        log_every: Updates between two entropy / gradient-norm log points (0: no log).
        envs_per_seed: Parallel envs per seed, E (None: ``hyperparams.envs_per_seed`` when it
            is more than 1, else as ``make_env`` returns: a vector env's ``num_envs`` or 1).
    """

    def __init__(self, graph: LossGraph | str | Sequence[LossGraph | str],
                 make_env: Callable[[int], gym.Env | VectorEnv],
                 seeds: Sequence[int], hyperparams: SACHyperparams | None = None, *,
                 device: torch.device | str = "cpu",
                 threads: int | None = runtime.DEFAULT_THREADS,
                 buffer_capacity: int | None = None, check_every: int = 1000,
                 flush_denormal: bool = True, sweep_every: int = 100,
                 tune_malloc: bool = False, log_every: int = 1000,
                 envs_per_seed: int | None = None) -> None:
        if not seeds:
            raise ValueError("LockstepTrainer needs at least one seed")
        self.hp = hyperparams or SACHyperparams()
        self.graphs = ([get_loss(graph)] if isinstance(graph, (LossGraph, str))
                       else [get_loss(g) for g in graph])
        if not self.graphs:
            raise ValueError("LockstepTrainer needs at least one graph")
        self.graph = self.graphs[0]
        self.seeds = tuple(int(s) for s in seeds)
        self.loss = compile_batch(self.graphs, len(self.seeds))
        self.slot_seeds = self.seeds * len(self.graphs)  # graph-major: slot k * S + s
        self.device = torch.device(device)
        if envs_per_seed is None and self.hp.envs_per_seed != 1:
            envs_per_seed = self.hp.envs_per_seed
        if envs_per_seed is not None and envs_per_seed < 1:
            raise ValueError(f"envs_per_seed must be at least 1, got {envs_per_seed}")
        self.envs = SeedEnvs(make_env, self.slot_seeds, envs_per_seed, self.hp.gamma)
        self.vector, self.envs_per_seed = self.envs.vector, self.envs.envs_per_seed
        E = self.envs_per_seed
        self.obs_dim, self.act_dim = self.envs.obs_dim, self.envs.act_dim
        self.low, self.high = self.envs.low, self.envs.high
        self.threads = threads
        N = len(self.slot_seeds)
        self.check_every = check_every
        self.sweep_every = sweep_every
        self.flush_denormal = flush_denormal and self.device.type == "cpu"
        if tune_malloc and self.device.type == "cpu":
            runtime.tune_malloc()
        capacity = buffer_capacity or self.hp.buffer_size

        hp, dev, S, A, B = self.hp, self.device, self.obs_dim, self.act_dim, self.hp.batch_size
        streams = [seed_streams(s) for s in self.slot_seeds]
        self._np_rngs = [np.random.default_rng(c) for _, _, c in streams]
        params = StackedParams.init([torch.Generator().manual_seed(a) for a, _, _ in streams],
                                    S, A, hidden=hp.hidden, n_critics=hp.n_critics, device=dev)
        self.learner = LockstepLearner(self.loss, params, hp)
        self.buffer = StackedReplayBuffer(N, capacity, S, A, B, device=dev)
        self._gens = [torch.Generator(device=dev).manual_seed(b) for _, b, _ in streams]
        # EvolvedSAC seeds its entropy generator with the model's seed
        self._entropy_gens = [torch.Generator(device=dev).manual_seed(s)
                              for s in self.slot_seeds]
        self._noise_counts = [n for n in self.loss.noise_counts for _ in self.seeds]
        self.log_every = log_every
        self._entropy_noise = torch.zeros(N, B, A, device=dev)
        self._log: dict[str, list] = {"updates": [], "entropy": [[] for _ in range(N)],
                                      "actor_grad_norm": [[] for _ in range(N)]}
        self._noise = torch.zeros(N, self.loss.n_noise, B, A, device=dev)
        self._act_noise = torch.zeros(N, E, A, device=dev)
        self._obs_t = torch.zeros(N, E, S, device=dev)

        self._actions = np.zeros((N, E, self.act_dim), dtype=np.float32)
        self._target_steps = 0
        self.updates = 0
        self.wall_time_s = 0.0

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict[str, object]:
        """The whole training state but the compiled loss, which :meth:`__setstate__`
        compiles again from :attr:`graph` (see :mod:`metapg_gp.train.checkpoint`)."""
        return {k: v for k, v in self.__dict__.items() if k != "loss"}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self.loss = self.learner.loss = compile_batch(self.graphs, len(self.seeds))

    # ------------------------------------------------------------------ running
    @contextlib.contextmanager
    def _runtime(self) -> Iterator[None]:
        with runtime.torch_threads(self.threads):
            if self.flush_denormal:
                runtime.flush_denormal(True)
            try:
                yield
            finally:
                if self.flush_denormal:
                    runtime.flush_denormal(False)

    def train(self, steps: int) -> LockstepResult:
        """Run ``steps`` more environment steps per seed (callable repeatedly); with E envs
        per seed, batched steps until ``steps`` more transitions per seed (cumulative target).

        Returns:
            The result so far (policies are copies taken now).
        """
        start = time.perf_counter()
        hp = self.hp
        self._target_steps += steps
        shape = (self.envs_per_seed, self.act_dim) if self.vector else self.act_dim
        with self._runtime():
            while self.env_steps < self._target_steps:
                if self.env_steps >= hp.learning_starts:
                    self._act()
                else:
                    for i, rng in enumerate(self._np_rngs):
                        self._actions[i] = rng.uniform(-1.0, 1.0, shape)
                self._step_envs()
                if self.env_steps > hp.learning_starts:  # SB3: collect one step, then train
                    self._update(hp.gradient_steps)
            self._check_parameters()
        self.wall_time_s += time.perf_counter() - start
        return self.result()

    def update(self, n: int) -> None:
        """``n`` gradient updates of every seed on the current buffers, without stepping the
        environments (benchmarks; the buffers must hold data, e.g. after ``train``)."""
        if self.buffer.size == 0:
            raise RuntimeError("update() needs filled replay buffers: call train() first")
        start = time.perf_counter()
        with self._runtime():
            self._update(n)
        self.wall_time_s += time.perf_counter() - start

    def _update(self, n: int) -> None:
        for _ in range(n):
            batch = self.buffer.sample(self._gens)
            for k, (gen, n) in enumerate(zip(self._gens, self._noise_counts, strict=True)):
                self._noise[k, :n].normal_(generator=gen)
            log = self.log_every > 0 and (self.updates + 1) % self.log_every == 0
            if log:
                for k, gen in enumerate(self._entropy_gens):
                    self._entropy_noise[k].normal_(generator=gen)
            self.learner.update(batch, self._noise, self._entropy_noise if log else None)
            self.updates += 1
            if log:
                self._record_diagnostics()
            if self.sweep_every and self.updates % self.sweep_every == 0:
                self.learner.sweep_tiny_moments()
            if self.updates % self.check_every == 0:
                self._check_parameters()

    def _act(self) -> None:
        self._obs_t.copy_(torch.from_numpy(self.envs.obs))
        for k, gen in enumerate(self._gens):
            self._act_noise[k].normal_(generator=gen)
        self._actions[:] = self.learner.act(self._obs_t, self._act_noise).cpu().numpy()

    @property
    def env_steps(self) -> int:
        """Environment steps per seed so far (transitions: batched steps x envs per seed)."""
        return self.envs.env_steps

    def _step_envs(self) -> None:
        # A seed whose parameters just went non-finite is frozen at its next update; until
        # then its (non-finite) action must not reach a simulator.
        np.nan_to_num(self._actions, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
        envs = self.envs
        envs.step(envs.to_env(self._actions))
        self.buffer.add(envs.obs, self._actions, self.hp.reward_scale * envs.rewards,
                        envs.next_obs, envs.discounts)
        envs.advance()

    def _record_diagnostics(self) -> None:
        ent, norm = self.learner.last_entropy, self.learner.last_grad_norm
        assert ent is not None and norm is not None
        self._log["updates"].append(self.updates)
        for k, (e, g) in enumerate(zip(ent.tolist(), norm.tolist(), strict=True)):
            self._log["entropy"][k].append(e)
            self._log["actor_grad_norm"][k].append(g)

    @property
    def diagnostics(self) -> dict[str, list]:
        """``updates`` (1-based update index of each log point) and, per seed, ``entropy``
        and ``actor_grad_norm`` at those points (copies)."""
        return {"updates": list(self._log["updates"]),
                "entropy": [list(x) for x in self._log["entropy"]],
                "actor_grad_norm": [list(x) for x in self._log["actor_grad_norm"]]}

    def _check_parameters(self) -> None:
        bad = ~self.learner.finite_seeds() & ~self.learner.frozen
        if bool(bad.any()):
            self.learner.freeze(bad, f"non-finite parameters (found at update {self.updates})")

    # ------------------------------------------------------------------ results
    @property
    def status(self) -> tuple[Status, ...]:
        return tuple(Status.NONFINITE if f else Status.OK for f in self.learner.frozen.tolist())

    def policy(self) -> StackedPolicy:
        """Copies of the current deterministic policies of all seeds."""
        return StackedPolicy(self.learner.params.actor, self.act_dim, self.low, self.high)

    def result(self) -> LockstepResult:
        """The result of every slot (seeds ``slot_seeds``; one graph: its seeds)."""
        return self._result(slice(0, len(self.slot_seeds)))

    def result_of(self, k: int) -> LockstepResult:
        """The result of graph ``k`` alone: its N slots, as if it had been trained alone."""
        S = len(self.seeds)
        return self._result(slice(k * S, (k + 1) * S))

    def _result(self, rows: slice) -> LockstepResult:
        diag = self.diagnostics
        return LockstepResult(
            seeds=self.slot_seeds[rows], status=self.status[rows],
            messages=tuple(self.learner.messages[rows]),
            episode_returns=tuple(tuple(r) for r in self.envs.episode_returns[rows]),
            episode_ends=tuple(tuple(e) for e in self.envs.episode_ends[rows]),
            policy=StackedPolicy([t[rows] for t in self.learner.params.actor], self.act_dim,
                                 self.low, self.high),
            env_steps=self.env_steps, updates=self.updates, wall_time_s=self.wall_time_s,
            diagnostics={"updates": diag["updates"], "entropy": diag["entropy"][rows],
                         "actor_grad_norm": diag["actor_grad_norm"][rows]})

    def close(self) -> None:
        self.envs.close()


def train_lockstep(graph: LossGraph | str, make_env: Callable[[int], gym.Env],
                   seeds: Sequence[int], hyperparams: SACHyperparams | None = None,
                   total_steps: int = 100_000, device: torch.device | str = "cpu",
                   **kwargs: object) -> LockstepResult:
    """Train ``len(seeds)`` agents of one loss graph in lockstep for ``total_steps`` env
    steps each (the budget); see :class:`LockstepTrainer` for the other arguments.

    The replay buffer holds ``min(buffer_size, total_steps)`` transitions per seed (the same
    as SB3's for this budget, with less memory).
    """
    hp = hyperparams or SACHyperparams()
    kwargs.setdefault("buffer_capacity", min(hp.buffer_size, total_steps))
    trainer = LockstepTrainer(graph, make_env, seeds, hp, device=device, **kwargs)  # type: ignore[arg-type]
    try:
        return trainer.train(total_steps)
    finally:
        trainer.close()
