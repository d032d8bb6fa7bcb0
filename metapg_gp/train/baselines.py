"""SB3-trained agents behind the same scoring as evolved losses (docs/design.md "Baselines").

- ``evolved-sac``: :class:`~metapg_gp.train.sb3.EvolvedSAC` with a loss graph (the ``sb3``
  engine of ``evaluate``);
- ``sb3-sac``: ``stable_baselines3.SAC`` with its defaults (learned entropy coefficient,
  ``ent_coef="auto"``): the stand-in for the paper's hyperparameter-tuned ACME SAC;
- ``sb3-ppo``: ``stable_baselines3.PPO`` (the paper's Cartpole appendix compares tuned PPO).

Each trains one seed after the other for the same environment steps as the lockstep trainer
with the env's hyperparameters (discount, batch size, learning rate, reward scale; SAC also
the Polyak tau, buffer, learning start, gradient steps; networks 256x256). The reward scale is
applied by a reward wrapper for SB3's own algorithms. PPO keeps SB3's rollout length (2,048
steps), epochs (10), GAE lambda and clip range; of the paper's tuning grid, PPO takes gamma,
batch size, learning rate and reward scale (tau has no meaning for it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch

from metapg_gp.status import Status
from metapg_gp.train import runtime
from metapg_gp.train.hyperparams import SACHyperparams

BASELINES = ("sb3-sac", "sb3-ppo")
PPO_HYPERPARAMS = ("gamma", "batch_size", "learning_rate", "reward_scale")


class RewardScale(gym.RewardWrapper):
    """Multiplies rewards by ``scale`` (the paper's reward scale, for SB3's own algorithms)."""

    def __init__(self, env: gym.Env, scale: float) -> None:
        super().__init__(env)
        self.scale = float(scale)

    def reward(self, reward: SupportsFloat) -> float:
        return self.scale * float(reward)


@dataclass(frozen=True)
class SB3Run:
    """SB3 models of several seeds, shaped like a lockstep result.

    Attributes:
        kind: ``evolved-sac``, ``sb3-sac`` or ``sb3-ppo``.
        models: One trained model per seed.
        low: Lower action bounds of the env.
        high: Upper action bounds of the env.
    """

    kind: str
    models: list[Any]
    status: tuple[Status, ...]
    messages: tuple[str, ...]
    episode_returns: tuple[tuple[float, ...], ...]
    wall_time_s: float
    env_steps: int
    updates: int
    low: np.ndarray
    high: np.ndarray
    diagnostics: dict[str, list[Any]] = field(default_factory=dict)

    def policy(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions in [-1, 1] of every seed: ``[N, M, S] -> [N, M, A]``."""
        out = []
        with torch.no_grad():
            for model, o in zip(self.models, obs, strict=True):
                x = torch.as_tensor(o, dtype=torch.float32)
                if self.kind == "sb3-ppo":  # unsquashed Gaussian in env units: clip, rescale
                    a = model.policy.get_distribution(x).get_actions(deterministic=True).numpy()
                    a = np.clip(a, self.low, self.high)
                    out.append(2.0 * (a - self.low) / (self.high - self.low) - 1.0)
                else:  # SAC's actor: tanh(mean) in [-1, 1]
                    out.append(model.actor(x, deterministic=True).numpy())
        return np.stack(out)


