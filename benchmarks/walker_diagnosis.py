"""Why does the paper's Walker performer not learn here? Learning curves of named arms.

Run: ``python benchmarks/walker_diagnosis.py --arms sb3-sac walker_perf walker_perf_sg
--episodes 50 --seeds 0 1 --out docs/results/walker-diagnosis/arms``. Each arm trains on RWRL
Walker's training config (thigh length 0.225, 1,000-step episodes, the paper's Walker table:
batch 128, lr 3e-4, 10,000 samples before learning, 256x256, reward scale 5 unless the arm
says otherwise) and writes ``<out>/<arm>.json``: the training returns of every episode per
seed (stochastic policy, unscaled rewards), the deterministic return of the final policy on
the training config (``eval_episodes`` per seed), the entropy / actor-gradient-norm log where
the engine keeps one, CPU and wall seconds. An arm whose file exists is skipped, so a killed
run resumes arm by arm.

# the arms
- ``sb3-sac``: stable-baselines3's own SAC, learned entropy coefficient, the paper's table.
- ``sb3-sac-rs1``: the same with reward scale 1 (SB3's and most SAC papers' setting).
- ``sac``: the warm start (alpha = 1, reward scale 5) on the lockstep trainer.
- ``walker_perf``: the zoo's loss, as printed in the paper (lockstep).
- ``walker_perf_sb3``: the same loss on the EvolvedSAC engine (engine agreement).
- ``walker_perf_sg``: the printed loss with the bootstrapped target ``y`` of the policy loss
  behind a stop-gradient: the policy's gradient is then ``-grad Q(s_t, ã_t)`` only, not also
  ``+gamma grad min_i Q_targ_i(s_{t+1}, ã_{t+1})``.
- ``walker_perf_sg_min``: as ``walker_perf_sg`` with ``min_i Q_i(s_t, ã_t)`` for the
  unindexed ``Q(s_t, ã_t)`` (the zoo reads it as the mean over the two critics).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ARMS = ("sb3-sac", "sb3-sac-rs1", "sac", "walker_perf", "walker_perf_sb3", "walker_perf_sg",
        "walker_perf_sg_min")


def _walker_variant(stop_target: bool, min_q: bool) -> Any:
    """The paper's Walker performer with the two readings this diagnosis varies."""
    from metapg_gp.zoo import GraphBuilder

    b = GraphBuilder()
    d = b.op("dist", b.policy, b.s)
    at = b.op("sample", d)
    an = b.op("sample", b.op("dist", b.policy, b.s_next))
    qsa = b.op("q", b.critic, b.s, b.a)
    tq = b.op("min_last", b.op("q", b.target_critic, b.s_next, an))
    y = b.op("add2", b.r, b.op("mul2", b.gamma,
                               b.op("sub", tq, b.op("atan", b.op("div", b.gamma, qsa)))))
    q_pi = b.op("q", b.critic, b.s, at)
    if min_q:
        q_pi = b.op("min_last", q_pi)
    pol = b.op("sub", b.op("stop_gradient", y) if stop_target else y, q_pi)
    return b.build(pol, b.op("sqdiff", y, qsa), name="walker_perf_variant")


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run_arm(arm: str, seeds: list[int], episodes: int, eval_episodes: int) -> dict[str, Any]:
    """Train ``arm`` on Walker's training config and return its curves and final returns."""
    from metapg_gp.envs.grid import evaluate_policy_grid
    from metapg_gp.envs.registry import get_env_spec
    from metapg_gp.train.baselines import train_sb3
    from metapg_gp.train.lockstep import train_lockstep

    spec = get_env_spec("walker")
    hp = spec.hyperparams
    total = episodes * spec.episode_length
    start, cpu0 = time.monotonic(), _cpu_s()
    run: Any
    if arm.startswith("sb3-sac"):
        run = train_sb3("sb3-sac", spec, seeds, episodes,
                        hp.with_(reward_scale=1.0) if arm == "sb3-sac-rs1" else hp)
    elif arm == "walker_perf_sb3":
        run = train_sb3("evolved-sac", spec, seeds, episodes, hp, graph="walker_perf")
    else:
        graph: Any = arm if arm in ("sac", "walker_perf") else _walker_variant(
            stop_target=True, min_q=arm.endswith("_min"))
        run = train_lockstep(graph, lambda s: spec.make(seed=s), seeds, hp, total_steps=total)
    train_wall = time.monotonic() - start
    raw = evaluate_policy_grid(run.policy, spec, [spec.config()], eval_episodes, seeds,
                               n_policies=len(seeds))
    diag = getattr(run, "diagnostics", {}) or {}
    return {
        "arm": arm, "seeds": seeds, "episodes": episodes, "episode_length": spec.episode_length,
        "hyperparams": (hp.with_(reward_scale=1.0) if arm == "sb3-sac-rs1" else hp).to_dict(),
        "status": [str(s) for s in run.status],
        "train_returns": [list(map(float, r)) for r in run.episode_returns],
        "final_eval_returns": raw[:, 0, :].tolist(),
        "final_eval_mean": float(np.mean(raw[:, 0, :])),
        "diagnostics": {k: v for k, v in diag.items()},
        "train_wall_s": train_wall, "wall_s": time.monotonic() - start,
        "cpu_s": _cpu_s() - cpu0,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--eval-episodes", type=int, default=3)
    p.add_argument("--out", default="runs/walker-diagnosis")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print("command: python benchmarks/walker_diagnosis.py " + " ".join(sys.argv[1:]), flush=True)
    for arm in a.arms:
        path = out / f"{arm}.json"
        if path.exists():
            print(f"{arm}: done already ({path})", flush=True)
            continue
        res = run_arm(arm, list(a.seeds), a.episodes, a.eval_episodes)
        path.write_text(json.dumps(res, indent=1))
        last = [np.mean(r[-5:]) if r else float("nan") for r in res["train_returns"]]
        print(f"{arm}: final deterministic return {res['final_eval_mean']:.1f} "
              f"(per seed {[round(float(np.mean(r)), 1) for r in res['final_eval_returns']]}), "
              f"last-5 training return {[round(float(x), 1) for x in last]}, "
              f"{res['wall_s']:.0f} s wall", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
