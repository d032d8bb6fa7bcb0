"""EvolvedSAC (docs/design.md "Compile and train"): same gradients as SB3 SAC for the SAC graph,
save/load of the graph, the non-finite stop, and (slow) learning on Pendulum-v1."""

from __future__ import annotations

import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC

from metapg_gp.errors import MetaPGError
from metapg_gp.genome.graph import GraphError
from metapg_gp.status import Status
from metapg_gp.train.sb3 import EvolvedSAC, null_logger
from metapg_gp.zoo import GraphBuilder, get_loss

B = 64


def _fill(models: list[SAC], n: int = 300, seed: int = 0) -> None:
    """The same random Pendulum transitions in every model's replay buffer."""
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(n):
        act = rng.uniform(-1, 1, size=(1,)).astype(np.float32)
        nxt, r, term, trunc, _ = env.step(2 * act)
        for m in models:
            m.replay_buffer.add(obs[None], nxt[None], act[None], np.array([r]),
                                np.array([term]), [{"TimeLimit.truncated": trunc}])
        obs = nxt
        if term or trunc:
            obs, _ = env.reset()


def _record_grads(model: SAC) -> dict[str, list[torch.Tensor]]:
    """Wrap both optimizers' ``step`` to keep the gradients they apply."""
    rec: dict[str, list[torch.Tensor]] = {}
    for name, opt in (("actor", model.actor.optimizer), ("critic", model.critic.optimizer)):
        original = opt.step

        def step(*args, _orig=original, _name=name, _opt=opt, **kwargs):
            rec[_name] = [p.grad.clone() for g in _opt.param_groups for p in g["params"]]
            return _orig(*args, **kwargs)

        opt.step = step  # type: ignore[method-assign]
    return rec


def _pair() -> tuple[SAC, EvolvedSAC]:
    kw = dict(batch_size=B, learning_starts=0, seed=0, device="cpu")
    ref = SAC("MlpPolicy", "Pendulum-v1", ent_coef=1.0, **kw)
    evo = EvolvedSAC("MlpPolicy", "Pendulum-v1", loss="sac", reward_scale=1.0, **kw)
    evo.policy.load_state_dict(ref.policy.state_dict())
    for m in (ref, evo):
        null_logger(m)
    _fill([ref, evo])
    return ref, evo


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    return max((a[k] - b[k]).abs().max().item() for k in a)


def test_sac_graph_matches_sb3_gradients_and_step() -> None:
    ref, evo = _pair()
    grads = [_record_grads(ref), _record_grads(evo)]
    for m in (ref, evo):  # same batch (numpy RNG) and the same two noise draws (torch RNG)
        torch.manual_seed(123)
        np.random.seed(7)
        m.train(gradient_steps=1, batch_size=B)
    for net in ("critic", "actor"):
        for g_ref, g_evo in zip(grads[0][net], grads[1][net], strict=True):
            assert torch.allclose(g_ref, g_evo, atol=1e-5, rtol=0), net
    assert _max_diff(ref.policy.state_dict(), evo.policy.state_dict()) < 1e-5
    for m in (ref, evo):
        torch.manual_seed(5)
        np.random.seed(9)
        m.train(gradient_steps=5, batch_size=B)
    assert _max_diff(ref.policy.state_dict(), evo.policy.state_dict()) < 1e-5
    assert evo.status == Status.OK


def test_logs_entropy_and_actor_grad_norm() -> None:
    _, evo = _pair()
    evo.log_every = 1
    evo.train(gradient_steps=2, batch_size=B)
    assert evo.diagnostics["updates"] == [1, 2] and len(evo.diagnostics["entropy"]) == 2
    logged = evo.logger.name_to_value
    assert np.isfinite(logged["train/entropy"])
    assert logged["train/actor_grad_norm"] > 0


def test_rejects_entropy_coefficient() -> None:
    with pytest.raises(TypeError, match="alpha"):
        EvolvedSAC("MlpPolicy", "Pendulum-v1", loss="sac", ent_coef="auto")
    with pytest.raises(ValueError, match="gSDE"):
        EvolvedSAC("MlpPolicy", "Pendulum-v1", use_sde=True)


def test_code_written_for_sb3_sac_runs_unchanged(tmp_path: Path) -> None:
    """``SAC(...)`` -> ``EvolvedSAC(...)`` with no ``loss=``: the warm start trains, predicts,
    saves and loads as SB3's SAC does."""
    env = gym.make("Pendulum-v1")
    model = EvolvedSAC("MlpPolicy", env, learning_starts=10, batch_size=8,
                       policy_kwargs={"net_arch": [8]}, seed=0)
    assert model.loss_graph.to_json() == get_loss("sac").to_json()
    before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(total_timesteps=40)
    assert model.status == Status.OK and model.num_timesteps == 40
    assert any(not torch.equal(a, p) for a, p in zip(before, model.actor.parameters()))
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
    model.save(tmp_path / "model")
    loaded = EvolvedSAC.load(tmp_path / "model", env=env)
    assert loaded.loss_graph.to_json() == model.loss_graph.to_json()
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action)


