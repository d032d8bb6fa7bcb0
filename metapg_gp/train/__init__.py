"""Training engines for loss graphs (docs/design.md "Compile and train").

- :mod:`metapg_gp.train.sb3`: ``EvolvedSAC``, stable-baselines3 SAC with a loss graph.
- :mod:`metapg_gp.train.lockstep`: ``LockstepTrainer`` / ``train_lockstep``, N seeds of one
  graph trained at once in one process on stacked parameters; its envs (N seeds x E envs,
  seeding and stepping) are :mod:`metapg_gp.train.seed_envs`.

Submodules are imported on first use (no work at import time).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "EvolvedSAC": "metapg_gp.train.sb3",
    "SB3Networks": "metapg_gp.train.sb3",
    "LockstepTrainer": "metapg_gp.train.lockstep",
    "LockstepResult": "metapg_gp.train.lockstep",
    "StackedPolicy": "metapg_gp.train.lockstep",
    "train_lockstep": "metapg_gp.train.lockstep",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'metapg_gp.train' has no attribute {name!r}")
