"""Gym Pendulum with mass and length as parameters, and a numpy batch of them (paper App. C).

:class:`VectorPendulum` steps M pendulums, each with its own mass and length, as one numpy
computation that follows gymnasium's ``Pendulum-v1`` step for step: the same float64 state,
the same float32 arithmetic on float32 torques, the same clipping, observation, ``TimeLimit``
truncation and reset distribution (one ``np_random`` per sub-env, so sub-env seeded ``k``
starts where ``gym.make("Pendulum-v1").reset(seed=k)`` starts). States and observations are
bit-identical; rewards can differ by one float32 ulp of the torque cost (~1e-10), because
gymnasium squares a float32 scalar with libm's ``powf`` where numpy arrays multiply exactly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.pendulum import DEFAULT_X, DEFAULT_Y, PendulumEnv
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

ENV_ID = "metapg/Pendulum-v1"
MAX_EPISODE_STEPS = 200  # Pendulum-v1's TimeLimit; the paper's 2,000 is kept as a setting.


class ParamPendulumEnv(PendulumEnv):
    """``Pendulum-v1`` with the pendulum's mass and length as constructor arguments.

    Args:
        mass: Pendulum mass ``m`` (default 1.0, App. C).
        length: Pendulum length ``l`` (default 1.0, App. C).
        **kwargs: Passed to :class:`~gymnasium.envs.classic_control.pendulum.PendulumEnv`
            (``render_mode``, ``g``).
    """

    def __init__(self, mass: float = 1.0, length: float = 1.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.m = float(mass)
        self.l = float(length)


def register_pendulum() -> str:
    """Registers :class:`ParamPendulumEnv` as ``metapg/Pendulum-v1`` once; returns the id."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point=f"{__name__}:ParamPendulumEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
        )
    return ENV_ID


def make_pendulum(
    config: Mapping[str, float],
    *,
    task: str = "swingup",
    episode_length: int = MAX_EPISODE_STEPS,
    seed: int | None = None,
) -> gym.Env:
    """Builds one pendulum through ``gym.make`` (same wrappers as ``Pendulum-v1``).

    Args:
        config: ``{"mass": m, "length": l}``.
        task: Only ``"swingup"`` (Pendulum-v1's task).
        episode_length: ``TimeLimit`` of the episode.
        seed: Seeds ``np_random`` so that the first ``reset()`` equals ``reset(seed=seed)``.
    """
    del task  # one task; validated by the registry
    env = gym.make(
        register_pendulum(),
        mass=config["mass"],
        length=config["length"],
        max_episode_steps=episode_length,
    )
    if seed is not None:
        env.unwrapped.np_random, _ = seeding.np_random(seed)
        env.action_space.seed(seed)
    return env


