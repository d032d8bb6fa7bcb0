"""Benchmark: one paper-budget Pendulum evaluation of the SAC graph, lockstep vs SB3.

# what is measured
Wall time of ``metapg_gp.scoring.evaluate.evaluate("sac", "pendulum", seeds=0..9,
budget="paper", hurdle=False, protocol=P)`` with ``P = --protocol`` (default
``train200-eval200``, Pendulum-v1's 200-step episodes, as the first figures;
the paper protocol, ``train2000-eval2000``, is ten times the steps): 10 seeds trained in
lockstep for the paper's 100 episodes (20,000 steps, learning from 10,000 samples, 256x256,
batch 64), then deterministic evaluation of every seed on the training config plus the 12 + 12
generalization grid, 20 episodes each. Against it, the same work done the ordinary way:
``stable_baselines3.SAC`` (ent_coef=1, reward scale applied by a wrapper) trained on ONE seed,
then evaluated with ``model.predict`` episode by episode on the same 25 configs x 20 episodes;
that one-seed time is multiplied by 10 (seeds are independent and SB3 trains them one after the
other). Both run in this process, one after the other.

Run:  python benchmarks/bench_evaluate.py            (about 3-4 minutes on 2 cores)
      python benchmarks/bench_evaluate.py --episodes 2 --train-episodes 55   (a quick look)
"""

from __future__ import annotations

import dataclasses
import time
from typing import SupportsFloat

import gymnasium as gym
import torch

from benchmarks.settings import command, parse_settings
from metapg_gp.envs import get_env
from metapg_gp.scoring.budgets import get_budget
from metapg_gp.scoring.evaluate import evaluate


@dataclasses.dataclass
class Args:
    """Benchmark settings."""

    seeds: int = 10
    """seeds trained in lockstep (SB3's one-seed time is multiplied by it)"""
    episodes: int = 20
    """evaluation episodes per config"""
    train_episodes: int = 100
    """training episodes (the paper's Pendulum budget)"""
    threads: int = 2
    """torch threads (both engines)"""
    protocol: str = "train200-eval200"
    """episode-length protocol; both engines use its episode lengths"""


class _ScaleReward(gym.RewardWrapper):
    def __init__(self, env: gym.Env, scale: float) -> None:
        super().__init__(env)
        self.scale = scale

    def reward(self, reward: SupportsFloat) -> float:
        return self.scale * float(reward)


def _sb3_one_seed(args: Args) -> tuple[float, float]:
    """SB3 SAC on seed 0, then sequential grid evaluation; returns (seconds, f_perf)."""
    from stable_baselines3 import SAC

    from metapg_gp.train.sb3 import null_logger

    spec = get_env("pendulum", protocol=args.protocol)
    hp = get_budget("paper").hp(spec)
    start = time.perf_counter()
    env = _ScaleReward(spec.make(seed=0), hp.reward_scale)
    model = SAC("MlpPolicy", env, ent_coef=1.0, learning_rate=hp.learning_rate,
                buffer_size=hp.buffer_size, learning_starts=hp.learning_starts,
                batch_size=hp.batch_size, tau=hp.tau, gamma=hp.gamma, train_freq=1,
                gradient_steps=hp.gradient_steps, seed=0,
                policy_kwargs={"net_arch": list(hp.hidden)})
    null_logger(model)
    model.learn(args.train_episodes * spec.episode_length)
    configs = [spec.config()] + [c for _, _, c in spec.grid_configs()]
    perf = []
    for k, cfg in enumerate(configs):
        eval_env = spec.make(cfg)
        for e in range(args.episodes):
            obs, _ = eval_env.reset(seed=1000 * k + e)
            total, done = 0.0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, r, term, trunc, _ = eval_env.step(action)
                total += float(r)
                done = term or trunc
            if k == 0:
                perf.append(total)
    return time.perf_counter() - start, float(spec.normalize(perf).mean())


def run_benchmark(args: Args) -> dict[str, float]:
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        return _run(args)
    finally:
        torch.set_num_threads(prev_threads)


def _run(args: Args) -> dict[str, float]:
    budget = dataclasses.replace(get_budget("paper"), eval_episodes=args.episodes,
                                 train_episodes={"pendulum": args.train_episodes},
                                 cpu_s_per_seed_step=None)
    start = time.perf_counter()
    result = evaluate("sac", "pendulum", range(args.seeds), budget, hurdle=False,
                      threads=args.threads, protocol=args.protocol)
    ours = time.perf_counter() - start
    if result.status.failed:
        raise SystemExit(f"evaluation failed: {result.status.value}: {result.error}")
    sb3_one, sb3_perf = _sb3_one_seed(args)
    sb3 = sb3_one * args.seeds
    return {"lockstep_s": ours, "sb3_one_seed_s": sb3_one, "sb3_scaled_s": sb3,
            "speedup": sb3 / ours, "f_perf": result.scores["f_perf"],
            "f_gen": result.scores["f_gen"], "sb3_f_perf_seed0": sb3_perf,
            "train_s": result.extra["train_wall_time_s"]}


def main(argv: list[str] | None = None) -> None:
    args = parse_settings(Args, argv, __doc__)
    out = run_benchmark(args)
    print(f"Pendulum, SAC graph, paper budget ({args.train_episodes} training episodes), "
          f"{args.seeds} seeds, 25 configs x {args.episodes} evaluation episodes, "
          f"{args.threads} threads, protocol {args.protocol}")
    print(f"{'engine':<34} {'seconds':>9}")
    print(f"{'metapg evaluate (lockstep)':<34} {out['lockstep_s']:>9.1f}"
          f"   (training {out['train_s']:.1f} s; f_perf {out['f_perf']:.3f}, "
          f"f_gen {out['f_gen']:.3f})")
    print(f"{'SB3 SAC, 1 seed':<34} {out['sb3_one_seed_s']:>9.1f}"
          f"   (f_perf seed 0: {out['sb3_f_perf_seed0']:.3f})")
    print(f"{'SB3 SAC, x' + str(args.seeds) + ' seeds (scaled)':<34} {out['sb3_scaled_s']:>9.1f}")
    print(f"speed-up: {out['speedup']:.1f}x   (targets: <= 90 s and >= 10x)")
    print(f"command: {command('bench_evaluate', args)}")


if __name__ == "__main__":
    main()
