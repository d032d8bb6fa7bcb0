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
- ``walker_perf``: the zoo's loss, as printed in the paper (lockstep). Since target critic
  values are constants of the update (commit 2d9edd7) it trains as ``walker_perf_sg`` does
  (same gradients, same fingerprint); the committed ``walker_perf.json`` was run before that,
  with the gradient through ``Q_targ`` (commit 6110694).
- ``walker_perf_sb3``: the same loss on the EvolvedSAC engine (engine agreement).
- ``walker_perf_sg``: the printed loss with the bootstrapped target ``y`` of the policy loss
  behind a stop-gradient: the policy's gradient is then ``-grad Q(s_t, ã_t)`` only, not also
  ``+gamma grad min_i Q_targ_i(s_{t+1}, ã_{t+1})``.
- ``walker_perf_sg_min``: as ``walker_perf_sg`` with ``min_i Q_i(s_t, ã_t)`` for the
  unindexed ``Q(s_t, ã_t)`` (the zoo reads it as the mean over the two critics).
- ``walker_gen``: the paper's Walker generalizer (App. E.1) as the zoo encodes it; its
  critic target bootstraps from the *online* critic, ``r + gamma (Q_i(s_{t+1}, ã_{t+1}) -
  0.1 log pi(ã_{t+1}|s_{t+1}))``, whose value carries gradient into the critic (a residual
  gradient; only target-critic values are constants here).
- ``walker_gen_sg``: the same with that bootstrapped value behind a stop-gradient in the
  critic loss (the semi-gradient TD update every SAC implementation makes); the policy loss
  unchanged. If it learns where ``walker_gen`` does not, the paper's implementation most
  likely treated the whole TD target as a constant.
