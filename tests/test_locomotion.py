"""The paper's Brax suite (Ant, Humanoid; App. C) on MuJoCo Ant-v5 / Humanoid-v5
(:mod:`metapg_gp.envs.locomotion`): perturbations change the simulated quantity by the
requested factor and the trajectory with it, the batched env equals gymnasium's env, the
lockstep trainer steps E envs per seed as one batch (terminations reach ``gamma``, truncations
bootstrap, seeds stay independent and deterministic), the budgets and presets, and a tiny
lockstep training through ``evaluate``."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

from metapg_gp.envs import ENV_SPECS, Protocol, get_env, register_env
from metapg_gp.envs.locomotion import (
    BRAX_HYPERPARAMS,
    LocomotionVectorEnv,
    perturb_model,
)
from metapg_gp.scoring.budgets import Budget, get_budget
from metapg_gp.scoring.evaluate import evaluate
from metapg_gp.search.presets import get_preset
from metapg_gp.status import Status
from metapg_gp.train.hyperparams import SACHyperparams
from metapg_gp.train.lockstep import LockstepTrainer
from metapg_gp.train.seed_envs import sub_env_seeds

ROBOTS = ("ant", "humanoid")
TINY = SACHyperparams(hidden=(16, 16), batch_size=16, learning_starts=32,
                            gradient_steps=2, envs_per_seed=4, gamma=0.95, reward_scale=10.0)


def _physics(env: gym.Env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    return env.unwrapped.model, env.unwrapped.data  # type: ignore[attr-defined]


def _on_floor(env: gym.Env) -> mujoco.MjData:
    """The robot at its initial pose lowered onto the floor, at rest, unit control."""
    model, data = _physics(env)
    mujoco.mj_resetData(model, data)
    data.qpos[2] = 0.0
    data.ctrl[:] = 1.0
    mujoco.mj_forward(model, data)
    return data


def _trajectory(env: gym.Env, steps: int = 30) -> np.ndarray:
    obs = [env.reset(seed=3)[0]]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs.append(env.step(rng.uniform(-0.4, 0.4, env.action_space.shape))[0])
    return np.stack(obs)


# ---------------------------------------------------------------------------- the specs
def test_specs_match_the_paper() -> None:
    """App. C "Brax environments" and the Brax training table, stated literally."""
    ant, humanoid = ENV_SPECS["ant"], ENV_SPECS["humanoid"]
    for spec in (ant, humanoid):
        assert spec.train_config == {"mass": 1.0, "friction": 1.0, "torque": 1.0}
        assert spec.grids == {
            "mass": (0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2),
            "friction": (0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85,
                         0.9, 0.95, 1.0),
            "torque": (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0)}
        assert spec.combined == {"combined": ("mass", "friction", "torque")}
        assert spec.episode_length == spec.eval_length == 1000
        assert spec.train_episodes == 1000 and spec.suite == "brax"
        hp = spec.hyperparams
        assert (hp.gamma, hp.batch_size, hp.learning_rate, hp.tau, hp.buffer_size,
                hp.learning_starts, hp.gradient_steps, hp.reward_scale, hp.hidden) == (
            0.95, 128, 6e-4, 0.005, 1_000_000, 1000, 64, 10.0, (256, 256))
        assert isinstance(hp, SACHyperparams) and hp.envs_per_seed == 128
    assert (ant.return_range, humanoid.return_range) == ((0.0, 10_000.0), (0.0, 14_000.0))


def test_combined_grid_is_the_product() -> None:
    spec = ENV_SPECS["ant"]
    grid = spec.grid_configs()
    joint = [(v, c) for p, v, c in grid if p == "combined"]
    assert len(joint) == 9 * 15 * 11 == 1485
    assert len(grid) == 9 + 15 + 11 + 1485
    assert {v for v, _ in joint} == {(m, f, t) for m in spec.grids["mass"]
                                     for f in spec.grids["friction"] for t in spec.grids["torque"]}
    assert all(c == {"mass": v[0], "friction": v[1], "torque": v[2]} for v, c in joint)


# ---------------------------------------------------------------------------- perturbations
@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("factor", [0.8, 1.2])
def test_mass_scales_masses_inertias_and_weight(robot: str, factor: float) -> None:
    spec = ENV_SPECS[robot]
    base, heavy = spec.make(seed=0), spec.make({"mass": factor}, seed=0)
    (m0, _), (m1, _) = _physics(base), _physics(heavy)
    np.testing.assert_allclose(m1.body_mass, factor * m0.body_mass, rtol=1e-12)
    np.testing.assert_allclose(m1.body_inertia, factor * m0.body_inertia, rtol=1e-12)
    np.testing.assert_allclose(m1.body_subtreemass, factor * m0.body_subtreemass, rtol=1e-12)
    # the simulated weight: the free joint's gravity load at rest
    w0, w1 = _on_floor(base).qfrc_bias[2], _on_floor(heavy).qfrc_bias[2]
    assert w1 == pytest.approx(factor * w0, rel=1e-9)
    assert not np.allclose(_trajectory(base), _trajectory(heavy))


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("factor", [0.3, 0.65])
def test_friction_scales_every_contact(robot: str, factor: float) -> None:
    spec = ENV_SPECS[robot]
    base, slippery = spec.make(seed=0), spec.make({"friction": factor}, seed=0)
    np.testing.assert_allclose(_physics(slippery)[0].geom_friction,
                               factor * _physics(base)[0].geom_friction, rtol=1e-12)
    d0, d1 = _on_floor(base), _on_floor(slippery)
    assert d0.ncon == d1.ncon > 0
    for k in range(d0.ncon):  # what the solver uses: the contact's combined friction
        np.testing.assert_allclose(d1.contact[k].friction, factor * d0.contact[k].friction,
                                   rtol=1e-12)
    assert not np.allclose(_trajectory(base, 60), _trajectory(slippery, 60))


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("factor", [0.5, 0.75])
def test_torque_scales_joint_torques(robot: str, factor: float) -> None:
    spec = ENV_SPECS[robot]
    base, weak = spec.make(seed=0), spec.make({"torque": factor}, seed=0)
    assert weak.action_space == base.action_space  # the policy's actions mean the same
    d0, d1 = _on_floor(base), _on_floor(weak)
    assert np.abs(d0.qfrc_actuator).sum() > 0
    np.testing.assert_allclose(d1.qfrc_actuator, factor * d0.qfrc_actuator, rtol=1e-12,
                               atol=1e-12)
    assert not np.allclose(_trajectory(base), _trajectory(weak))


def test_training_config_edits_nothing_and_bad_values_fail() -> None:
    env = gym.make("Ant-v5")
    model = _physics(env)[0]
    before = {k: getattr(model, k).copy() for k in
              ("body_mass", "body_inertia", "geom_friction", "actuator_gear", "dof_invweight0")}
    perturb_model(model, {"mass": 1.0, "friction": 1.0, "torque": 1.0})
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(model, k), v)
    with pytest.raises(ValueError, match="mass coefficient must be a finite number > 0"):
        perturb_model(model, {"mass": 0.0, "friction": 1.0, "torque": 1.0})


@pytest.mark.parametrize("robot", ROBOTS)
def test_reset_matches_gymnasium_and_humanoid_steps_until_it_falls(robot: str) -> None:
    spec, ref = ENV_SPECS[robot], gym.make(f"{robot.capitalize()}-v5")
    env = spec.make(seed=11)
    obs, ref_obs = env.reset()[0], ref.reset(seed=11)[0]
    np.testing.assert_array_equal(obs, ref_obs.astype(np.float32))
    rng = np.random.default_rng(1)
    for _ in range(200):
        a = rng.uniform(-0.4, 0.4, env.action_space.shape).astype(np.float32)
        obs, r, term, trunc, _ = env.step(a)
        ref_obs, ref_r, ref_term, ref_trunc, _ = ref.step(a)
        np.testing.assert_array_equal(obs, ref_obs.astype(np.float32))
        assert (r, term, trunc) == (ref_r, ref_term, ref_trunc)
        if term:
            break


# ---------------------------------------------------------------------------- batched env
@pytest.mark.parametrize("robot", ROBOTS)
def test_vector_env_equals_single_envs(robot: str) -> None:
    spec = ENV_SPECS[robot]
    configs = [spec.config(), spec.config({"mass": 1.2}),
               spec.config({"mass": 0.8, "friction": 0.3, "torque": 0.5})]
    vec = spec.make_vector(configs)
    singles = [spec.make(c) for c in configs]
    obs, _ = vec.reset(seed=[5, 6, 7])
    np.testing.assert_array_equal(obs, np.stack([e.reset(seed=s)[0] for e, s in
                                                 zip(singles, [5, 6, 7], strict=True)]))
    rng = np.random.default_rng(0)
    alive = np.ones(3, dtype=bool)
    for _ in range(120 if robot == "ant" else 60):
        a = rng.uniform(-0.4, 0.4, (3, *vec.single_action_space.shape)).astype(np.float32)
        obs, rew, term, trunc, _ = vec.step(a)
        assert not rew[~alive].any()  # sub-envs that ended are not simulated any more
        for i in np.flatnonzero(alive):
            o, r, te, tr, _ = singles[i].step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert (rew[i], term[i], trunc[i]) == (r, te, tr)
            alive[i] = not (te or tr)
    assert robot == "ant" or not alive.any()


def test_vector_env_same_step_autoreset_reports_the_final_observation() -> None:
    spec = ENV_SPECS["humanoid"]
    vec = LocomotionVectorEnv("humanoid", [spec.config()] * 2, episode_length=8,
                              autoreset_mode="same_step")
    ref = spec.make(episode_length=8)
    vec.reset(seed=[1, 2])
    ref.reset(seed=1)
    zero = np.zeros((2, 17), dtype=np.float32)
    for _ in range(8):
        obs, _, _, trunc, info = vec.step(zero)
        ref_obs, *_ = ref.step(zero[0])
    assert trunc.all()
    np.testing.assert_array_equal(info["final_obs"][0], ref_obs)
    np.testing.assert_array_equal(obs[0], ref.reset()[0])  # reset in the same step


# ---------------------------------------------------------------------------- lockstep
def _trainer(robot: str, seeds: list[int], hp: SACHyperparams = TINY,
             episode_length: int = 1000, graph: str = "sac") -> LockstepTrainer:
    spec = ENV_SPECS[robot]
    return LockstepTrainer(graph, lambda s: spec.make(seed=s, episode_length=episode_length),
                           seeds, hp, log_every=0)


def test_lockstep_steps_each_seeds_envs_as_one_batch() -> None:
    trainer = _trainer("ant", [7, 8])
    assert trainer.vector and trainer.envs_per_seed == 4
    result = trainer.train(50)  # 13 batched steps of 4 envs: >= 50 transitions per seed
    assert result.env_steps == trainer.buffer.size == 52
    assert result.updates == 2 * (13 - 8)  # learning after 32 samples: from batched step 9
    rows = trainer.buffer.seed_rows(0)
    first, _ = gym.vector.SyncVectorEnv(
        [lambda: ENV_SPECS["ant"].make(seed=7)] * 4).reset(seed=sub_env_seeds(7, 4))
    np.testing.assert_array_equal(rows[:4, :105].numpy(), first)  # sub-env j at row j
    trainer.close()


def test_lockstep_vector_runs_are_deterministic_and_seeds_independent() -> None:
    a, b, alone = _trainer("ant", [7, 8]), _trainer("ant", [7, 8]), _trainer("ant", [8])
    ra, rb, r1 = a.train(60), b.train(60), alone.train(60)
    for x, y in zip(a.learner.params.actor, b.learner.params.actor, strict=True):
        assert torch.equal(x, y)
    for x, y in zip(a.learner.params.actor, alone.learner.params.actor, strict=True):
        torch.testing.assert_close(x[1:], y, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(a.buffer.seed_rows(1), alone.buffer.seed_rows(0))
    assert ra.episode_returns == rb.episode_returns
    assert ra.episode_returns[1] == r1.episode_returns[0]
    for t in (a, b, alone):
        t.close()


def test_vector_make_env_equals_envs_per_seed_copies() -> None:
    """``make_env`` returning a same_step vector env trains exactly as E copies of the
    single env (both reset sub-env j with ``sub_env_seeds(seed, E)[j]``)."""
    spec = ENV_SPECS["ant"]
    copies = _trainer("ant", [5])
    vector = LockstepTrainer(
        "sac", lambda s: LocomotionVectorEnv("ant", [spec.config()] * 4,
                                             autoreset_mode="same_step"), [5], TINY,
        log_every=0)
    copies.train(48)
    vector.train(48)
    torch.testing.assert_close(copies.buffer.seed_rows(0), vector.buffer.seed_rows(0),
                               rtol=0, atol=0)
    with pytest.raises(ValueError, match="returned 4 envs, envs_per_seed is 2"):
        LockstepTrainer("sac", lambda s: LocomotionVectorEnv(
            "ant", [spec.config()] * 4, autoreset_mode="same_step"), [5], TINY,
            envs_per_seed=2)
    with pytest.raises(ValueError, match="autoreset_mode same_step"):
        LockstepTrainer("sac", lambda s: spec.make_vector([spec.config()]), [5], TINY,
                        envs_per_seed=1)


def test_terminations_zero_gamma_and_truncations_bootstrap() -> None:
    """``gamma`` input = 0.95 * (1 - terminated); a truncated step keeps 0.95, and every
    episode's last row holds its true last observation (not the next episode's first)."""
    hp = replace(TINY, learning_starts=10_000, envs_per_seed=3)
    trainer = _trainer("humanoid", [2], hp, episode_length=20)
    result = trainer.train(3 * 60)
    rows = trainer.buffer.seed_rows(0).numpy().reshape(60, 3, -1)  # [step, sub-env, D]
    S, A = 348, 17  # row: [s, a, r, s_next, gamma]
    s, s_next, gamma = rows[..., :S], rows[..., S + A + 1:2 * S + A + 1], rows[..., -1]
    breaks = ~np.all(s_next[:-1] == s[1:], axis=-1)  # [59, 3]: an episode ended here
    assert breaks.sum() == len([e for e in result.episode_ends[0] if e < 180])
    assert set(np.unique(gamma).tolist()) == {0.0, np.float32(0.95)}
    assert breaks[gamma[:-1] == 0.0].all()  # terminations end episodes...
    assert (breaks & (gamma[:-1] > 0)).any()  # ...and so do truncations, which bootstrap
    trainer.close()


@pytest.mark.parametrize("graph", ["ant_perf", "humanoid_perf"])
@pytest.mark.parametrize("robot", ROBOTS)
def test_zoo_losses_train_without_nonfinite_values(graph: str, robot: str) -> None:
    hp = replace(TINY, hidden=(32, 32), gradient_steps=8, reward_scale=10.0)
    trainer = _trainer(robot, [1, 2], hp, graph=graph)
    result = trainer.train(200)
    assert result.status == (Status.OK, Status.OK) and result.updates > 100
    assert bool(trainer.learner.finite_seeds().all())
    assert torch.isfinite(trainer.buffer.seed_rows(0)).all()
    trainer.close()


# ---------------------------------------------------------------------------- scoring
def test_budgets_and_presets() -> None:
    ant = ENV_SPECS["ant"]
    paper, quick = get_budget("paper"), get_budget("quick")
    assert paper.episodes(ant) == 1000 and paper.eval_episodes_for(ant) == 32
    assert paper.grid(ant) == ant.grid_configs()
    assert paper.eval_episodes_for(ENV_SPECS["walker"]) == 20
    assert quick.hp(ant).envs_per_seed == 128 and quick.hp(ant).gradient_steps == 64  # type: ignore[attr-defined]
    grid = quick.grid(ant)
    values = {p: sorted({v for q, v, _ in grid if q == p}) for p in ant.grids}
    assert values == {"mass": [0.8, 1.0, 1.2], "friction": [0.3, 0.5, 0.7, 0.9, 1.0],
                      "torque": [0.5, 0.7, 0.9, 1.0]}
    assert len([g for g in grid if g[0] == "combined"]) == 3 * 5 * 4
    assert len(grid) == 72 and all(g in ant.grid_configs() for g in grid)
    assert quick.grid(ENV_SPECS["walker"]) == ENV_SPECS["walker"].grid_configs()
    assert "128 parallel envs per seed" in quick.describe(ant)
    assert "grid thinned to 72 of 1520 configs" in quick.describe(ant)
    for env, evaluations in (("ant", 200_000), ("humanoid", 50_000)):
        preset = get_preset(f"{env}-paper")
        assert (preset.population, preset.max_size, preset.seeds, preset.budget,
                preset.max_evaluations) == (100, 80, 4, "paper", evaluations)
    assert BRAX_HYPERPARAMS.with_(hidden=(64, 64)).envs_per_seed == 128


@pytest.fixture
def short_ant() -> object:
    """Ant with 40-step episodes, registered for one test."""
    short = Protocol("short", 40, 40)
    spec = register_env(replace(ENV_SPECS["ant"], name="ant-short", protocols=(short,),
                                paper_protocol="short", protocol="short"))
    yield spec
    ENV_SPECS.pop("ant-short")


def test_tiny_lockstep_training_on_ant_through_evaluate(short_ant: object) -> None:
    budget = Budget(name="tiny", train_episodes={"ant-short": 2}, eval_episodes=1,
                    grid_stride={"ant-short": 8}, hurdle=None)
    overrides = {"hidden": (16, 16), "batch_size": 16, "learning_starts": 32,
                 "gradient_steps": 2, "envs_per_seed": 4}
    record = evaluate("sac", "ant-short", [3, 4], budget, hyperparams=overrides)
    assert record.status is Status.OK, record.error
    for name in ("f_perf", "f_gen"):
        assert all(0.0 <= x <= 1.0 for x in record.per_seed[name])
    assert record.extra["env_steps"] == 80 and record.extra["hyperparams"]["envs_per_seed"] == 4
    assert set(record.extra["per_config"]) == {"mass", "friction", "torque", "combined"}
    assert len(record.extra["per_config"]["combined"]["values"]) == 27
    assert get_env("ant-short").episode_length == 40