def _model(kind: str, env: gym.Env, seed: int, hp: SACHyperparams, graph: Any) -> Any:
    net = list(hp.hidden)
    common: dict[str, Any] = {"learning_rate": hp.learning_rate, "gamma": hp.gamma, "seed": seed,
                              "device": "cpu", "verbose": 0}
    if kind == "evolved-sac":
        from metapg_gp.train.sb3 import EvolvedSAC

        return EvolvedSAC("MlpPolicy", env, loss=graph, reward_scale=hp.reward_scale,
                          buffer_size=hp.buffer_size, learning_starts=hp.learning_starts,
                          batch_size=hp.batch_size, tau=hp.tau, train_freq=1,
                          gradient_steps=hp.gradient_steps, threads=None,
                          policy_kwargs={"net_arch": net, "n_critics": hp.n_critics}, **common)
    if kind == "sb3-sac":
        from stable_baselines3 import SAC

        return SAC("MlpPolicy", RewardScale(env, hp.reward_scale), buffer_size=hp.buffer_size,
                   learning_starts=hp.learning_starts, batch_size=hp.batch_size, tau=hp.tau,
                   train_freq=1, gradient_steps=hp.gradient_steps, ent_coef="auto",
                   policy_kwargs={"net_arch": net, "n_critics": hp.n_critics}, **common)
    if kind == "sb3-ppo":
        from stable_baselines3 import PPO

        return PPO("MlpPolicy", RewardScale(env, hp.reward_scale), batch_size=hp.batch_size,
                   policy_kwargs={"net_arch": {"pi": net, "vf": net}}, **common)
    from metapg_gp.errors import ConfigError

    raise ConfigError(f"unknown SB3 algorithm {kind!r}; expected evolved-sac or one of: "
                      f"{', '.join(BASELINES)}")


def train_sb3(kind: str, spec: Any, seeds: Sequence[int], episodes: int, hp: SACHyperparams,
              *, graph: Any = None, threads: int | None = runtime.DEFAULT_THREADS) -> SB3Run:
    """Train ``kind`` on ``spec``'s training config for ``episodes`` episodes per seed.

    Args:
        kind: ``evolved-sac`` (needs ``graph``), ``sb3-sac`` or ``sb3-ppo``.
        spec: The env spec (:class:`~metapg_gp.envs.spec.EnvSpec`, protocol selected).
        seeds: One seed per model; each model's env is seeded with it.
        episodes: Training episodes (times the protocol's episode length = env steps).
        hp: Hyperparameters.
        graph: The loss graph of ``evolved-sac``.
        threads: Torch intra-op threads while training (restored afterwards).
    """
    from stable_baselines3.common.monitor import Monitor

    from metapg_gp.train.sb3 import null_logger

    if hp.envs_per_seed != 1:
        from metapg_gp.errors import ConfigError

        raise ConfigError(f"{kind} steps one env per seed; envs_per_seed="
                          f"{hp.envs_per_seed} (the Brax setup) is for the lockstep trainer")
    start = time.monotonic()
    total = episodes * spec.episode_length
    models, returns = [], []
    with runtime.torch_threads(threads):
        for s in seeds:
            env = Monitor(spec.make(seed=s))
            model = _model(kind, env, s, hp, graph)
            null_logger(model)
            model.learn(total)
            models.append(model)
            returns.append(tuple(float(x) for x in env.get_episode_rewards()))
    space = models[0].action_space
    if kind == "evolved-sac":
        status = tuple(m.status for m in models)
        messages = tuple(m.status_message for m in models)
        logs = [m.diagnostics for m in models]
        diagnostics = {"updates": list(logs[0]["updates"]),
                       "entropy": [list(d["entropy"]) for d in logs],
                       "actor_grad_norm": [list(d["actor_grad_norm"]) for d in logs]}
    else:
        ok = [all(torch.isfinite(p).all() for p in m.policy.parameters()) for m in models]
        status = tuple(Status.OK if f else Status.NONFINITE for f in ok)
        messages = tuple("" if f else "non-finite parameters after training" for f in ok)
        diagnostics = {}
    updates = (max(0, total - hp.learning_starts) * hp.gradient_steps
               if kind != "sb3-ppo" else int(models[0]._n_updates))
    return SB3Run(kind, models, status, messages, tuple(returns), time.monotonic() - start,
                  total, updates, np.asarray(space.low, dtype=np.float64),
                  np.asarray(space.high, dtype=np.float64), diagnostics)