class VectorPendulum(VectorEnv):
    """M independent ``Pendulum-v1`` copies, each with its own mass and length, in numpy.

    Follows the :class:`gymnasium.vector.VectorEnv` API with next-step autoreset (as
    ``SyncVectorEnv``): a sub-env that ended is reset by the following ``step`` call, which
    returns its first observation with reward 0.

    Args:
        mass: Masses, shape ``[M]``.
        length: Lengths, shape ``[M]``.
        g: Gravity (Pendulum-v1: 10.0).
        max_episode_steps: Truncation horizon (Pendulum-v1: 200).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        mass: Sequence[float] | np.ndarray,
        length: Sequence[float] | np.ndarray,
        *,
        g: float = 10.0,
        max_episode_steps: int = MAX_EPISODE_STEPS,
    ) -> None:
        m = [float(x) for x in np.ravel(mass)]
        ls = [float(x) for x in np.ravel(length)]
        if len(m) != len(ls) or not m:
            raise ValueError(
                f"mass and length need the same non-zero length, got {len(m)}, {len(ls)}"
            )
        ref = PendulumEnv(g=g)
        self.num_envs = len(m)
        self.max_speed, self.max_torque, self.dt, self.g = ref.max_speed, ref.max_torque, ref.dt, g
        self.max_episode_steps = max_episode_steps
        self.mass, self.length = np.array(m), np.array(ls)
        # Per-env coefficients computed with Python floats exactly as PendulumEnv.step does.
        self._gravity_coef = np.array([3 * g / (2 * l) for l in ls])
        self._torque_coef = np.array([3.0 / (mi * l**2) for mi, l in zip(m, ls, strict=True)])
        self.single_observation_space = ref.observation_space
        self.single_action_space = ref.action_space
        obs_high = np.tile(np.array([1.0, 1.0, self.max_speed], dtype=np.float32), (len(m), 1))
        self.observation_space = spaces.Box(-obs_high, obs_high, dtype=np.float32)
        self.action_space = spaces.Box(
            -self.max_torque, self.max_torque, (self.num_envs, 1), dtype=np.float32
        )
        self.state = np.zeros((self.num_envs, 2))
        self.elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    @classmethod
    def from_configs(
        cls,
        configs: Sequence[Mapping[str, float]],
        *,
        task: str = "swingup",
        episode_length: int = MAX_EPISODE_STEPS,
    ) -> VectorPendulum:
        """One sub-env per ``{"mass": m, "length": l}`` config (an ``EnvSpec.vector_factory``).

        Args:
            configs: Configs of the sub-envs.
            task: Only ``"swingup"``.
            episode_length: Truncation horizon.
        """
        del task
        return cls(
            [c["mass"] for c in configs],
            [c["length"] for c in configs],
            max_episode_steps=episode_length,
        )

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets every sub-env.

        Args:
            seed: ``None`` (continue each sub-env's generator), an int ``s`` (sub-env ``i`` gets
                ``s + i``, as ``SyncVectorEnv``) or one seed per sub-env.
            options: Unused (custom reset bounds are not supported).

        Returns:
            Observations ``[M, 3]`` float32 and an empty info dict.
        """
        if options:
            raise ValueError("VectorPendulum.reset takes no options")
        if seed is None:
            seeds: Sequence[int | None] = [None] * self.num_envs
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"expected {self.num_envs} seeds, got {len(seeds)}")
        self._reset_envs(np.arange(self.num_envs), seeds)
        return self._obs(), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Steps every sub-env with its torque (``PendulumEnv.step``, vectorized).

        Args:
            actions: Torques ``[M, 1]``; float32 torques give gymnasium's float32 arithmetic.

        Returns:
            ``(obs [M, 3] float32, rewards [M] float64, terminations [M], truncations [M], {})``.
        """
        u = np.asarray(actions)
        if not np.issubdtype(u.dtype, np.floating):
            u = u.astype(np.float64)
        u = np.clip(u.reshape(self.num_envs, -1), -self.max_torque, self.max_torque)[:, 0]
        th, thdot = self.state[:, 0], self.state[:, 1]
        # Mixed precision on purpose: PendulumEnv multiplies Python floats with the action's
        # dtype (float32 stays float32) and adds the result to its float64 state.
        costs = angle_normalize(th) ** 2 + 0.1 * thdot**2 + u.dtype.type(0.001) * (u**2)
        torque = self._torque_coef.astype(u.dtype) * u
        newthdot = thdot + (self._gravity_coef * np.sin(th) + torque) * self.dt
        newthdot = np.clip(newthdot, -self.max_speed, self.max_speed)
        newth = th + newthdot * self.dt
        self.state = np.stack([newth, newthdot], axis=1)
        self.elapsed += 1
        rewards = -costs
        truncations = self.elapsed >= self.max_episode_steps
        done = self._needs_reset.copy()
        if done.any():
            self._reset_envs(np.flatnonzero(done), [None] * int(done.sum()))
            rewards = np.where(done, 0.0, rewards)
            truncations = truncations & ~done
        self._needs_reset = truncations.copy()
        return self._obs(), rewards, np.zeros(self.num_envs, dtype=bool), truncations, {}

    def _reset_envs(self, idx: np.ndarray, seeds: Sequence[int | None]) -> None:
        high = np.array([DEFAULT_X, DEFAULT_Y])
        for i, s in zip(idx, seeds, strict=True):
            if s is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(None if s is None else int(s))
            rng = self._rngs[i]
            assert rng is not None
            self.state[i] = rng.uniform(low=-high, high=high)
        self.elapsed[idx] = 0
        self._needs_reset[idx] = False

    def _obs(self) -> np.ndarray:
        th, thdot = self.state[:, 0], self.state[:, 1]
        return np.stack([np.cos(th), np.sin(th), thdot], axis=1).astype(np.float32)


def angle_normalize(x: np.ndarray) -> np.ndarray:
    """Wraps angles to [-pi, pi) as gymnasium's Pendulum does."""
    return ((x + np.pi) % (2 * np.pi)) - np.pi
