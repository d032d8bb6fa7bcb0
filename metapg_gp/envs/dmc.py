"""RWRL cartpole and walker: dm_control domains with a perturbed length, as gymnasium envs.

The perturbations are those of the Real-World RL suite (Dulac-Arnold et al., 2021), which the
paper uses (App. C): the XML of the dm_control domain is edited with lxml and rebuilt through
the domain's own ``Physics`` and task class. With the training value the edit rewrites the
default numbers, so the env equals ``dm_control.suite.load(domain, task)``.

dm_control is imported inside functions only, with ``MUJOCO_GL=disable`` during its first
import unless the user set it (:func:`metapg_gp.train.runtime.headless`; rendering is never
used, and without it dm_control would load and initialize GLFW); importing this module does
no work and changes no global state.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from metapg_gp.errors import ConfigError
from metapg_gp.train.runtime import headless

if TYPE_CHECKING:
    from dm_control.rl import control
    from dm_control.suite import base

DOMAINS = ("cartpole", "walker")
CARTPOLE_TASKS = ("swingup", "balance")
WALKER_TASKS = ("walk", "stand")
WALKER_CONTROL_TIMESTEP = 0.025  # dm_control.suite.walker._CONTROL_TIMESTEP (40 Hz, 10 substeps)
WALKER_MOVE_SPEED = {"walk": 1.0, "stand": 0.0}  # suite.walker._WALK_SPEED; stand = 0


def _suite_module(domain: str) -> Any:
    if domain not in DOMAINS:
        raise ConfigError(f"unknown dm_control domain {domain!r}; expected one of: "
                          f"{', '.join(DOMAINS)}")
    with headless():
        module = importlib.import_module(f"dm_control.suite.{domain}")
    return module


def _num(x: float) -> str:
    return repr(float(x))


def set_pole_length(root: Any, pole_length: float) -> None:
    """RWRL ``pole_length``: the pole geom (class ``pole``) spans ``0 0 0 0 0 L``, mass ``L/10``.

    Constant density; ``L = 1`` rewrites the defaults (``fromto`` to z = 1, mass 0.1).

    Args:
        root: lxml root of the cartpole XML, edited in place.
        pole_length: Pole length ``L`` in meters (default 1.0).
    """
    pole = root.find("./default/default/geom")
    pole.set("fromto", f"0 0 0 0 0 {_num(pole_length)}")
    pole.set("mass", _num(pole_length / 10.0))


def set_thigh_length(root: Any, thigh_length: float) -> None:
    """RWRL ``thigh_length``: thigh capsules at ``0 0 -L`` of size ``0.05 L``; legs at -(0.25+2L).

    ``L`` is the capsule's half-length, so the thigh hangs from the hip down to -2L, where the
    leg's knee joint (0.25 above the leg body's origin) sits. ``L = 0.225`` reproduces the
    default XML exactly (thigh pos -0.225, leg pos -0.7), as docs/design.md "Environments" says.

    Args:
        root: lxml root of the walker XML, edited in place.
        thigh_length: Thigh half-length ``L`` in meters (default 0.225).
    """
    for thigh in root.findall("./worldbody/body/body/geom"):
        thigh.set("pos", f"0 0 {_num(-thigh_length)}")
        thigh.set("size", f"0.05 {_num(thigh_length)}")
    for leg in root.findall("./worldbody/body/body/body"):
        leg.set("pos", f"0 0 {_num(-(0.25 + 2 * thigh_length))}")


def model_xml(domain: str, config: Mapping[str, float], *, skybox: bool = False) -> bytes:
    """The domain's suite XML with the RWRL edit of ``config`` applied.

    Args:
        domain: ``"cartpole"`` (config ``{"pole_length": L}``) or ``"walker"``
            (config ``{"thigh_length": L}``).
        config: The perturbed parameter.
        skybox: Keep the suite's 800x800 skybox texture. Only rendering uses it; dropping it
            makes the model 0.3 MB instead of 12 MB and ~20x faster to compile (~4 ms). The
            dynamics are unchanged (tested against the suite).
    """
    from lxml import etree

    xml, _ = _suite_module(domain).get_model_and_assets()
    root = etree.fromstring(xml)
    if domain == "cartpole":
        set_pole_length(root, config["pole_length"])
    else:
        set_thigh_length(root, config["thigh_length"])
    if not skybox:
        for include in root.findall("./include"):
            if include.get("file", "").endswith("skybox.xml"):
                root.remove(include)
    return etree.tostring(root, pretty_print=True)


def build_physics(domain: str, config: Mapping[str, float], *, skybox: bool = False) -> Any:
    """The domain's own ``Physics`` built from :func:`model_xml` and the suite's assets.

    Args:
        domain: ``"cartpole"`` or ``"walker"``.
        config: The perturbed parameter.
        skybox: See :func:`model_xml`.
    """
    module = _suite_module(domain)
    _, assets = module.get_model_and_assets()
    return module.Physics.from_xml_string(model_xml(domain, config, skybox=skybox), assets)


def build_task(domain: str, task: str, seed: int | None = None) -> base.Task:
    """The suite's task object for ``domain``/``task`` (dense rewards, as the suite's tasks).

    Args:
        domain: ``"cartpole"`` or ``"walker"``.
        task: ``"swingup"``/``"balance"`` (cartpole) or ``"walk"``/``"stand"`` (walker).
        seed: Seed of the task's ``RandomState`` (initial-state noise).
    """
    module = _suite_module(domain)
    tasks = CARTPOLE_TASKS if domain == "cartpole" else WALKER_TASKS
    if task not in tasks:
        raise ConfigError(f"unknown task {task!r} for {domain}; expected one of: "
                          f"{', '.join(tasks)}")
    if domain == "cartpole":
        return module.Balance(swing_up=task == "swingup", sparse=False, random=seed)
    return module.PlanarWalker(move_speed=WALKER_MOVE_SPEED[task], random=seed)


def build_control_env(
    physics: Any, domain: str, task: str, seed: int | None
) -> control.Environment:
    """``control.Environment`` with the suite's control timestep and no time limit.

    The episode length is enforced by :class:`DmcEnv` (truncation), so the env can be
    stepped as long as the caller wants.
    """
    from dm_control.rl import control

    timestep = WALKER_CONTROL_TIMESTEP if domain == "walker" else None
    return control.Environment(physics, build_task(domain, task, seed), control_timestep=timestep)


class DmcEnv(gym.Env[np.ndarray, np.ndarray]):
    """A dm_control ``control.Environment`` as a gymnasium env with flat float32 observations.

    Observations are the task's observation dict concatenated in its order (as dm_control's
    ``flat_observation``). Seeding replaces the task's ``RandomState``, so
    ``reset(seed=k)`` starts where ``suite.load(..., task_kwargs={"random": k}).reset()`` does.

    Args:
        env: The dm_control environment (built with an infinite time limit).
        episode_length: Steps after which an episode is truncated.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env: control.Environment, *, episode_length: int) -> None:
        self.dm_env = env
        self.episode_length = episode_length
        act = env.action_spec()
        self.action_space = spaces.Box(
            act.minimum.astype(np.float32), act.maximum.astype(np.float32), dtype=np.float32
        )
        dim = sum(int(np.prod(s.shape)) for s in env.observation_spec().values())
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float32)
        self._t = 0

    @property
    def physics(self) -> Any:
        """The MuJoCo physics of the env (for inspection)."""
        return self.dm_env.physics

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts an episode; ``seed`` re-seeds the task's initial-state noise."""
        super().reset(seed=seed)
        if seed is not None:
            self.dm_env.task._random = np.random.RandomState(seed)
        self._t = 0
        return _flatten(self.dm_env.reset().observation), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control step; ``truncated`` after ``episode_length`` steps."""
        ts = self.dm_env.step(np.asarray(action, dtype=np.float64))
        self._t += 1
        terminated = bool(ts.last())  # no time limit inside: LAST means the task ended it
        truncated = not terminated and self._t >= self.episode_length
        return _flatten(ts.observation), float(ts.reward), terminated, truncated, {}


def _flatten(observation: Mapping[str, Any]) -> np.ndarray:
    parts = [np.asarray(v, dtype=np.float32).ravel() for v in observation.values()]
    return np.concatenate(parts)


def make_dmc(
    domain: str,
    config: Mapping[str, float],
    *,
    task: str,
    episode_length: int,
    seed: int | None = None,
) -> DmcEnv:
    """One RWRL-perturbed dm_control env as a gymnasium env (an ``EnvSpec.factory``).

    Args:
        domain: ``"cartpole"`` or ``"walker"``.
        config: ``{"pole_length": L}`` or ``{"thigh_length": L}``.
        task: Task variant (see :func:`build_task`).
        episode_length: Steps per episode (1,000 in the paper: 10 s cartpole, 25 s walker).
        seed: Seed of the task's initial-state noise and of the action space.
    """
    physics = build_physics(domain, config)
    env = DmcEnv(build_control_env(physics, domain, task, seed), episode_length=episode_length)
    if seed is not None:
        env.action_space.seed(seed)
    return env
