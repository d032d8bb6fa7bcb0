"""Tests of the env registry, the RWRL edits, VectorPendulum and grid evaluation (App. C).

Every test iterates ``ENV_SPECS``, so a new env is tested as soon as it is registered (it then
needs an entry in ``REFERENCES`` and ``PROBES``).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

from metapg_gp.envs import ENV_SPECS, EnvSpec, Protocol, VectorPendulum, get_env
from metapg_gp.envs.grid import episode_seed, evaluate_policy_grid

# Envs left out of test_default_config_equals_library_env, with the reason.
NOT_COMPARED_STEPWISE = {
    "humanoid": "random actions topple Humanoid-v5 (a termination) within the test's 40 steps; "
                "tests/test_locomotion.py compares it with Humanoid-v5 up to its termination",
}
SPEC_TASKS = [pytest.param(name, task, marks=pytest.mark.skip(reason=NOT_COMPARED_STEPWISE[name]))
              if name in NOT_COMPARED_STEPWISE else (name, task)
              for name, spec in ENV_SPECS.items() for task in spec.tasks]


class _FlatSuiteEnv:
    """``dm_control.suite.load`` with observations flattened in the task's order."""

    def __init__(self, domain: str, task: str, seed: int) -> None:
        os.environ.setdefault("MUJOCO_GL", "disable")
        from dm_control import suite

        self.env = suite.load(domain, task, task_kwargs={"random": seed})

    @staticmethod
    def _flat(obs: dict) -> np.ndarray:
        return np.concatenate([np.asarray(v, dtype=np.float32).ravel() for v in obs.values()])

    def reset(self) -> np.ndarray:
        return self._flat(self.env.reset().observation)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float]:
        ts = self.env.step(action)
        return self._flat(ts.observation), float(ts.reward)


class _GymReference:
    def __init__(self, env_id: str, seed: int) -> None:
        self.env, self.seed = gym.make(env_id), seed

    def reset(self) -> np.ndarray:
        return self.env.reset(seed=self.seed)[0]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float]:
        obs, reward, *_ = self.env.step(action)
        return obs, float(reward)


def _float32_gym(env_id: str, seed: int) -> _GymReference:
    """A gymnasium env with its observations cast to float32 (as the registry's envs)."""
    ref = _GymReference(env_id, seed)
    ref.env = gym.wrappers.TransformObservation(
        ref.env, lambda o: np.asarray(o, dtype=np.float32),
        gym.spaces.Box(-np.inf, np.inf, ref.env.observation_space.shape, dtype=np.float32))
    return ref


# The unperturbed library env each registered env must reproduce: (task, seed) -> env.
REFERENCES: dict[str, Callable[[str, int], _FlatSuiteEnv | _GymReference]] = {
    "pendulum": lambda task, seed: _GymReference("Pendulum-v1", seed),
    "cartpole": lambda task, seed: _FlatSuiteEnv("cartpole", task, seed),
    "walker": lambda task, seed: _FlatSuiteEnv("walker", task, seed),
    "ant": lambda task, seed: _float32_gym("Ant-v5", seed),
    "humanoid": lambda task, seed: _float32_gym("Humanoid-v5", seed),
}


def _pendulum_torque_response(env: gym.Env) -> float:
    """Angular velocity gained in one step from upright at rest under a fixed torque."""
    env.reset(seed=0)
    env.unwrapped.state = np.array([0.0, 0.0])
    obs, *_ = env.step(np.array([0.5], dtype=np.float32))
    return float(obs[2])


def _cartpole_fall_speed(env: gym.Env) -> float:
    """Pole angular speed after 0.1 s of free fall from 0.3 rad off upright, cart at rest."""
    env.reset(seed=0)
    physics = env.unwrapped.physics
    with physics.reset_context():
        physics.named.data.qpos["slider"] = 0.0
        physics.named.data.qpos["hinge_1"] = 0.3
        physics.data.qvel[:] = 0.0
    for _ in range(10):
        env.step(np.zeros(1))
    return abs(float(physics.named.data.qvel["hinge_1"][0]))


def _walker_leg_height(env: gym.Env) -> float:
    """Vertical torso-to-foot distance with all joints at zero (straight legs)."""
    env.reset(seed=0)
    physics = env.unwrapped.physics
    with physics.reset_context():
        physics.data.qpos[:] = 0.0
    xpos = physics.named.data.xpos
    return float(xpos["torso", "z"] - xpos["right_foot", "z"])


