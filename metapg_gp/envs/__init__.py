"""Worlds and their perturbations (paper App. C): env specs with their generalization grids
and protocols, the registry, Gym Pendulum, RWRL Cartpole and Walker (dm_control), the Brax
suite's Ant and Humanoid (on MuJoCo Ant-v5 / Humanoid-v5, :mod:`~metapg_gp.envs.locomotion`),
and lockstep grid evaluation. Importing this package builds no env."""

from metapg_gp.envs.grid import episode_seed, evaluate_policy_grid
from metapg_gp.envs.registry import ENV_SPECS, VectorPendulum, get_env, register_env
from metapg_gp.envs.spec import EnvSpec, Protocol

__all__ = ["ENV_SPECS", "EnvSpec", "Protocol", "VectorPendulum", "episode_seed",
           "evaluate_policy_grid", "get_env", "register_env"]
