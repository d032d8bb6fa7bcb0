"""The environments of the lockstep trainer: N seeds, E envs per seed, stepped together.

Each seed has its own environment, ``make_env(seed)``: a plain ``gymnasium.Env`` (E = 1) or a
:class:`gymnasium.vector.VectorEnv` of E envs with autoreset ``same_step`` (an ended sub-env
is reset within the step and ``info["final_obs"]`` holds its last observation); or E copies
of the single env in a ``SyncVectorEnv`` when E is asked for (:func:`vectorize`). A step acts
for all N x E envs, records the transitions in ``[N, E, ...]`` arrays and each finished
episode's return; step counts are transitions per seed (E per step).

Seeds: sub-env j of seed s first resets with :func:`sub_env_seeds` ``(s, E)[j]``, drawn from a
child of ``SeedSequence(s)`` that none of the trainer's streams (:func:`seed_streams`) uses;
later episodes continue each sub-env's own generator. With E = 1 the env resets with ``s``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv


def seed_streams(seed: int) -> tuple[int, int, int]:
    """Independent seeds for init, training (torch) and warm-up actions (numpy): children 0-2
    of ``SeedSequence(seed)``."""
    a, b, c = (int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(3))
    return a, b, c


def sub_env_seeds(seed: int, n: int) -> list[int]:
    """First-reset seeds of the ``n`` parallel envs of ``seed`` (when ``n > 1``): child 3 of
    ``SeedSequence(seed)`` (children 0-2 are :func:`seed_streams`), one 32-bit seed each."""
    return [int(x) for x in
            np.random.SeedSequence(seed, spawn_key=(3,)).generate_state(n)]


def vectorize(make_env: Callable[[int], Any], seed: int, n: int | None) -> Any:
    """``make_env(seed)``, or a ``same_step`` SyncVectorEnv of ``n`` copies of it.

    Raises:
        ValueError: a vector env of another size than ``n``, or not ``same_step``.
    """
    env = make_env(seed)
    if isinstance(env, VectorEnv):
        if n is not None and n != env.num_envs:
            raise ValueError(f"make_env({seed}) returned {env.num_envs} envs, "
                             f"envs_per_seed is {n}")
        if env.metadata.get("autoreset_mode") is not AutoresetMode.SAME_STEP:
            raise ValueError("LockstepTrainer needs vector envs with autoreset_mode "
                             f"same_step, got {env.metadata.get('autoreset_mode')}")
        return env
    if n is None or n == 1:
        return env
    # partials rather than lambdas: the vector env keeps them, and a checkpoint pickles it
    fns = [partial(_given, env)] + [partial(make_env, seed)] * (n - 1)
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)


def _given(env: Any) -> Any:
    return env


class SeedEnvs:
    """The envs of N seeds and their current transitions (see the module docstring).

    A step is :meth:`step` (fills :attr:`next_obs`, :attr:`rewards`, :attr:`discounts` for the
    observations :attr:`obs`), then storing the transitions, then :meth:`advance`.

    Args:
        make_env: ``make_env(seed)`` -> an env with Box spaces, or a ``same_step`` vector env.
        seeds: One per seed; also each env's first reset.
        envs_per_seed: E (None: as ``make_env`` returns).
        gamma: Discount; a transition's discount is ``gamma * (1 - terminated)``.

    Attributes:
        obs: Current observations ``[N, E, S]`` (E = 1 for plain envs).
        env_steps: Transitions per seed so far.
        episode_returns: Per seed, the return of every finished episode (unscaled rewards).
        episode_ends: Per seed, the step (1-based, in transitions) each episode ended at.
    """

    def __init__(self, make_env: Callable[[int], gym.Env | VectorEnv], seeds: Sequence[int],
                 envs_per_seed: int | None, gamma: float) -> None:
        self.envs = [vectorize(make_env, s, envs_per_seed) for s in seeds]
        self.vector = isinstance(self.envs[0], VectorEnv)
        self.envs_per_seed = E = self.envs[0].num_envs if self.vector else 1
        if self.vector:
            space = self.envs[0].single_action_space
            obs_space = self.envs[0].single_observation_space
        else:
            space, obs_space = self.envs[0].action_space, self.envs[0].observation_space
        if not isinstance(space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box):
            raise ValueError("LockstepTrainer needs Box observation and action spaces")
        self.obs_dim = int(np.prod(obs_space.shape))
        self.act_dim = int(np.prod(space.shape))
        self.low = space.low.reshape(-1).astype(np.float32)
        self.high = space.high.reshape(-1).astype(np.float32)
        self.gamma = gamma
        N = len(self.envs)
        self.obs = np.stack([self.reset(i, seed=s) for i, s in enumerate(seeds)])
        self._ep_return = np.zeros((N, E))
        self.episode_returns: list[list[float]] = [[] for _ in range(N)]
        self.episode_ends: list[list[int]] = [[] for _ in range(N)]
        self.next_obs = np.zeros_like(self.obs)
        self._first_obs = np.zeros_like(self.obs) if self.vector else self.obs
        self.rewards = np.zeros((N, E), dtype=np.float32)
        self.discounts = np.zeros((N, E), dtype=np.float32)
        self._ended: list[int] = []
        self.env_steps = 0

    def reset(self, i: int, seed: int | None = None) -> np.ndarray:
        """Seed ``i``'s first observations ``[E, S]`` (single env: ``[1, S]``)."""
        if self.vector:
            seeds = None if seed is None else sub_env_seeds(seed, self.envs_per_seed)
            obs, _ = self.envs[i].reset(seed=seeds)
            return np.asarray(obs, dtype=np.float32).reshape(self.envs_per_seed, -1)
        obs, _ = self.envs[i].reset(seed=seed)
        return np.asarray(obs, dtype=np.float32).reshape(1, -1)

    def to_env(self, actions: np.ndarray) -> np.ndarray:
        """Rescale [-1, 1] actions to the env bounds (SB3's ``unscale_action``)."""
        return self.low + 0.5 * (actions + 1.0) * (self.high - self.low)

    def step(self, env_actions: np.ndarray) -> None:
        """Step every env with ``env_actions`` ``[N, E, A]`` (in the env bounds): fills
        :attr:`next_obs` (an episode's true last observation where it ended, SB3's
        ``terminal_observation``), :attr:`rewards` and :attr:`discounts`."""
        if self.vector:
            self._step_vector(env_actions)
            return
        next_obs, rewards, discounts = self.next_obs, self.rewards, self.discounts
        self.env_steps += 1
        self._ended = []
        for i, env in enumerate(self.envs):
            o2, r, terminated, truncated, _ = env.step(env_actions[i, 0])
            next_obs[i, 0] = np.asarray(o2, dtype=np.float32).reshape(-1)
            rewards[i, 0] = r
            discounts[i, 0] = self.gamma * (1.0 - float(terminated))
            self._ep_return[i, 0] += float(r)
            if terminated or truncated:
                self._end_episode(i, 0)
                self._ended.append(i)

    def _step_vector(self, env_actions: np.ndarray) -> None:
        next_obs, rewards, discounts = self.next_obs, self.rewards, self.discounts
        first_obs = self._first_obs
        self.env_steps += self.envs_per_seed
        for i, env in enumerate(self.envs):
            o2, r, terminated, truncated, info = env.step(env_actions[i])
            o2 = np.asarray(o2, dtype=np.float32).reshape(self.envs_per_seed, -1)
            next_obs[i] = first_obs[i] = o2
            rewards[i] = r
            discounts[i] = self.gamma * (1.0 - np.asarray(terminated, dtype=np.float32))
            self._ep_return[i] += np.asarray(r, dtype=np.float64)
            for j in np.flatnonzero(np.logical_or(terminated, truncated)):
                # s_next is the true last observation; o2[j] is the next episode's first
                next_obs[i, j] = np.asarray(info["final_obs"][j], dtype=np.float32).reshape(-1)
                self._end_episode(i, int(j))

    def _end_episode(self, i: int, j: int) -> None:
        self.episode_returns[i].append(float(self._ep_return[i, j]))
        self.episode_ends[i].append(self.env_steps)
        self._ep_return[i, j] = 0.0

    def advance(self) -> None:
        """Move on to the next observations (resetting the plain envs whose episode ended)."""
        if self.vector:
            self.obs[:] = self._first_obs
            return
        self.obs[:] = self.next_obs
        for i in self._ended:
            self.obs[i] = self.reset(i)

    def close(self) -> None:
        for env in self.envs:
            env.close()


__all__ = ["SeedEnvs", "seed_streams", "sub_env_seeds", "vectorize"]
