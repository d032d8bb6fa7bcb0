"""The floor a protocol puts under every score: f_perf and f_gen (Eq. 1-2) of a policy that
always acts 0 (the zero torque, the middle of the action range), on an env's perturbation
grid under one episode-length protocol (``metapg reproduce protocol``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def do_nothing_scores(env: str, protocol: str, seeds: Sequence[int],
                      episodes: int) -> dict[str, float]:
    """f_perf and f_gen of the do-nothing policy, means over seeds.

    Args:
        env: Env name.
        protocol: Episode-length protocol.
        seeds: Episode seeds, one policy each.
        episodes: Evaluation episodes per configuration.
    """
    from metapg_gp.envs import get_env
    from metapg_gp.envs.grid import evaluate_policy_grid
    from metapg_gp.scoring import fitness

    spec = get_env(env, protocol=protocol)
    grid = spec.grid_configs()
    configs = [spec.config()] + [cfg for _, _, cfg in grid]
    act_dim = int(np.prod(spec.make(seed=0).action_space.shape or (1,)))

    def zero(obs: np.ndarray) -> np.ndarray:
        return np.zeros(obs.shape[:-1] + (act_dim,), dtype=np.float32)

    norm = spec.normalize(evaluate_policy_grid(zero, spec, configs, episodes, list(seeds),
                                               n_policies=len(seeds), max_batch=2048))
    by_param: dict[str, list[int]] = {}
    for k, (param, _, _) in enumerate(grid, start=1):
        by_param.setdefault(param, []).append(k)
    gen = fitness.f_gen({p: norm[:, idx] for p, idx in by_param.items()})
    return {"f_perf": float(fitness.f_perf(norm[:, 0]).mean()), "f_gen": float(gen.mean())}