def _locomotion_strength(env: gym.Env) -> float:
    """log(weight) + log(contact friction) + log(joint torque) measured in the simulation:
    the free joint's gravity load at rest, the friction of the contacts of a pose touching the
    floor, and the joint torques of a unit control. Each term grows with its own coefficient
    (mass, friction, torque) only; tests/test_locomotion.py checks each by its factor."""
    import mujoco

    env.reset(seed=0)
    model, data = env.unwrapped.model, env.unwrapped.data
    mujoco.mj_resetData(model, data)
    data.qpos[2] = 0.0  # torso down on the floor: the body touches it
    data.ctrl[:] = 1.0
    mujoco.mj_forward(model, data)
    weight = float(data.qfrc_bias[2])  # m g on the free joint's z (at rest)
    friction = float(np.mean([data.contact[k].friction[0] for k in range(data.ncon)]))
    torque = float(np.abs(data.qfrc_actuator[6:]).sum())
    return float(np.log(weight) + np.log(friction) + np.log(torque))


# A measured physical quantity per env and the sign of its change when the parameter grows.
PROBES: dict[str, tuple[Callable[[gym.Env], float], int]] = {
    "pendulum": (_pendulum_torque_response, -1),  # heavier/longer: more inertia
    "cartpole": (_cartpole_fall_speed, -1),  # longer pole: slower free fall
    "walker": (_walker_leg_height, +1),  # longer thighs: taller body
    "ant": (_locomotion_strength, +1),  # heavier, grippier, stronger
    "humanoid": (_locomotion_strength, +1),
}


def _short(spec: EnvSpec, steps: int = 12) -> EnvSpec:
    short = Protocol("short", steps, steps)
    return replace(spec, protocols=(short,), paper_protocol="short", protocol="short")


def _linear_policies(n_policies: int, obs_dim: int, act_dim: int) -> Callable:
    """Deterministic row-wise policies tanh(W_p obs), one weight matrix per policy."""
    w = np.random.default_rng(123).normal(size=(n_policies, act_dim, obs_dim)) / np.sqrt(obs_dim)

    def act(obs: np.ndarray) -> np.ndarray:
        assert obs.ndim == 3 and obs.shape[0] == len(w)
        return np.tanh((obs[:, :, None, :] * w[:, None, :, :]).sum(-1)).astype(np.float32)

    return act


@pytest.mark.parametrize("name", sorted(ENV_SPECS))
def test_spec_is_consistent(name: str) -> None:
    spec = ENV_SPECS[name]
    assert spec.task in spec.tasks
    assert set(spec.grids) == set(spec.train_config)
    for param, values in spec.grids.items():
        assert spec.train_config[param] in values
        assert list(values) == sorted(set(values))
    joint = sum(math.prod(len(spec.grids[p]) for p in ps) for ps in spec.combined.values())
    assert len(spec.grid_configs()) == sum(len(v) for v in spec.grids.values()) + joint
    param, value, config = spec.grid_configs()[0]
    assert config == {**spec.train_config, param: value}
    env = spec.make(seed=0)
    obs, _ = env.reset()
    assert isinstance(env.observation_space, gym.spaces.Box)
    assert isinstance(env.action_space, gym.spaces.Box)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    env.close()


def test_registry_matches_paper() -> None:
    """App. C, table "Environment parameters", stated literally (not imported)."""
    cartpole, walker, pendulum = (ENV_SPECS[n] for n in ("cartpole", "walker", "pendulum"))
    assert cartpole.grids == {"pole_length": (
        0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5,
        1.6, 1.7, 1.8, 1.9, 2.0, 2.1, 2.2, 2.3, 2.4, 2.5, 2.6, 2.7, 2.8, 2.9, 3.0)}
    assert walker.grids == {"thigh_length": (
        0.1, 0.125, 0.15, 0.175, 0.2, 0.225, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7)}
    paper_pendulum = (0.1, 0.2, 0.4, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 7.5, 10.0)
    assert pendulum.grids == {"mass": paper_pendulum, "length": paper_pendulum}
    assert cartpole.train_config == {"pole_length": 1.0}
    assert walker.train_config == {"thigh_length": 0.225}
    assert pendulum.train_config == {"mass": 1.0, "length": 1.0}
    assert [s.return_range for s in (cartpole, walker, pendulum)] == [
        (0.0, 1000.0), (0.0, 1000.0), (-2000.0, 0.0)]
    assert [s.train_episodes for s in (cartpole, walker, pendulum)] == [150, 225, 100]
    assert [s.hyperparams.batch_size for s in (cartpole, walker, pendulum)] == [64, 128, 64]
    assert cartpole.episode_length == walker.episode_length == 1000
    assert cartpole.eval_length == walker.eval_length == 1000
    assert {p.name: (p.train_episode_length, p.eval_episode_length)
            for p in pendulum.protocols} == {"train200-eval200": (200, 200),
                                             "train200-eval2000": (200, 2000),
                                             "train2000-eval2000": (2000, 2000)}
    assert (cartpole.task, walker.task) == ("swingup", "walk")
    # App. E, table "RL Training setup for the RWRL and Gym environments", stated literally
    hp = pendulum.hyperparams
    assert (hp.gamma, hp.learning_rate, hp.tau, hp.buffer_size, hp.learning_starts,
            hp.gradient_steps, hp.reward_scale, hp.hidden, hp.n_critics) == \
        (0.99, 3e-4, 0.005, 1_000_000, 10_000, 1, 5.0, (256, 256), 2)


