"""The paper's tuning grids and the tuning seeds (App. E.3 "Hyperparameter tuning for transfer
and benchmark").

Search spaces (:data:`SPACES`, chosen by the env's ``suite``) are the paper's tables:
``tab:hp_tuning_rwrl`` for RWRL and Gym (324 configurations) and ``tab:hp_tuning_brax`` for
Brax. SB3's PPO takes the parameters of the table that apply to it: discount, batch size,
learning rate and reward scale (:data:`metapg_gp.train.baselines.PPO_HYPERPARAMS`; it has no
target critic, so no tau, and SB3's PPO has no gradient-updates-per-step setting), i.e. 108
RWRL/Gym configurations.

Samplers (:func:`make_sampler`): ``grid`` (Optuna's ``GridSampler`` over the full grid, in a
seeded shuffled order), ``tpe`` and ``random`` (seeded, with a trial budget).

A trial is scored on the tuning seeds 3000, 3001, ..., disjoint from the meta-train, the
meta-validation (1000, ...) and the meta-test (2000, ...) seeds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from metapg_gp.errors import ConfigError

TUNE_SEED_BASE = 3000
MAX_SEEDS = 1000  # 3000 .. 3999: disjoint from every other seed set
SAMPLERS = ("grid", "tpe", "random")

SearchSpace = Mapping[str, tuple[Any, ...]]

# tab:hp_tuning_rwrl (App. E.3): 3 * 3 * 3 * 3 * 4 = 324 configurations.
RWRL_GYM_SPACE: SearchSpace = {
    "gamma": (0.9, 0.99, 0.999),
    "batch_size": (32, 64, 128),
    "learning_rate": (1e-4, 3e-4, 1e-3),
    "tau": (0.005, 0.01, 0.05),
    "reward_scale": (0.1, 1.0, 5.0, 10.0),
}
# tab:hp_tuning_brax (App. E.3): "gradient updates per learning step" is gradient_steps.
BRAX_SPACE: SearchSpace = {
    "gamma": (0.95, 0.99, 0.999),
    "batch_size": (128, 256, 512),
    "learning_rate": (1e-4, 6e-4, 1e-3),
    "gradient_steps": (32, 64, 128),
    "reward_scale": (0.1, 1.0, 10.0, 100.0),
}
SPACES: dict[str, SearchSpace] = {"rwrl_gym": RWRL_GYM_SPACE, "brax": BRAX_SPACE}


def search_space(suite: str, algorithm: str = "graph") -> dict[str, tuple[Any, ...]]:
    """The paper's tuning grid for an env suite, restricted to what ``algorithm`` uses.

    Args:
        suite: ``rwrl_gym`` or ``brax`` (:attr:`metapg_gp.envs.spec.EnvSpec.suite`).
        algorithm: ``graph``, ``sb3-sac`` (the whole grid) or ``sb3-ppo`` (discount, batch
            size, learning rate, reward scale).

    Raises:
        ConfigError: one line for an unknown suite.
    """
    if suite not in SPACES:
        raise ConfigError(f"no tuning grid for env suite {suite!r}; expected one of: "
                          f"{', '.join(SPACES)}")
    space = dict(SPACES[suite])
    if algorithm == "sb3-ppo":
        from metapg_gp.train.baselines import PPO_HYPERPARAMS

        space = {k: v for k, v in space.items() if k in PPO_HYPERPARAMS}
    return space


def grid_size(space: SearchSpace) -> int:
    """Number of configurations of a grid."""
    return math.prod(len(v) for v in space.values())


def tuning_seeds(n: int) -> tuple[int, ...]:
    """The tuning seeds 3000 .. 3000 + n - 1.

    Raises:
        ConfigError: ``n`` outside 1 .. :data:`MAX_SEEDS`.
    """
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_SEEDS:
        raise ConfigError(f"--seeds must be in 1..{MAX_SEEDS}, got {n!r}")
    return tuple(range(TUNE_SEED_BASE, TUNE_SEED_BASE + n))


def make_sampler(kind: str, space: SearchSpace, seed: int) -> Any:
    """An Optuna sampler.

    Args:
        kind: ``grid``, ``tpe`` or ``random``.
        space: The grid (``grid`` only).
        seed: Its seed.

    Raises:
        ConfigError: one line for an unknown sampler.
    """
    import optuna

    if kind == "grid":
        return optuna.samplers.GridSampler({k: list(v) for k, v in space.items()}, seed=seed)
    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed)
    if kind == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    raise ConfigError(f"unknown sampler {kind!r}; expected one of: {', '.join(SAMPLERS)}")
