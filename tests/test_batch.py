"""Many candidates in one lockstep (docs/design.md "Many candidates in one lockstep"): a
(loss, seed) trains bit for bit as it does alone, beside 3 or 11 other candidates, at any
position; a candidate that goes non-finite is frozen and its batch-mates go on unchanged;
shared nodes run once."""

from __future__ import annotations

import random

import gymnasium as gym
import pytest
import torch

from metapg_gp.genome.batch import compile_batch
from metapg_gp.genome.fingerprint import fingerprint
from metapg_gp.genome.graph import LossGraph
from metapg_gp.genome.mutation import mutate
from metapg_gp.genome.sampling import pad
from metapg_gp.status import Status
from metapg_gp.train.hyperparams import SACHyperparams
from metapg_gp.train.lockstep import LockstepTrainer
from metapg_gp.zoo import ZOO, get_loss


def pendulum(seed: int) -> gym.Env:
    return gym.make("Pendulum-v1")


HP = SACHyperparams(learning_starts=100, batch_size=32, hidden=(32, 32))


def mutants(n: int, seed: int) -> list[LossGraph]:
    """``n`` distinct valid App. B mutants of the padded warm start."""
    rng, out, seen = random.Random(seed), [], set()
    while len(out) < n:
        child = mutate(pad(get_loss("sac"), rng), rng)
        fp = fingerprint(child)
        if fp.valid and fp.digest not in seen:
            seen.add(fp.digest)
            out.append(child)
    return out


def state(trainer: LockstepTrainer, k: int) -> list[torch.Tensor]:
    """Graph ``k``'s parameters, targets and Adam moments, every slot of it."""
    S, C = len(trainer.seeds), trainer.learner.params.n_critics
    a, c = slice(k * S, (k + 1) * S), slice(k * S * C, (k + 1) * S * C)
    p, lr = trainer.learner.params, trainer.learner
    return ([t[a] for t in (*p.actor, *lr.actor_opt.exp_avg, *lr.actor_opt.exp_avg_sq)]
            + [t[c] for t in (*p.critic, *p.target, *lr.critic_opt.exp_avg,
                              *lr.critic_opt.exp_avg_sq)])


def train(graphs: list[LossGraph], seeds: list[int], steps: int = 400) -> LockstepTrainer:
    t = LockstepTrainer(graphs, pendulum, seeds, HP, buffer_capacity=1000)
    t.train(steps)
    return t


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_a_candidate_trains_bitwise_as_alone_beside_3_and_11_others() -> None:
    pool = [get_loss(n) for n in ("walker_perf", "pendulum_gen", "cartpole_perf")] \
        + mutants(9, seed=4)
    target = mutants(1, seed=11)[0]
    alone = state(train([target], [5, 6]), 0)
    four = [pool[0], target, pool[4], pool[7]]
    twelve = pool[:6] + [target] + pool[6:11]
    assert same(alone, state(train(four, [5, 6]), 1))
    beside = train(twelve, [5, 6])
    assert same(alone, state(beside, 6))
    # and every other member of the twelve as it trains alone
    for k in (0, 2, 9):
        assert same(state(train([twelve[k]], [5, 6]), 0), state(beside, k)), k


def blowup() -> LossGraph:
    """SAC with ``(exp(exp(-r))^3)^2`` added to the critics' prediction: exp's protection
    clamps its argument at 20, so a Pendulum reward below -3 gives ~4.9e8, whose sixth power
    overflows float32: the critic loss is infinite from the first update."""
    from metapg_gp.zoo import GraphBuilder, LossTerms

    b = GraphBuilder()
    t = LossTerms(b)
    pol = b.op("sub", t.lp, t.minq("critic", b.s, t.at))
    big = b.op("exp", b.op("exp", b.op("neg", b.r)))
    huge = b.op("square", b.op("mul3", big, big, big))
    y = t.target(b.op("sub", t.minq("target_critic", b.s_next, t.an), t.lpn))
    return b.build(pol, b.op("sqdiff", y, b.op("add2", t.qsa, huge)), name="blowup")


