"""The env registry: the paper's RWRL, Gym and Brax envs (App. C, table "Environment
parameters") and any env a user registers (:func:`register_env` / :func:`get_env`, as
gymnasium's ``register`` / ``make``, under the rule of :class:`metapg_gp.registry.Registry`).

The paper's Brax Ant and Humanoid are built on gymnasium's MuJoCo ``Ant-v5`` /
``Humanoid-v5`` (see :mod:`metapg_gp.envs.locomotion` for why and how they are perturbed).

Envs are built lazily by :meth:`EnvSpec.make`; registering builds nothing.
"""

from __future__ import annotations

from functools import partial

from metapg_gp.envs.dmc import CARTPOLE_TASKS, WALKER_TASKS, make_dmc
from metapg_gp.envs.locomotion import (
    BRAX_HYPERPARAMS,
    FRICTION_GRID,
    MASS_GRID,
    ROLLOUT_LENGTH,
    TORQUE_GRID,
    make_locomotion,
    make_locomotion_vector,
)
from metapg_gp.envs.pendulum import VectorPendulum, make_pendulum
from metapg_gp.envs.spec import EnvSpec, Protocol
from metapg_gp.registry import Registry
from metapg_gp.train.hyperparams import SACHyperparams

# fmt: off
WALKER_GRID = (0.1, 0.125, 0.15, 0.175, 0.2, 0.225, 0.25, 0.3,
               0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7)
# fmt: on
PENDULUM_GRID = (0.1, 0.2, 0.4, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 7.5, 10.0)
CARTPOLE_GRID = tuple(round(0.1 * i, 1) for i in range(1, 31))

# Pendulum-v1 ends at 200 steps; the paper's table gives 2,000 (docs/design.md "Protocols").
# Each choice is a protocol; which one reproduces the paper's warm-start row was measured
# (docs/results/pendulum-protocol/README.md).
PENDULUM_PROTOCOLS = (
    Protocol("train200-eval200", 200, 200,
             "Pendulum-v1's 200-step episodes for training and evaluation"),
    Protocol("train200-eval2000", 200, 2000,
             "200-step training episodes, 2,000-step evaluation episodes"),
    Protocol("train2000-eval2000", 2000, 2000,
             "the paper's 2,000-step rollouts for training (100 episodes = 200,000 steps) "
             "and evaluation"),
)
PENDULUM_PAPER_PROTOCOL = "train2000-eval2000"
_RWRL = (Protocol("paper", 1000, 1000, "the paper's 1,000-step rollouts"),)
_BRAX = (Protocol("paper", ROLLOUT_LENGTH, ROLLOUT_LENGTH, "the paper's 1,000-step rollouts"),)


def _locomotion(robot: str, max_return: float, label: str) -> EnvSpec:
    """App. C "Brax environments": mass, friction and torque coefficients 1.0 for training,
    swept one at a time and jointly (PP4), returns 0 to ``max_return``, 1,000 training
    episodes of 1,000 steps (over a seed's 128 parallel envs), the Brax training table."""
    return EnvSpec(
        name=robot, task="run", tasks=("run",),
        train_config={"mass": 1.0, "friction": 1.0, "torque": 1.0},
        grids={"mass": MASS_GRID, "friction": FRICTION_GRID, "torque": TORQUE_GRID},
        combined={"combined": ("mass", "friction", "torque")},
        return_range=(0.0, max_return), protocols=_BRAX, paper_protocol="paper",
        train_episodes=1000, hyperparams=BRAX_HYPERPARAMS,
        factory=partial(make_locomotion, robot),
        vector_factory=partial(make_locomotion_vector, robot), suite="brax",
        description=f"{label} (paper: Brax; here MuJoCo), mass 0.8-1.2, friction 0.3-1.0, "
                    "torque 0.5-1.0, one at a time and combined")

ENV_SPECS: Registry[EnvSpec] = Registry("env", {
    "ant": _locomotion("ant", 10_000.0, "Ant-v5"),
    "humanoid": _locomotion("humanoid", 14_000.0, "Humanoid-v5"),
    "cartpole": EnvSpec(
        name="cartpole", task="swingup", tasks=CARTPOLE_TASKS,
        train_config={"pole_length": 1.0}, grids={"pole_length": CARTPOLE_GRID},
        return_range=(0.0, 1000.0), protocols=_RWRL, paper_protocol="paper",
        train_episodes=150, hyperparams=SACHyperparams(batch_size=64),
        factory=partial(make_dmc, "cartpole"),
        description="RWRL Cartpole (dm_control), pole length 0.1-3.0",
    ),
    "pendulum": EnvSpec(
        name="pendulum", task="swingup", tasks=("swingup",),
        train_config={"mass": 1.0, "length": 1.0},
        grids={"mass": PENDULUM_GRID, "length": PENDULUM_GRID},
        return_range=(-2000.0, 0.0), protocols=PENDULUM_PROTOCOLS,
        paper_protocol=PENDULUM_PAPER_PROTOCOL, train_episodes=100,
        hyperparams=SACHyperparams(batch_size=64), factory=make_pendulum,
        vector_factory=VectorPendulum.from_configs,
        description="Gym Pendulum, mass and length 0.1-10 (one at a time)",
    ),
    "walker": EnvSpec(
        name="walker", task="walk", tasks=WALKER_TASKS,
        train_config={"thigh_length": 0.225}, grids={"thigh_length": WALKER_GRID},
        return_range=(0.0, 1000.0), protocols=_RWRL, paper_protocol="paper",
        train_episodes=225, hyperparams=SACHyperparams(batch_size=128),
        factory=partial(make_dmc, "walker"),
        description="RWRL Walker (dm_control), thigh length 0.1-0.7",
    ),
})


def register_env(spec: EnvSpec, *, overwrite: bool = False) -> EnvSpec:
    """Add an env family to the registry (as gymnasium's ``register``).

    For the process and Ray backends, register in a module named in ``METAPG_PLUGINS``
    (see :mod:`metapg_gp.plugins`), so worker processes know the name too.

    Args:
        spec: The env's spec; ``spec.name`` is its registry name.
        overwrite: Replace an env of the same name instead of refusing.

    Raises:
        ConfigError: the name is taken (and ``overwrite`` is False).
    """
    return ENV_SPECS.register(spec.name, spec, overwrite=overwrite)


def get_env(name: str, task: str | None = None, protocol: str | None = None) -> EnvSpec:
    """The registered spec of ``name``, with ``task`` and ``protocol`` selected if given.

    Args:
        name: A registered env name.
        task: One of the spec's ``tasks``; ``None`` keeps the default (swingup, walk).
        protocol: One of the spec's protocols; ``None`` or ``"paper"`` is the paper's.

    Raises:
        ConfigError: One line naming the bad name, task or protocol and the expected ones.
    """
    return ENV_SPECS.lookup(name).with_task(task).with_protocol(protocol)


__all__ = ["ENV_SPECS", "EnvSpec", "Protocol", "VectorPendulum", "get_env", "register_env"]