- ``gradients``: EvolvedSAC trained with ``walker_perf_sg`` (one seed); every 5,000 steps,
  on 1,024 replay transitions, the two policy-gradient terms of the printed loss are
  measured apart: ``g_now = grad_theta -mean_i Q_i(s_t, ã_t)`` and ``g_next = grad_theta
  gamma min_i Q_targ_i(s_{t+1}, ã_{t+1})`` (gamma with the done mask, as the graph's input):
  their norms, their cosine and ``|g_now + g_next| / |g_now|``, the fraction of the policy
  signal the printed loss keeps.
"""

from __future__ import annotations

import dataclasses
import json
import resource
import sys
import time
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from benchmarks.settings import command, parse_settings

Arm = Literal["sb3-sac", "sb3-sac-rs1", "sac", "walker_perf", "walker_perf_sb3", "walker_perf_sg",
              "walker_perf_sg_min", "walker_gen", "walker_gen_sg", "gradients"]
ARMS: tuple[Arm, ...] = get_args(Arm)
GRADIENT_EVERY = 5000
GRADIENT_BATCH = 1024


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


def gradient_terms(model: Any, batch_size: int = GRADIENT_BATCH) -> dict[str, float]:
    """The two policy-gradient terms of the printed Walker performer on a replay batch."""
    import torch

    data = model.replay_buffer.sample(batch_size)
    params = [p for p in model.actor.parameters() if p.requires_grad]
    gamma = model.gamma * (1.0 - data.dones)

    def flat_grad(value: torch.Tensor) -> torch.Tensor:
        grads = torch.autograd.grad(value, params, allow_unused=True)
        return torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1)
                          for g, p in zip(grads, params, strict=True)])

    a_now, _ = model.actor.action_log_prob(data.observations)
    q_now = torch.cat(model.critic(data.observations, a_now), dim=1).mean(dim=1, keepdim=True)
    g_now = flat_grad(-q_now.mean())
    a_next, _ = model.actor.action_log_prob(data.next_observations)
    q_next = torch.cat(model.critic_target(data.next_observations, a_next), dim=1)
    g_next = flat_grad((gamma * q_next.min(dim=1, keepdim=True).values).mean())
    n_now, n_next = float(g_now.norm()), float(g_next.norm())
    return {"norm_now": n_now, "norm_next": n_next,
            "cosine": float(torch.dot(g_now, g_next) / max(n_now * n_next, 1e-30)),
            "kept": float((g_now + g_next).norm()) / max(n_now, 1e-30)}


def run_gradients(seeds: list[int], episodes: int) -> dict[str, Any]:
    """Train EvolvedSAC with ``walker_perf_sg`` and log :func:`gradient_terms` as it learns."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor

    from metapg_gp.envs.registry import get_env
    from metapg_gp.train.sb3 import EvolvedSAC

    spec = get_env("walker")
    hp = spec.hyperparams
    log: list[dict[str, float]] = []

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            n = self.model.num_timesteps
            if n > hp.learning_starts and n % GRADIENT_EVERY == 0:
                log.append({"step": n, **gradient_terms(self.model)})
            return True

    env = Monitor(spec.make(seed=seeds[0]))
    model = EvolvedSAC("MlpPolicy", env, loss=_walker_variant(stop_target=True, min_q=False),
                       reward_scale=hp.reward_scale, buffer_size=hp.buffer_size,
                       learning_starts=hp.learning_starts, batch_size=hp.batch_size,
                       tau=hp.tau, learning_rate=hp.learning_rate, gamma=hp.gamma,
                       seed=seeds[0], policy_kwargs={"net_arch": list(hp.hidden)})
    start = time.monotonic()
    model.learn(episodes * spec.episode_length, callback=Probe())
    return {"arm": "gradients", "seeds": seeds[:1], "episodes": episodes,
            "train_returns": [list(map(float, env.get_episode_rewards()))],
            "gradient_terms": log, "wall_s": time.monotonic() - start}


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run_arm(arm: str, seeds: list[int], episodes: int, eval_episodes: int) -> dict[str, Any]:
    """Train ``arm`` on Walker's training config and return its curves and final returns."""
    from metapg_gp.envs.grid import evaluate_policy_grid
    from metapg_gp.envs.registry import get_env
    from metapg_gp.train.baselines import train_sb3
    from metapg_gp.train.lockstep import train_lockstep
    from metapg_gp.zoo import walker_gen

    spec = get_env("walker")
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
        graph: Any = (arm if arm in ("sac", "walker_perf", "walker_gen")
                      else walker_gen(constant_bootstrap=True) if arm == "walker_gen_sg"
                      else _walker_variant(stop_target=True, min_q=arm.endswith("_min")))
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


@dataclasses.dataclass
class Args:
    """Diagnosis settings."""

    arms: tuple[Arm, ...] = ARMS
    """arms to run, in order (see the module docstring)"""
    seeds: tuple[int, ...] = (0, 1)
    """training seeds of every arm"""
    episodes: int = 50
    """training episodes of 1,000 steps"""
    eval_episodes: int = 3
    """deterministic evaluation episodes per seed of the final policy"""
    out: str = "runs/walker-diagnosis"
    """folder of the arms' JSON files (an arm whose file exists is skipped)"""
    plot: bool = False
    """only draw <out>/walker-diagnosis.png and write <out>/walker-diagnosis.md from the arms'
    files there"""


def plot(out: Path) -> Path:
    """Training curves of every arm in ``out`` and the gradient terms, as one figure."""
    from metapg_gp.reports.plots import new_figure, save_figure

    fig = new_figure(2)
    curves, grads = fig.subplots(1, 2)
    for path in sorted(out.glob("*.json")):
        res = json.loads(path.read_text())
        if res.get("gradient_terms"):
            rows = res["gradient_terms"]
            steps = [r["step"] for r in rows]
            grads.plot(steps, [r["norm_now"] for r in rows], label="|g_now|")
            grads.plot(steps, [r["norm_next"] for r in rows], label="|g_next|")
            grads.plot(steps, [r["cosine"] for r in rows], label="cos(g_now, g_next)")
        returns = [r for r in res.get("train_returns", []) if r]
        if not returns:
            continue
        n = min(map(len, returns))
        mean = np.mean([r[:n] for r in returns], axis=0)
        name = "walker_perf_sg on EvolvedSAC" if res["arm"] == "gradients" else res["arm"]
        curves.plot(np.arange(1, n + 1), mean, label=f"{name} ({len(returns)} seeds)")
    curves.set(xlabel="training episode (1,000 steps)", ylabel="episode return (mean over seeds)",
               title="RWRL Walker, training config")
    curves.legend(fontsize=7)
    grads.set(xlabel="environment step", title="printed policy loss: its two gradient terms")
    grads.axhline(0.0, color="0.7", lw=0.8)
    grads.legend(fontsize=7)
    return save_figure(fig, out / "walker-diagnosis.png")


def table(out: Path) -> Path:
    """``<out>/walker-diagnosis.md``: each arm's final deterministic return on the training
    config (normalized as f_perf: return / 1,000) per seed, its last training episodes, cost."""
    arms = " ".join(sorted(json.loads(p.read_text())["arm"] for p in out.glob("*.json")))
    lines = [f"Arms trained by `python benchmarks/walker_diagnosis.py --arms {arms} --episodes "
             f"50 --seeds 0 1 --out {out}`; this table by the same command with `--plot`.", "",
             "| arm | seeds | f_perf of the final policy, per seed | mean | training return, "
             "last 5 episodes (per seed) | CPU-s |", "|---|---|---|---|---|---|"]
    for path in sorted(out.glob("*.json")):
        res = json.loads(path.read_text())
        last = ", ".join(f"{np.mean(r[-5:]):.0f}" for r in res.get("train_returns", []) if r)
        final = res.get("final_eval_returns")
        if final is None:  # the gradients arm: training curve only
            lines.append(f"| {res['arm']} (walker_perf_sg on EvolvedSAC) | "
                         f"{', '.join(map(str, res['seeds']))} | - | - | {last} | - |")
            continue
        per_seed = [float(np.mean(r)) / 1000.0 for r in final]
        lines.append(f"| {res['arm']} | {', '.join(map(str, res['seeds']))} | "
                     f"{', '.join(f'{x:.3f}' for x in per_seed)} | {np.mean(per_seed):.3f} | "
                     f"{last} | {res['cpu_s']:.0f} |")
    path = out / "walker-diagnosis.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    a = parse_settings(Args, argv, __doc__)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"command: {command('walker_diagnosis', a)}", flush=True)
    if a.plot:
        print(f"wrote {plot(out)} and {table(out)}")
        return 0
    for arm in a.arms:
        path = out / f"{arm}.json"
        if path.exists():
            print(f"{arm}: done already ({path})", flush=True)
            continue
        if arm == "gradients":
            res = run_gradients(list(a.seeds), a.episodes)
            path.write_text(json.dumps(res, indent=1))
            for row in res["gradient_terms"]:
                print(f"gradients step {row['step']}: |g_now| {row['norm_now']:.3g} |g_next| "
                      f"{row['norm_next']:.3g} cosine {row['cosine']:.3f} kept "
                      f"{row['kept']:.3f}", flush=True)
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
