"""Lockstep trainer (docs/design.md "Compile and train"): each seed's update equals a single-agent
update (EvolvedSAC's and a plain MLPNetworks + torch Adam one) on the same batch and noise,
non-finite seeds are frozen without touching the others, runs are deterministic, and
(slow) three seeds learn Pendulum-v1."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from sb3_weights import sb3_to_mlp
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from metapg_gp.genome.compile import compile_graph
from metapg_gp.language.nets import LossInputs, MLPNetworks
from metapg_gp.status import Status
from metapg_gp.train.hyperparams import SACHyperparams
from metapg_gp.train.learner import LockstepLearner
from metapg_gp.train.lockstep import LockstepTrainer, train_lockstep
from metapg_gp.train.sb3 import EvolvedSAC
from metapg_gp.train.stacked import StackedParams
from metapg_gp.zoo import get_loss

S, A, B = 3, 1, 64
GAMMA = 0.99


def pendulum(seed: int) -> gym.Env:
    return gym.make("Pendulum-v1")


def _batch(n: int, gen: torch.Generator) -> tuple[LossInputs, torch.Tensor]:
    """Random batch ``[n, B, d]``; ``r`` is 5 x raw, ``gamma = 0.99 (1 - done)``."""
    def rnd(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=gen)

    done = (torch.rand(n, B, 1, generator=gen) < 0.1).float()
    batch = LossInputs(s=rnd(n, B, S), a=torch.tanh(rnd(n, B, A)), r=5 * rnd(n, B, 1),
                       s_next=rnd(n, B, S), gamma=GAMMA * (1 - done))
    return batch, done


def _flat_sb3(model: EvolvedSAC) -> list[torch.Tensor]:
    nets = sb3_to_mlp(model, S, A)
    return [p.detach().clone() for p in nets.parameters()]


def _flat_stacked(params: StackedParams, i: int) -> list[torch.Tensor]:
    """Seed ``i``'s parameters in MLPNetworks' parameter order."""
    nets = MLPNetworks(S, A)
    A_ = params.act_dim
    K = params.n_critics
    with torch.no_grad():
        lin = [m for m in nets.latent if isinstance(m, torch.nn.Linear)]
        for k, m in enumerate(lin):
            m.weight.copy_(params.actor[2 * k][i].T)
            m.bias.copy_(params.actor[2 * k + 1][i, 0])
        nets.mu.weight.copy_(params.actor[-2][i, :, :A_].T)
        nets.log_std.weight.copy_(params.actor[-2][i, :, A_:].T)
        nets.mu.bias.copy_(params.actor[-1][i, 0, :A_])
        nets.log_std.bias.copy_(params.actor[-1][i, 0, A_:])
        for group, mods in ((params.critic, nets.critics), (params.target, nets.targets)):
            for c in range(K):
                lin = [m for m in mods[c] if isinstance(m, torch.nn.Linear)]
                for k, m in enumerate(lin):
                    m.weight.copy_(group[2 * k][i * K + c].T)
                    m.bias.copy_(group[2 * k + 1][i * K + c, 0])
    return [p.detach().clone() for p in nets.parameters()]


@pytest.mark.parametrize("n", [1, 3])
def test_update_equals_evolved_sac_update(n: int) -> None:
    """Seed i's lockstep update == EvolvedSAC.train(1) on seed i's batch and noise."""
    loss = compile_graph(get_loss("sac"))
    hp = SACHyperparams(batch_size=B)
    models = []
    for i in range(n):
        models.append(EvolvedSAC("MlpPolicy", "Pendulum-v1", loss="sac", reward_scale=5.0,
                                 batch_size=B, learning_starts=0, seed=i, device="cpu"))
    params = StackedParams.init([torch.Generator().manual_seed(0)] * n, S, A)
    for i, m in enumerate(models):
        params.load_seed(i, sb3_to_mlp(m, S, A))
    learner = LockstepLearner(loss, params, hp)
    gen = torch.Generator().manual_seed(1)
    for _ in range(3):  # three steps: Adam's moments and the targets move too
        batch, done = _batch(n, gen)
        noise = loss.noise((n,), B, A, generator=gen)
        learner.update(batch, noise)
        for i, m in enumerate(models):
            sample = ReplayBufferSamples(observations=batch.s[i], actions=batch.a[i],
                                         next_observations=batch.s_next[i], dones=done[i],
                                         rewards=batch.r[i] / 5.0)
            m.replay_buffer.sample = lambda *a, _s=sample, **k: _s  # type: ignore[method-assign]
            m.compiled_loss.noise = lambda *a, _z=noise[i], **k: _z  # type: ignore[method-assign]
            m.train(gradient_steps=1, batch_size=B)
    for i, m in enumerate(models):
        for got, want in zip(_flat_stacked(params, i), _flat_sb3(m), strict=True):
            assert torch.allclose(got, want, atol=1e-5, rtol=0)


@pytest.mark.parametrize("n", [1, 3])
def test_update_equals_reference_update(n: int) -> None:
    """Against MLPNetworks + torch.optim.Adam, SB3's order, with a graph that uses both
    critics and target critics in both losses (pendulum_perf)."""
    loss = compile_graph(get_loss("pendulum_perf"))
    hp = SACHyperparams(batch_size=B)
    torch.manual_seed(0)
    refs = [MLPNetworks(S, A) for _ in range(n)]
    params = StackedParams.init([torch.Generator().manual_seed(0)] * n, S, A)
    for i, nets in enumerate(refs):
        params.load_seed(i, nets)
    opts = [(torch.optim.Adam(r.critic_parameters(), lr=hp.learning_rate),
             torch.optim.Adam(r.policy_parameters(), lr=hp.learning_rate)) for r in refs]
    learner = LockstepLearner(loss, params, hp)
    gen = torch.Generator().manual_seed(2)
    for _ in range(2):
        batch, _ = _batch(n, gen)
        noise = loss.noise((n,), B, A, generator=gen)
        learner.update(batch, noise)
        for i, (nets, (copt, aopt)) in enumerate(zip(refs, opts, strict=True)):
            b = LossInputs(*(t[i] for t in batch))
            copt.zero_grad()
            loss.critic_loss(nets, b, noise[i]).backward(inputs=nets.critic_parameters())
            copt.step()
            aopt.zero_grad()
            loss.policy_loss(nets, b, noise[i]).backward(inputs=nets.policy_parameters())
            aopt.step()
            with torch.no_grad():
                for t, c in zip(nets.targets.parameters(), nets.critics.parameters(),
                                strict=True):
                    t.lerp_(c, hp.tau)
    for i, nets in enumerate(refs):
        want = [p.detach() for p in nets.parameters()]
        for got, w in zip(_flat_stacked(params, i), want, strict=True):
            assert torch.allclose(got, w, atol=1e-5, rtol=0)


def _small_hp(**kw: object) -> SACHyperparams:
    return SACHyperparams(learning_starts=100, batch_size=32, hidden=(32, 32)).with_(**kw)


def _actor(trainer: LockstepTrainer, i: int) -> list[torch.Tensor]:
    return [t[i].detach().clone() for t in trainer.policy().layers]


def test_nan_seed_is_frozen_and_others_untouched() -> None:
    seeds = [0, 1, 2]
    clean = LockstepTrainer("sac", pendulum, seeds, _small_hp())
    dirty = LockstepTrainer("sac", pendulum, seeds, _small_hp())
    for t in (clean, dirty):
        t.train(150)
    with torch.no_grad():  # seed 1 alone gets a NaN weight
        dirty.learner.params.actor[2][1, 0, 0] = float("nan")
    res_clean, res_dirty = clean.train(100), dirty.train(100)
    assert res_clean.status == (Status.OK,) * 3
    assert res_dirty.status == (Status.OK, Status.NONFINITE, Status.OK)
    assert "non-finite" in res_dirty.messages[1]
    for i in (0, 2):
        for a, b in zip(_actor(clean, i), _actor(dirty, i), strict=True):
            assert torch.equal(a, b)
        assert res_clean.episode_returns[i] == res_dirty.episode_returns[i]
    frozen = _actor(dirty, 1)
    dirty.train(20)
    for a, b in zip(frozen, _actor(dirty, 1), strict=True):  # frozen: no more updates
        assert torch.equal(a.nan_to_num(), b.nan_to_num())


def test_nonfinite_graph_stops_every_seed_without_raising() -> None:
    from test_train_sb3 import overflow_graph  # a sibling test module

    res = train_lockstep(overflow_graph(), pendulum, [0, 1], _small_hp(), total_steps=150)
    assert res.status == (Status.NONFINITE, Status.NONFINITE)
    assert all("non-finite policy loss at update 1" in m for m in res.messages)
    assert res.env_steps == 150
    x = np.zeros((2, 4, S), dtype=np.float32)
    assert np.isfinite(res.policy(x)).all()  # the bad step was never applied


def test_deterministic_and_independent_of_other_seeds() -> None:
    hp = _small_hp()
    a = train_lockstep("sac", pendulum, [3, 4, 5], hp, total_steps=230)
    b = train_lockstep("sac", pendulum, [3, 4, 5], hp, total_steps=230, threads=1)
    d = train_lockstep("sac", pendulum, [4], hp, total_steps=230)
    obs = torch.randn(3, 5, S, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(a.policy(obs), b.policy(obs), atol=1e-5, rtol=0)
    assert len(a.episode_returns[0]) == 1
    np.testing.assert_allclose(a.episode_returns, b.episode_returns, rtol=1e-5)
    # A seed's run does not depend on the other seeds (its own random streams).
    torch.testing.assert_close(a.policy(obs)[1:2], d.policy(obs[1:2]), atol=1e-5, rtol=0)
    np.testing.assert_allclose(a.episode_returns[1], d.episode_returns[0], rtol=1e-5)


@pytest.mark.parametrize("loss", ["sac", "walker_perf"])
def test_a_seed_trains_bitwise_the_same_whatever_shares_its_stack(loss: str) -> None:
    """Seed 4 alone, second of two, and third of seven (other seeds around it): the same
    parameters and Adam moments after 600 updates, bit for bit (flat, padded parameter
    buffers; a contiguous critic gradient also with one seed)."""
    def seed4(seeds: list[int]) -> list[torch.Tensor]:
        t = LockstepTrainer(loss, pendulum, seeds, _small_hp(), buffer_capacity=1000)
        t.train(700)
        i, K = seeds.index(4), t.learner.params.n_critics
        p, opt = t.learner.params, t.learner.critic_opt
        return ([x[i] for x in p.actor] + [x[i * K:(i + 1) * K] for x in (*p.critic, *p.target)]
                + [x[i * K:(i + 1) * K] for x in (*opt.exp_avg, *opt.exp_avg_sq)])

    alone = seed4([4])
    for seeds in ([3, 4], [9, 0, 4, 1, 2, 7, 8]):
        others = seed4(seeds)
        assert all(torch.equal(x, y) for x, y in zip(alone, others, strict=True)), seeds


def test_policy_is_batched_over_seeds_and_bounded() -> None:
    res = train_lockstep("sac", pendulum, [0, 1], _small_hp(), total_steps=110)
    obs = np.random.default_rng(0).normal(size=(2, 7, S)).astype(np.float32)
    act = res.policy(obs)
    assert isinstance(act, np.ndarray) and act.shape == (2, 7, A)
    assert np.all(np.abs(act) <= 1)
    np.testing.assert_allclose(res.policy.seed(1)(obs[1:]), act[1:], atol=1e-6)
    assert res.policy.to_env(np.ones((1, 1), np.float32)).item() == pytest.approx(2.0)
    assert res.updates == 10 and res.env_steps == 110
    assert all(len(r) == 0 for r in res.episode_returns)  # 110 < 200 steps per episode


def mean_returns(policy, seeds: int, episodes: int = 10) -> np.ndarray:
    """Mean deterministic return of each seed's policy over ``episodes`` episodes."""
    envs = [[gym.make("Pendulum-v1") for _ in range(episodes)] for _ in range(seeds)]
    obs = np.stack([np.stack([e.reset(seed=1000 + k)[0] for k, e in enumerate(row)])
                    for row in envs]).astype(np.float32)
    total = np.zeros((seeds, episodes))
    for _ in range(200):
        act = policy.to_env(policy(obs))
        for i, row in enumerate(envs):
            for k, e in enumerate(row):
                o, r, *_ = e.step(act[i, k])
                obs[i, k] = o
                total[i, k] += r
    return total.mean(axis=1)


@pytest.mark.slow
def test_lockstep_three_seeds_learn_pendulum() -> None:
    """Paper settings (reward scale 5, alpha 1 in the graph), learning from step 1,000; 8,000
    steps (measured 2026-12-17: mean returns -174, -184, -173 against this check's -400 and a
    random policy's ~-1,200)."""
    hp = SACHyperparams(learning_starts=1000, reward_scale=5.0)
    res = train_lockstep("sac", pendulum, [0, 1, 2], hp, total_steps=8_000, threads=1)
    assert res.status == (Status.OK,) * 3
    returns = mean_returns(res.policy, 3)
    assert np.all(returns > -400), returns


def test_trainers_default_to_one_thread() -> None:
    from metapg_gp.envs import get_env

    seen: list[int] = []

    class Probe(gym.Wrapper):
        def step(self, action):  # type: ignore[no-untyped-def]
            seen.append(torch.get_num_threads())
            return self.env.step(action)

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        t = LockstepTrainer("sac", lambda s: Probe(get_env("pendulum").make(seed=s)), [0],
                            SACHyperparams(hidden=(8,), learning_starts=5, batch_size=4))
        t.train(10)
        assert set(seen) == {1} and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
