"""Evaluation budgets: how long each candidate trains and how it is scored (App. A, C).

``paper`` follows the paper's tables (training episodes per env, 256x256 networks, 10,000
samples before learning) with 20 evaluation episodes per config (Sec. 4; 32 for the Brax envs
Ant and Humanoid). ``quick`` shrinks the budget, never the semantics: fewer training episodes,
64x64 networks, learning from 1,000 samples, fewer evaluation episodes, so a Pendulum
evaluation takes seconds on 2 cores. Every result records the budget it used.

For Ant and Humanoid (the Brax suite, :mod:`metapg_gp.envs.locomotion`) ``quick`` keeps the
Brax training table (128 parallel envs per seed, 64 updates per batched step, batch 128,
gamma 0.95, reward scale 10; 64x64 networks as every quick budget), trains 20 "episodes"
(20,000 transitions per seed, ~9,500 updates), evaluates 2 episodes per config and thins the
generalization grid (``grid_stride``, :meth:`Budget.grid`): every 4th value of each parameter
plus its last and training values (mass 0.8, 1.0, 1.2; friction 0.3, 0.5, 0.7, 0.9, 1.0;
torque 0.5, 0.7, 0.9, 1.0), swept one at a time and combined over the product of the thinned
values: 72 grid configs instead of 1,520, the same ranges and the same f_gen formula. One
quick Ant evaluation costs ~5 CPU-minutes with 4 seeds on this 2-core machine
(docs/results/ant-quick).

``medium`` sits between the two, the middle rung of the ``pendulum-quick`` and ``cartpole``
fidelity ladders (:mod:`metapg_gp.search.ladder`; on Pendulum the proxy benchmark found it
ranks no better than quick, ``docs/results/proxy/README.md``): the quick networks and
hurdle, more training episodes (Pendulum 100, Cartpole and Walker 30, Ant and Humanoid 50)
and 10 evaluation episodes.

Every budget has a CPU limit per seed and training step: a candidate whose training costs far
more than SAC's (denormal arithmetic, say) stops with status ``timed_out``. It counts CPU
seconds of the evaluating process, not wall time, so a loaded machine does not turn slow but
sound candidates into failures.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from metapg_gp.envs.registry import get_env
from metapg_gp.envs.spec import EnvSpec
from metapg_gp.errors import ConfigError
from metapg_gp.registry import Registry
from metapg_gp.train.hyperparams import SACHyperparams

# A guard against pathological candidates, ~3x the CPU per seed-step of a lockstep SAC
# training on one thread on the slowest host measured: on 2026-12-17's host SAC on Walker at
# the paper budget (3 seeds, 256x256, batch 128) took 9.6 ms per seed-step and the paper's
# `walker_perf` ran past the former 10 ms guard at 95 % of its training (calibrated on a host
# 3x faster: 1.8 ms with 10 seeds there; 64x64: ~0.5 ms). An absolute limit depends on the
# host; a limit relative to the warm start's measured cost would not (not built yet).
DEFAULT_CPU_S_PER_SEED_STEP = 0.03


def check_hyperparams(overrides: dict[str, Any], where: str) -> None:
    """Refuse override keys that :class:`SACHyperparams` does not have, naming the valid ones.

    Raises:
        ConfigError: one line, e.g. ``budget 'x': unknown hyperparameter 'hidden_sizes'``.
    """
    valid = [f.name for f in fields(SACHyperparams)]
    bad = sorted(k for k in overrides if k not in valid)
    if bad:
        raise ConfigError(f"{where}: unknown hyperparameter {', '.join(map(repr, bad))}; "
                          f"expected one of: {', '.join(valid)}")


@dataclass(frozen=True, kw_only=True)
class Hurdle:
    """A cheap first test a candidate must pass (App. A "Hurdle evaluations").

    Args:
        env: Hurdle env name (a simple env; Pendulum by default).
        seeds: Hurdle seeds (disjoint from meta-train/validate/test seeds).
        train_episodes: Training episodes on the hurdle env.
        eval_episodes: Deterministic evaluation episodes.
        threshold: Minimum mean normalized return on the hurdle env's training config.
        hyperparams: Overrides of the hurdle env's hyperparameters.
        protocol: Episode-length protocol of the hurdle env (the one its threshold was
            calibrated with; None: the env's paper protocol).
    """

    env: str = "pendulum"
    seeds: tuple[int, ...] = (90_001,)
    train_episodes: int = 20
    eval_episodes: int = 3
    threshold: float = 0.5
    hyperparams: dict[str, Any] = field(default_factory=dict)
    protocol: str | None = "train200-eval200"


@dataclass(frozen=True, kw_only=True)
class Budget:
    """How much training and evaluation one candidate gets.

    Args:
        name: Budget name, recorded with every result.
        train_episodes: Per env name; missing envs use the spec's paper value.
        eval_episodes: Deterministic episodes per config (N_eval, Eq. 1-2).
        hyperparams: Overrides of the spec's hyperparameters (e.g. smaller networks).
        hurdle: The hurdle, or None.
        cpu_s_per_seed_step: CPU-second limit per seed and training step (status
            ``timed_out`` past it); None: no limit.
        env_eval_episodes: Per env name, evaluation episodes instead of ``eval_episodes``
            (the paper's N_eval = 32 for Ant and Humanoid, Sec. 4).
        grid_stride: Per env name, thin the generalization grid (:meth:`grid`); missing
            envs (and 1) keep the full grid.
        protocols: Per env name, the episode-length protocol used when the caller names
            none (:meth:`spec`); missing envs use the env's paper protocol. ``quick`` keeps
            Pendulum-v1's 200-step episodes, ten times cheaper than the paper protocol's
            2,000 (``metapg bench proxy`` measures how well it ranks losses).
        envs: The envs this budget is made for (:meth:`spec` refuses others); empty: any.
        description: One line for users (``metapg presets``).
    """

    name: str
    train_episodes: dict[str, int] = field(default_factory=dict)
    eval_episodes: int = 20
    hyperparams: dict[str, Any] = field(default_factory=dict)
    hurdle: Hurdle | None = None
    cpu_s_per_seed_step: float | None = DEFAULT_CPU_S_PER_SEED_STEP
    env_eval_episodes: dict[str, int] = field(default_factory=dict)
    grid_stride: dict[str, int] = field(default_factory=dict)
    protocols: dict[str, str] = field(default_factory=dict)
    envs: tuple[str, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        if self.eval_episodes < 1 or any(v < 1 for v in self.env_eval_episodes.values()):
            raise ConfigError(f"budget {self.name!r}: eval_episodes must be at least 1, "
                              f"got {self.eval_episodes} {self.env_eval_episodes or ''}")
        bad = {k: v for k, v in self.train_episodes.items() if v < 1}
        if bad:
            raise ConfigError(f"budget {self.name!r}: training episodes must be at least 1, "
                              f"got {bad}")
        bad = {k: v for k, v in self.grid_stride.items() if v < 1}
        if bad:
            raise ConfigError(f"budget {self.name!r}: grid strides must be at least 1, "
                              f"got {bad}")
        check_hyperparams(self.hyperparams, f"budget {self.name!r}")
        if self.hurdle is not None:
            check_hyperparams(self.hurdle.hyperparams, f"budget {self.name!r}'s hurdle")

    def spec(self, env: str, *, task: str | None = None,
             protocol: str | None = None) -> EnvSpec:
        """The spec of ``env`` as this budget evaluates it: ``protocol`` when named (``"paper"``
        is the env's paper protocol), else this budget's default for ``env``, else the paper's.

        Raises:
            ConfigError: unknown env, task or protocol, or an env the budget is not made
                for (one line).
        """
        if self.envs and env not in self.envs:
            raise ConfigError(f"budget {self.name!r} is made for {', '.join(self.envs)}, "
                              f"not {env!r}")
        return get_env(env, task=task, protocol=protocol or self.protocols.get(env))

    def episodes(self, spec: EnvSpec) -> int:
        return self.train_episodes.get(spec.name, spec.train_episodes)

    def eval_episodes_for(self, spec: EnvSpec) -> int:
        """Deterministic evaluation episodes per config on ``spec`` (N_eval)."""
        return self.env_eval_episodes.get(spec.name, self.eval_episodes)

    def grid(self, spec: EnvSpec) -> list[tuple[str, float | tuple[float, ...], dict[str, float]]]:
        """The generalization set this budget evaluates: :meth:`EnvSpec.grid_configs`, thinned
        with ``grid_stride[spec.name] = k > 1`` to the values at indices 0, k, 2k, ... of each
        parameter's grid plus its last value and its training value; a combined grid keeps
        the points whose every value is kept (the product of the thinned grids). Order and
        entries are those of ``spec.grid_configs()``."""
        full = spec.grid_configs()
        k = self.grid_stride.get(spec.name, 1)
        if k == 1:
            return full
        kept = {p: {*values[::k], values[-1], spec.train_config[p]}
                for p, values in spec.grids.items()}
        out = []
        for param, value, config in full:
            params = spec.combined.get(param, (param,))
            if all(config[p] in kept[p] for p in params):
                out.append((param, value, config))
        return out

    def hp(self, spec: EnvSpec) -> SACHyperparams:
        return spec.hyperparams.with_(**self.hyperparams)

    def cpu_limit_s(self, spec: EnvSpec, n_seeds: int) -> float | None:
        """CPU seconds the training of ``n_seeds`` seeds may take (None: no limit)."""
        if self.cpu_s_per_seed_step is None:
            return None
        return self.cpu_s_per_seed_step * n_seeds * self.episodes(spec) * spec.episode_length

    def describe(self, spec: EnvSpec) -> str:
        hp = self.hp(spec)
        envs = hp.envs_per_seed
        parallel = (f" over {envs} parallel envs per seed, {hp.gradient_steps} updates per "
                    f"batched step" if envs > 1 else "")
        n_grid, n_full = len(self.grid(spec)), len(spec.grid_configs())
        grid = "" if n_grid == n_full else \
            f", grid thinned to {n_grid} of {n_full} configs (stride {self.grid_stride[spec.name]})"
        return (f"budget {self.name}: {self.episodes(spec)} training episodes of "
                f"{spec.episode_length} steps{parallel}, learning from {hp.learning_starts} "
                f"samples, MLP {'x'.join(map(str, hp.hidden))}, batch {hp.batch_size}, "
                f"{self.eval_episodes_for(spec)} evaluation episodes of {spec.eval_length} "
                f"steps per config{grid} (protocol {spec.protocol})")


_QUICK_HP = {"hidden": (64, 64), "learning_starts": 1000}

# Calibration (SAC graph, 1 torch thread, this 2-core machine): the quick Pendulum budget
# trains 2 seeds in ~23 s to f_perf ~0.86 (the paper's warm start: 0.879). The quick hurdle
# trains 60 episodes: `metapg bench hurdle` (docs/results/hurdle) puts SAC's hurdle score at
# 0.62-0.92 on eight hurdle seeds at 60 episodes, but 0.46-0.96 at 40 (two seeds below 0.5)
# and 0.45-0.92 at 50; the earlier 40 episodes passed SAC at ~0.78 on the hurdle seed with the
# numerics before 2026-12-25, and at 0.46 after (one seed's learning on Pendulum turns on
# within a few episodes, at a time the last bits of training move). A zero or uniformly random
# policy scores 0.40 on Pendulum's 200-step episodes, so the threshold 0.5 asks for learning.
# The paper hurdle trains the paper Pendulum budget (100 episodes) on one seed.
# Ant / Humanoid: the paper trains 1,000 episodes (App. C) and evaluates N_eval = 32 (Sec. 4).
# Quick (see the module docstring): ~5 CPU-min per Ant evaluation with 4 seeds here.
_BRAX = ("ant", "humanoid")
BUDGETS: Registry[Budget] = Registry("budget", {
    "paper": Budget(name="paper", train_episodes={"ant": 1000, "humanoid": 1000},
                    eval_episodes=20, env_eval_episodes=dict.fromkeys(_BRAX, 32),
                    hurdle=Hurdle(train_episodes=100, eval_episodes=5, threshold=0.6)),
    "quick": Budget(name="quick", train_episodes={"pendulum": 60, "cartpole": 10, "walker": 10,
                                                  "ant": 20, "humanoid": 20},
                    eval_episodes=4, hyperparams=_QUICK_HP,
                    env_eval_episodes=dict.fromkeys(_BRAX, 2), grid_stride=dict.fromkeys(_BRAX, 4),
                    protocols={"pendulum": "train200-eval200"},
                    hurdle=Hurdle(train_episodes=60, eval_episodes=3, threshold=0.5,
                                  hyperparams=_QUICK_HP)),
    # Middle rung of the pendulum-quick and cartpole ladders (metapg_gp.search.ladder): the
    # quick networks trained longer and evaluated on more episodes. Measured on Pendulum
    # (metapg bench proxy): it orders the losses that learn no better than quick.
    "medium": Budget(name="medium", train_episodes={"pendulum": 100, "cartpole": 30,
                                                    "walker": 30, "ant": 50, "humanoid": 50},
                     eval_episodes=10, hyperparams=_QUICK_HP,
                     env_eval_episodes=dict.fromkeys(_BRAX, 4),
                     grid_stride=dict.fromkeys(_BRAX, 4),
                     protocols={"pendulum": "train200-eval200"},
                     hurdle=Hurdle(train_episodes=60, eval_episodes=3, threshold=0.5,
                                   hyperparams=_QUICK_HP)),
    # The cheap Walker rungs that the Walker fidelity study measures beside `medium` (quick
    # networks, 30 episodes): quick networks trained twice as long, and the paper's own
    # networks and hyperparameters (learning from 10,000 samples) trained 50 of its 225
    # episodes, the length of the Walker diagnosis (docs/results/walker-diagnosis).
    "walker-small-60": Budget(name="walker-small-60", train_episodes={"walker": 60},
                              eval_episodes=10, hyperparams=_QUICK_HP, envs=("walker",),
                              description="Walker: quick networks (64x64), 60 episodes"),
    "walker-paper-50": Budget(name="walker-paper-50", train_episodes={"walker": 50},
                              eval_episodes=10, envs=("walker",),
                              description="Walker: the paper's networks, 50 of 225 episodes"),
})


def register_budget(budget: Budget, *, overwrite: bool = False) -> Budget:
    """Add a named budget (``--budget NAME``); see :mod:`metapg_gp.plugins` for making it
    known to worker processes.

    Raises:
        ConfigError: the name is taken (and ``overwrite`` is False).
    """
    return BUDGETS.register(budget.name, budget, overwrite=overwrite)


def get_budget(name: str | Budget) -> Budget:
    """A budget by name (a :class:`Budget` is returned as it is).

    Raises:
        ConfigError: one line for unknown names.
    """
    return name if isinstance(name, Budget) else BUDGETS.lookup(name)