def test_a_nonfinite_candidate_is_frozen_and_its_batch_mates_go_on() -> None:
    sac = get_loss("sac")
    alone = train([sac], [1], steps=400)
    batch = train([blowup(), sac], [1], steps=400)
    assert batch.result_of(0).status == (Status.NONFINITE,)
    assert "non-finite" in batch.result_of(0).messages[0]
    assert batch.result_of(1).status == (Status.OK,)
    assert same(state(alone, 0), state(batch, 1))


def test_shared_nodes_run_once() -> None:
    sac = get_loss("sac")
    copies = [pad(sac, random.Random(k)) for k in range(4)]
    batch = compile_batch(copies, 2)
    alone = compile_batch([sac], 2)
    for out in ("policy_loss", "critic_loss"):
        assert len(batch._passes[out][0]) == len(alone._passes[out][0])
    assert batch.noise_counts == [alone.noise_counts[0]] * 4


@pytest.mark.parametrize("name", sorted(ZOO))
def test_every_zoo_loss_compiles_in_a_batch_with_sac(name: str) -> None:
    batch = compile_batch([get_loss("sac"), get_loss(name)], 1)
    assert batch.n_slots == 2 and batch.n_noise == max(batch.noise_counts)


def test_evaluate_many_gives_each_graph_its_own_records_scores() -> None:
    from tiny import TINY_HYPERPARAMS, tiny_budget

    from metapg_gp.scoring.budgets import Hurdle
    from metapg_gp.scoring.evaluate import evaluate, evaluate_many

    # a hurdle on the tiny budget itself: 2 episodes, threshold in the middle of the pack
    budget = tiny_budget("tiny-many", hurdle=Hurdle(train_episodes=2, eval_episodes=1,
                                                    threshold=0.35, seeds=(7,),
                                                    hyperparams=dict(TINY_HYPERPARAMS)))
    graphs = [get_loss("sac"), blowup(), *mutants(4, seed=2), get_loss("pendulum_gen")]
    many = evaluate_many(graphs, "pendulum", [0, 1], budget)
    one = [evaluate(g, "pendulum", [0, 1], budget) for g in graphs]
    assert [r.status for r in many] == [r.status for r in one]
    assert Status.NONFINITE in [r.status for r in many]
    for a, b in zip(many, one, strict=True):
        assert a.scores == b.scores and a.per_seed == b.per_seed
        assert a.extra.get("hurdle_f_perf") == b.extra.get("hurdle_f_perf")
    trained = [r for r in many if "batch" in r.extra]
    assert trained and all(r.extra["cpu_s"] > 0 for r in many if r.status is not Status.ERROR)


@pytest.mark.slow
def test_a_generational_run_in_groups_stores_the_records_of_one_by_one() -> None:
    from tiny import tiny_budget

    from metapg_gp.scoring.budgets import register_budget
    from metapg_gp.search.config import EvolutionConfig
    from metapg_gp.search.evolve import Evolution
    from metapg_gp.search.store import RunStore

    register_budget(tiny_budget("tiny-groups", episodes=2), overwrite=True)
    cfg = dict(population=8, generations=1, budget="tiny-groups", hurdle=False, seed=5,
               train_seeds=(0, 1), mutation="active")
    runs = {}
    for group in (1, 4):
        store = RunStore(":memory:")
        Evolution(EvolutionConfig(group=group, **cfg), store=store).run()  # type: ignore[arg-type]
        runs[group] = {e.key: e.record for e in store.evaluations("train")}
    assert runs[1].keys() == runs[4].keys()
    for key, record in runs[1].items():
        assert runs[4][key].scores == record.scores and runs[4][key].status == record.status
    assert any(r.extra.get("batch", 1) > 1 for r in runs[4].values())
