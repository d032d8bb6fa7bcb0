"""The tests' tiny training budget: a few of Pendulum-v1's own 200-step episodes (the paper
protocol's 2,000-step episodes would be 10x the steps) with 16x16 networks, learning after 200
samples and one evaluation episode per config; enough to exercise every code path of training
and scoring, not to learn."""

from __future__ import annotations

from typing import Any

from metapg_gp.scoring.budgets import Budget

TINY_HYPERPARAMS: dict[str, Any] = {"hidden": (16, 16), "learning_starts": 200}


def tiny_budget(name: str, episodes: int = 3, **fields: Any) -> Budget:
    """A tiny Pendulum budget named ``name`` (``fields`` override Budget's other fields)."""
    return Budget(name=name, train_episodes={"pendulum": episodes}, eval_episodes=1,
                  hyperparams=dict(TINY_HYPERPARAMS),
                  protocols={"pendulum": "train200-eval200"}, **fields)
