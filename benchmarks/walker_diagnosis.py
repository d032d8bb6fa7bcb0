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
- ``walker_gen_now``: ``walker_gen`` with its policy's improvement term at the action drawn
  for ``s_t``, ``-min_i Q_i(s_t, ã_t)``, for the printed ``-min_i Q_i(s_t, ã_{t+1})`` (an
  ablation: is the mismatched action what stops it?).
- ``walker_gen_target``: ``walker_gen`` with its critic bootstrapping from the target critics,
  ``Q_targ_i(s_{t+1}, ã_{t+1})`` (a constant of the update), for the online ``Q_i`` (an
  ablation: is the missing target network what stops it?).
- ``walker_gen_probe``: EvolvedSAC trained with ``walker_gen`` as printed (one seed); every
  5,000 steps, on 1,024 replay transitions, what its policy loss's entropy-like term
  ``0.2 log pi / (Q_i(s_{t+1}, ã_{t+1}) - 0.1 log pi)`` does: its derivative in ``log pi``
  is ``0.2 Q_i / (Q_i - 0.1 log pi)^2``, entropy-seeking where ``Q_i > 0`` and
  entropy-collapsing where ``Q_i < 0``. Logged: the entropy, the means of ``Q_i(s_{t+1},
  ã_{t+1})`` and ``Q_i(s_t, a_t)``, the share of ``Q_i(s_{t+1}, ã_{t+1}) < 0`` and of a
  negative denominator, the policy-gradient norms of the term and of the improvement term
  ``-min_i Q_i(s_t, ã_{t+1})``, and the cosine of the term's gradient with ``grad mean log
  pi`` (negative: a descent step on the term lowers the entropy).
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
              "walker_perf_sg_min", "walker_gen", "walker_gen_sg", "walker_gen_now",
              "walker_gen_target", "gradients", "walker_gen_probe"]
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


def _flat_grad(value: Any, params: list[Any]) -> Any:
    import torch

    grads = torch.autograd.grad(value, params, allow_unused=True, retain_graph=True)
    return torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1)
                      for g, p in zip(grads, params, strict=True)])


def _cosine(x: Any, y: Any) -> float:
    import torch

    return float(torch.dot(x, y) / max(float(x.norm() * y.norm()), 1e-30))


def gradient_terms(model: Any, batch_size: int = GRADIENT_BATCH) -> dict[str, float]:
    """The two policy-gradient terms of the printed Walker performer on a replay batch."""
    import torch

    data = model.replay_buffer.sample(batch_size)
    params = [p for p in model.actor.parameters() if p.requires_grad]
    gamma = model.gamma * (1.0 - data.dones)
    a_now, _ = model.actor.action_log_prob(data.observations)
    q_now = torch.cat(model.critic(data.observations, a_now), dim=1).mean(dim=1, keepdim=True)
    g_now = _flat_grad(-q_now.mean(), params)
    a_next, _ = model.actor.action_log_prob(data.next_observations)
    q_next = torch.cat(model.critic_target(data.next_observations, a_next), dim=1)
    g_next = _flat_grad((gamma * q_next.min(dim=1, keepdim=True).values).mean(), params)
    n_now, n_next = float(g_now.norm()), float(g_next.norm())
    return {"norm_now": n_now, "norm_next": n_next, "cosine": _cosine(g_now, g_next),
            "kept": float((g_now + g_next).norm()) / max(n_now, 1e-30)}


def gen_terms(model: Any, batch_size: int = GRADIENT_BATCH) -> dict[str, float]:
    """What the printed Walker generalizer's entropy-like policy term does on a replay batch
    (the ``walker_gen_probe`` arm; the ``div`` op's epsilon as in the graph)."""
    import torch

    from primitives.actor_critic import EPS

    data = model.replay_buffer.sample(batch_size)
    params = [p for p in model.actor.parameters() if p.requires_grad]
    obs, nxt = data.observations, data.next_observations
    a_next, lp_next = model.actor.action_log_prob(nxt)
    lp = lp_next.reshape(-1, 1)
    q_next = torch.cat(model.critic(nxt, a_next), dim=1)          # Q_i(s_{t+1}, ã_{t+1})
    denominator = q_next - 0.1 * lp
    ratio = (0.2 * lp) / (denominator + EPS)
    improve = torch.cat(model.critic(obs, a_next), dim=1).min(dim=1).values
    g_ratio = _flat_grad(ratio.mean(), params)
    g_improve = _flat_grad(-improve.mean(), params)
    g_lp = _flat_grad(lp.mean(), params)
    with torch.no_grad():
        q_sa = torch.cat(model.critic(obs, data.actions), dim=1)
    lp, q_next, denominator = lp.detach(), q_next.detach(), denominator.detach()
    return {"entropy": float(-lp.mean()), "q_next_mean": float(q_next.mean()),
            "q_sa_mean": float(q_sa.mean()),
            "share_q_next_negative": float((q_next < 0).float().mean()),
            "share_denominator_negative": float((denominator < 0).float().mean()),
            "norm_ratio": float(g_ratio.norm()), "norm_improve": float(g_improve.norm()),
            "cos_ratio_log_pi": _cosine(g_ratio, g_lp)}