@pytest.mark.parametrize(("name", "task"), SPEC_TASKS)
def test_default_config_equals_library_env(name: str, task: str) -> None:
    spec, seed = get_env(name, task), 7
    env, ref = spec.make(seed=seed), REFERENCES[name](task, seed)
    np.testing.assert_array_equal(env.reset()[0], ref.reset())
    rng = np.random.default_rng(0)
    space = env.action_space
    for _ in range(40):
        action = rng.uniform(space.low, space.high).astype(np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        ref_obs, ref_reward = ref.step(action)
        np.testing.assert_array_equal(obs, ref_obs)
        assert reward == ref_reward and not terminated and not truncated
    # reset(seed=k) is the same as make(seed=k).reset()
    np.testing.assert_array_equal(env.reset(seed=seed)[0], spec.make(seed=seed).reset()[0])


@pytest.mark.parametrize("name", sorted(ENV_SPECS))
def test_perturbation_changes_physics_in_intended_direction(name: str) -> None:
    spec = ENV_SPECS[name]
    probe, sign = PROBES[name]
    for param, values in spec.grids.items():
        points = sorted({min(values), spec.train_config[param], max(values)})
        measured = [sign * probe(spec.make({param: v})) for v in points]
        assert measured == sorted(set(measured)), (param, points, measured)


def test_walker_thigh_edit_moves_the_feet_by_twice_the_change() -> None:
    spec = ENV_SPECS["walker"]
    base, longer = (_walker_leg_height(spec.make({"thigh_length": v})) for v in (0.225, 0.4))
    assert longer - base == pytest.approx(2 * (0.4 - 0.225), abs=1e-9)


def test_cartpole_pole_mass_scales_with_length() -> None:
    spec = ENV_SPECS["cartpole"]
    envs = [spec.make({"pole_length": v}) for v in (0.5, 1.0, 2.0)]
    masses = [env.unwrapped.physics.named.model.body_mass["pole_1"] for env in envs]
    np.testing.assert_allclose(masses, [0.05, 0.1, 0.2])


@pytest.mark.parametrize("param", ["mass", "length"])
def test_vector_pendulum_matches_gymnasium_on_every_grid_config(param: str) -> None:
    spec = ENV_SPECS["pendulum"]
    configs = [c for p, _, c in spec.grid_configs() if p == param]
    seeds = list(range(100, 100 + len(configs)))
    vec = VectorPendulum.from_configs(configs, episode_length=spec.episode_length)
    envs = [spec.make(c) for c in configs]
    obs, _ = vec.reset(seed=seeds)
    ref = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)])
    np.testing.assert_allclose(obs, ref, rtol=0, atol=1e-5)
    rng = np.random.default_rng(1)
    for t in range(spec.episode_length):
        actions = rng.uniform(-2.5, 2.5, size=(len(configs), 1)).astype(np.float32)
        obs, rewards, terminated, truncated, _ = vec.step(actions)
        steps = [env.step(a) for env, a in zip(envs, actions, strict=True)]
        np.testing.assert_allclose(obs, np.stack([s[0] for s in steps]), rtol=0, atol=1e-5)
        np.testing.assert_allclose(rewards, [s[1] for s in steps], rtol=1e-6, atol=1e-5)
        assert not terminated.any()
        assert (
            list(truncated)
            == [s[3] for s in steps]
            == [t == spec.episode_length - 1] * len(configs)
        )
    # Next-step autoreset continues each sub-env's generator, like env.reset() without seed.
    obs, rewards, _, truncated, _ = vec.step(np.zeros((len(configs), 1), dtype=np.float32))
    ref = np.stack([env.reset()[0] for env in envs])
    np.testing.assert_allclose(obs, ref, rtol=0, atol=1e-5)
    assert not rewards.any() and not truncated.any()


