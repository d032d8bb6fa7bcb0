"""evaluate(): failure statuses with the worst fitness, determinism, and `metapg train`."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest
from tiny import tiny_budget

from metapg_gp.envs.grid import evaluate_policy_grid
from metapg_gp.genome.graph import LossGraph, Node
from metapg_gp.scoring.budgets import Hurdle, get_budget
from metapg_gp.scoring.evaluate import evaluate
from metapg_gp.scoring.records import Status, failure_score
from metapg_gp.zoo import GraphBuilder, LossTerms, sac

TINY = tiny_budget("tiny")  # 600 training steps


def _bad_graphs() -> dict[Status, LossGraph]:
    nodes = list(sac().nodes)
    inconsistent = LossGraph([*nodes[:-2], Node("add2", (3, 5)), nodes[-2],
                              Node("critic_loss", (len(nodes) - 2,))])
    b = GraphBuilder()
    t = LossTerms(b)
    y = t.target(b.op("sub", t.minq("target_critic", b.s_next, t.an), t.lpn))
    critic = b.op("sqdiff", y, t.qsa)
    no_signal = b.build(b.op("mul2", b.r, b.gamma), critic)
    x = b.op("abs", b.r)
    for _ in range(3):
        x = b.op("exp", x)
    for _ in range(7):
        x = b.op("square", x)  # inf on any batch: the fingerprint's gradients are non-finite
    nonfinite = b.build(b.op("mul2", t.lp, x), critic)
    r128 = b.r
    for _ in range(7):
        r128 = b.op("square", r128)  # r^128: finite for the fingerprint's N(0,1) rewards,
    sac_policy = b.op("sub", t.lp, t.minq("critic", b.s, t.at))  # inf for 5 * Pendulum's
    explodes = b.build(b.op("add2", sac_policy, b.op("mul2", r128, t.lp)), critic)
    return {Status.INCONSISTENT: inconsistent, Status.NO_LEARNING_SIGNAL: no_signal,
            Status.NONFINITE: nonfinite, Status.ERROR: explodes}


@pytest.mark.parametrize("status", [Status.INCONSISTENT, Status.NO_LEARNING_SIGNAL,
                                    Status.NONFINITE])
def test_graphs_that_cannot_learn_are_rejected_before_training(
        status: Status, monkeypatch: pytest.MonkeyPatch) -> None:
    import metapg_gp.train.lockstep as lockstep

    def no_training(*args: object, **kwargs: object) -> None:
        raise AssertionError("a graph that cannot learn reached the trainer")

    monkeypatch.setattr(lockstep, "LockstepTrainer", no_training)
    r = evaluate(_bad_graphs()[status], "pendulum", [0, 1], TINY)
    assert r.status is status and r.error
    assert r.objective("f_perf_adj") == failure_score(1.0) == r.objective("f_gen_adj")


def test_training_that_blows_up_is_nonfinite() -> None:
    r = evaluate(_bad_graphs()[Status.ERROR], "pendulum", [0, 1],
                 dataclasses.replace(TINY, train_episodes={"pendulum": 6}))
    assert r.status is Status.NONFINITE, (r.status, r.error)
    assert "non-finite" in r.error and r.objective("f_perf_adj") == failure_score(1.0)


@pytest.mark.slow
def test_timeout_and_hurdle_failures() -> None:
    slow = dataclasses.replace(TINY, train_episodes={"pendulum": 50}, cpu_s_per_seed_step=1e-5)
    r = evaluate("sac", "pendulum", [0], slow)
    assert r.status is Status.TIMED_OUT and r.objective("f_gen_adj") == failure_score(1.0)
    hard = dataclasses.replace(TINY, hurdle=Hurdle(train_episodes=2, eval_episodes=1,
                                                   threshold=1.01,
                                                   hyperparams=TINY.hyperparams))
    r = evaluate("sac", "pendulum", [0], hard)
    assert r.status is Status.HURDLE_FAILED and "hurdle" in r.error
    # only the hurdle's return is kept (the population plot places rejections by it), and
    # the stamp every record carries
    assert set(r.extra) == {"hurdle_f_perf", "stamp"} and 0.0 <= r.extra["hurdle_f_perf"] < 1.01
    assert f"{r.extra['hurdle_f_perf']:.3f}" in r.error


def test_user_errors_become_error_records() -> None:
    r = evaluate("sac", "no_such_env", [0], TINY)
    assert r.status is Status.ERROR and "unknown env" in r.error


@pytest.mark.slow
def test_same_seeds_same_scores() -> None:
    a = evaluate("sac", "pendulum", [3, 4], TINY)
    b = evaluate("sac", "pendulum", [3, 4], TINY)
    assert a.status is Status.OK and a.scores == b.scores and a.per_seed == b.per_seed
    assert set(a.extra["per_config"]) == {"mass", "length"}
    assert len(a.extra["per_config"]["mass"]["values"]) == 12


@pytest.mark.slow
def test_cli_train_beats_a_random_policy() -> None:
    spec = get_budget("quick").spec("pendulum")  # the protocol `train --budget quick` uses
    rng = np.random.default_rng(0)

    def random_policy(obs: np.ndarray) -> np.ndarray:
        return rng.uniform(-1, 1, obs.shape[:-1] + (1,)).astype(np.float32)

    raw = evaluate_policy_grid(random_policy, spec, [spec.config()], 4, [0, 1], n_policies=2)
    random_perf = float(spec.normalize(raw).mean())
    # One intra-op thread: on a loaded 2-core machine OpenMP spin-waits can slow 2 threads
    # down by 10x; the result does not depend on the thread count.
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "metapg_gp.cli", "train", "--loss", "sac",
                           "--env", "pendulum", "--seeds", "2", "--budget", "quick"],
                          capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr
    mean = re.search(r"^\s+mean\s+([\d.]+)\s+([\d.]+)", proc.stdout, re.M)
    assert mean, proc.stdout
    assert float(mean.group(1)) > random_perf + 0.25, (proc.stdout, random_perf)


@pytest.mark.parametrize(("kwargs", "expected"), [
    ({"seeds": ["a"]}, "seeds must be"),
    ({"seeds": []}, "seeds must be"),
    ({"seeds": [-1]}, "seeds must be"),
    ({"kappa": math.nan}, "kappa"),
    ({"kappa": math.inf}, "kappa"),
    ({"kappa": -1.0}, "kappa"),
    ({"budget": "nope"}, "unknown budget"),
    ({"protocol": "nope"}, "unknown protocol"),
    ({"engine": "warp"}, "unknown engine"),
    ({"algorithm": "dqn"}, "unknown algorithm"),
    ({"graph": 42}, "a loss must be"),
])
def test_evaluate_never_raises_on_bad_arguments(kwargs: dict, expected: str) -> None:
    args = {"graph": "sac", "env": "pendulum", "seeds": [0], "budget": TINY, **kwargs}
    r = evaluate(args.pop("graph"), args.pop("env"), args.pop("seeds"), args.pop("budget"),
                 **args)
    assert r.status is Status.ERROR and expected in r.error, r.error
    assert r.objective("f_perf_adj") == failure_score(r.kappa) and not r.scores