PROBES: dict[str, Any] = {"gradients": gradient_terms, "walker_gen_probe": gen_terms}


def run_probed(arm: str, seeds: list[int], episodes: int) -> dict[str, Any]:
    """Train EvolvedSAC with the arm's loss on one seed and log its probe (:data:`PROBES`)
    every ``GRADIENT_EVERY`` steps after learning starts."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor

    from metapg_gp.envs.registry import get_env
    from metapg_gp.train.sb3 import EvolvedSAC
    from metapg_gp.zoo import walker_gen

    spec = get_env("walker")
    hp = spec.hyperparams
    probe = PROBES[arm]
    loss = (_walker_variant(stop_target=True, min_q=False) if arm == "gradients"
            else walker_gen())
    log: list[dict[str, float]] = []

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            n = self.model.num_timesteps
            if n > hp.learning_starts and n % GRADIENT_EVERY == 0:
                log.append({"step": n, **probe(self.model)})
            return True

    env = Monitor(spec.make(seed=seeds[0]))
    model = EvolvedSAC("MlpPolicy", env, loss=loss,
                       reward_scale=hp.reward_scale, buffer_size=hp.buffer_size,
                       learning_starts=hp.learning_starts, batch_size=hp.batch_size,
                       tau=hp.tau, learning_rate=hp.learning_rate, gamma=hp.gamma,
                       seed=seeds[0], policy_kwargs={"net_arch": list(hp.hidden)})
    start, cpu0 = time.monotonic(), _cpu_s()
    model.learn(episodes * spec.episode_length, callback=Probe())
    return {"arm": arm, "seeds": seeds[:1], "episodes": episodes,
            "train_returns": [list(map(float, env.get_episode_rewards()))],
            "gradient_terms": log, "wall_s": time.monotonic() - start,
            "cpu_s": _cpu_s() - cpu0}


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
                      else walker_gen(bootstrap="constant") if arm == "walker_gen_sg"
                      else walker_gen(improve="now") if arm == "walker_gen_now"
                      else walker_gen(bootstrap="target") if arm == "walker_gen_target"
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
            series = (("norm_now", "|g_now|"), ("norm_next", "|g_next|"),
                      ("cosine", "cos(g_now, g_next)"),
                      ("share_q_next_negative", "walker_gen: share Q_i(s', ã') < 0"),
                      ("cos_ratio_log_pi", "walker_gen: cos(g_ratio, grad log pi)"))
            for key, label in series:
                if key in rows[0]:
                    grads.plot(steps, [r[key] for r in rows], label=label)
        returns = [r for r in res.get("train_returns", []) if r]
        if not returns:
            continue
        n = min(map(len, returns))
        mean = np.mean([r[:n] for r in returns], axis=0)
        name = {"gradients": "walker_perf_sg on EvolvedSAC",
                "walker_gen_probe": "walker_gen on EvolvedSAC"}.get(res["arm"], res["arm"])
        curves.plot(np.arange(1, n + 1), mean, label=f"{name} ({len(returns)} seeds)")
    curves.set(xlabel="training episode (1,000 steps)", ylabel="episode return (mean over seeds)",
               title="RWRL Walker, training config")
    curves.legend(fontsize=7)
    grads.set(xlabel="environment step", title="probed policy-loss terms")
    if grads.get_lines():  # a probed arm's series
        grads.legend(fontsize=7)
    grads.axhline(0.0, color="0.7", lw=0.8)
    return save_figure(fig, out / "walker-diagnosis.png")


def table(out: Path) -> Path:
    """``<out>/walker-diagnosis.md``: each arm's final deterministic return on the training
    config (normalized as f_perf: return / 1,000) per seed, its last training episodes, cost."""
    runs = [json.loads(p.read_text()) for p in sorted(out.glob("*.json"))]
    arms = " ".join(r["arm"] for r in runs)
    seeds = " ".join(map(str, sorted({s for r in runs for s in r["seeds"]})))
    lines = [f"Arms trained by `python benchmarks/walker_diagnosis.py --arms {arms} --episodes "
             f"50 --seeds {seeds} --out {out}`; this table by the same command with `--plot`.",
             "",
             "| arm | seeds | f_perf of the final policy, per seed | mean | training return, "
             "last 5 episodes (per seed) | CPU-s |", "|---|---|---|---|---|---|"]
    for path in sorted(out.glob("*.json")):
        res = json.loads(path.read_text())
        last = ", ".join(f"{np.mean(r[-5:]):.0f}" for r in res.get("train_returns", []) if r)
        final = res.get("final_eval_returns")
        if final is None:  # a probed arm: training curve only
            engine = "walker_perf_sg" if res["arm"] == "gradients" else "walker_gen"
            lines.append(f"| {res['arm']} ({engine} on EvolvedSAC) | "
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
        if arm in PROBES:
            res = run_probed(arm, list(a.seeds), a.episodes)
            path.write_text(json.dumps(res, indent=1))
            for row in res["gradient_terms"]:
                print(f"{arm} " + " ".join(f"{k} {v:.4g}" for k, v in row.items()), flush=True)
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