@pytest.mark.parametrize("name", sorted(ENV_SPECS))
def test_evaluate_policy_grid_shape_determinism_and_independence(name: str) -> None:
    spec = _short(ENV_SPECS[name])
    configs = [c for _, _, c in spec.grid_configs()][:: max(1, len(spec.grid_configs()) // 3)]
    env = spec.make()
    act = _linear_policies(2, env.observation_space.shape[0], env.action_space.shape[0])
    result = evaluate_policy_grid(act, spec, configs, 2, [3, 4], n_policies=2)
    assert result.shape == (2, len(configs), 2) and np.isfinite(result).all()
    np.testing.assert_array_equal(
        result, evaluate_policy_grid(act, spec, configs, 2, [3, 4], n_policies=2)
    )
    # Config c, episode e of a policy does not depend on the rest of the batch.
    alone = evaluate_policy_grid(act, spec, configs[1:2], 2, [3, 4], n_policies=2)
    np.testing.assert_array_equal(alone[:, 0], result[:, 1])
    chunked = evaluate_policy_grid(act, spec, configs, 2, [3, 4], n_policies=2, max_batch=2)
    np.testing.assert_array_equal(chunked, result)
    # Episodes have different initial states; one int seed is shared by all policies.
    assert (result[:, :, 0] != result[:, :, 1]).any()
    same = evaluate_policy_grid(act, spec, configs[:1], 2, 3, n_policies=2)
    np.testing.assert_array_equal(same[0], result[0, :1])


@pytest.mark.parametrize("name", sorted(ENV_SPECS))
def test_evaluate_policy_grid_equals_single_env_rollout(name: str) -> None:
    spec = _short(ENV_SPECS[name])
    config = spec.grid_configs()[-1][2]
    env = spec.make(config)
    act = _linear_policies(2, env.observation_space.shape[0], env.action_space.shape[0])
    result = evaluate_policy_grid(act, spec, [config], 2, [5, 6], n_policies=2)
    low, high = env.action_space.low, env.action_space.high
    obs, _ = env.reset(seed=episode_seed(6, 1))
    total, done = 0.0, False
    while not done:
        a = act(np.broadcast_to(obs, (2, 1, obs.shape[0])))[1, 0]
        obs, reward, terminated, truncated, _ = env.step(low + 0.5 * (a + 1.0) * (high - low))
        total, done = total + reward, terminated or truncated
    assert result[1, 0, 1] == pytest.approx(total, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("name", sorted(ENV_SPECS))
def test_normalize_is_linear_and_clipped(name: str) -> None:
    spec = ENV_SPECS[name]
    lo, hi = spec.return_range
    got = spec.normalize([lo - 100.0, lo, (lo + hi) / 2, hi, hi + 100.0])
    np.testing.assert_allclose(got, [0.0, 0.0, 0.5, 1.0, 1.0])


def test_get_env_errors_are_one_line() -> None:
    with pytest.raises(ValueError) as bad_name:
        get_env("foo")
    message = str(bad_name.value)
    assert "\n" not in message and "'foo'" in message
    assert message.endswith("expected one of: " + ", ".join(sorted(ENV_SPECS)))
    with pytest.raises(ValueError, match="unknown task 'run' for env 'walker'"):
        get_env("walker", "run")
    assert get_env("cartpole", "balance").task == "balance"
    assert get_env("cartpole").task == "swingup"


def test_import_does_no_work() -> None:
    code = "import sys, metapg_gp.envs; print('dm_control' in sys.modules, 'lxml' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
    )
    assert out.stdout.split() == ["False", "False"]


def test_budget_protocol_defaults_and_explicit_choice() -> None:
    """``quick`` keeps Pendulum-v1's 200-step episodes whatever the paper protocol is; a named
    protocol (``"paper"`` included) wins over the budget's default, and ``paper`` follows the
    env's paper protocol."""
    from metapg_gp.errors import ConfigError
    from metapg_gp.scoring.budgets import get_budget

    quick, paper = get_budget("quick"), get_budget("paper")
    pendulum = get_env("pendulum")
    assert quick.spec("pendulum").protocol == "train200-eval200"
    assert paper.spec("pendulum").protocol == pendulum.paper_protocol
    assert quick.spec("pendulum", protocol="paper").protocol == pendulum.paper_protocol
    assert quick.spec("pendulum", protocol="train200-eval2000").eval_length == 2000
    assert quick.spec("cartpole").protocol == "paper"
    with pytest.raises(ConfigError, match="protocol"):
        quick.spec("pendulum", protocol="nope")