def test_save_load_roundtrip(tmp_path) -> None:
    graph = get_loss("pendulum_gen")
    model = EvolvedSAC("MlpPolicy", "Pendulum-v1", loss=graph, learning_starts=50,
                       batch_size=32, seed=1, device="cpu")
    model.learn(120)
    path = tmp_path / "evo.zip"
    model.save(path)
    loaded = EvolvedSAC.load(path, device="cpu")
    assert loaded.loss_graph == graph
    assert loaded.loss_json == model.loss_json
    assert loaded.reward_scale == model.reward_scale
    obs = np.random.default_rng(0).normal(size=(16, 3)).astype(np.float32)
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a1, a2)


def overflow_graph():
    """Policy loss ``log pi(a~|s) * e^8`` with ``e = exp(r^2)`` (clipped at e^20): overflows
    to inf whenever some ``|r| > 4.5``, as Pendulum's scaled rewards are."""
    b = GraphBuilder()
    d = b.op("dist", b.policy, b.s)
    lp = b.op("log_prob", d, b.op("sample", d))
    e = b.op("exp", b.op("square", b.r))
    e8 = b.op("mul2", b.op("mul2", b.op("mul2", e, e), b.op("mul2", e, e)),
              b.op("mul2", b.op("mul2", e, e), b.op("mul2", e, e)))
    pol = b.op("mul2", lp, e8)
    q = b.op("q", b.critic, b.s, b.a)
    cri = b.op("sqdiff", b.r, q)
    return b.build(pol, cri, name="overflow")


def test_nonfinite_loss_stops_learn_without_raising() -> None:
    model = EvolvedSAC("MlpPolicy", "Pendulum-v1", loss=overflow_graph(), learning_starts=64,
                       batch_size=32, seed=0, device="cpu")
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(400)
    assert model.status == Status.NONFINITE
    assert "non-finite policy loss" in model.status_message
    assert model.num_timesteps < 100  # stopped at the first rollout after the bad update
    after = model.policy.state_dict()
    assert all(torch.isfinite(v).all() for v in after.values())  # the bad step was not applied
    assert torch.equal(before["actor.mu.weight"], after["actor.mu.weight"])
    model.learn(100)  # a stopped model stays stopped, quietly
    assert model.status == Status.NONFINITE


def evaluate(model: SAC, episodes: int = 10, seed: int = 1000) -> float:
    env = gym.make("Pendulum-v1")
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(action)
            total += float(r)
            done = term or trunc
        returns.append(total)
    return float(np.mean(returns))


@pytest.mark.slow
def test_evolved_sac_learns_pendulum() -> None:
    """Paper settings (reward scale 5, alpha 1 in the graph), learning from step 1,000; 8,000
    steps (measured 2026-12-17 on seeds 0, 1, 2: mean returns -178, -169, -176 against this
    check's -400 and a random policy's ~-1,200)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one thread: robust on a shared CI box (no OpenMP spin-waits)
    try:
        model = EvolvedSAC("MlpPolicy", "Pendulum-v1", loss="sac", reward_scale=5.0,
                           learning_starts=1000, batch_size=64, seed=0, device="cpu")
        model.learn(8_000)
    finally:
        torch.set_num_threads(threads)
    assert model.status == Status.OK
    mean_return = evaluate(model)
    assert mean_return > -400, mean_return


def test_evolved_sac_refuses_losses_it_cannot_train() -> None:
    from metapg_gp.train.sb3 import EvolvedSAC

    b = GraphBuilder()
    no_signal = b.build(b.op("mul2", b.r, b.gamma), b.op("mul2", b.r, b.gamma))
    with pytest.raises(GraphError, match="no learning signal"):
        EvolvedSAC("MlpPolicy", "Pendulum-v1", loss=no_signal)
    with pytest.raises(GraphError, match="a loss must be"):
        EvolvedSAC("MlpPolicy", "Pendulum-v1", loss=3.5)  # type: ignore[arg-type]
    with pytest.raises(MetaPGError, match="unknown loss"):
        EvolvedSAC("MlpPolicy", "Pendulum-v1", loss="nope")


def test_no_sb3_folders_left_in_the_temp_directory() -> None:
    from metapg_gp.train.sb3 import EvolvedSAC

    before = {p.name for p in Path(tempfile.gettempdir()).glob("SB3-*")}
    model = EvolvedSAC("MlpPolicy", "Pendulum-v1", loss="sac", learning_starts=10,
                       batch_size=8, policy_kwargs={"net_arch": [8]}, seed=0)
    model.learn(20)
    stock = SAC("MlpPolicy", "Pendulum-v1", learning_starts=10, batch_size=8,
                policy_kwargs={"net_arch": [8]}, seed=0)
    null_logger(stock)  # what the benchmarks and baselines give SB3's own SAC
    stock.learn(20)
    after = {p.name for p in Path(tempfile.gettempdir()).glob("SB3-*")}
    assert after == before
