"""Shared fixtures: registry-parametrized (every primitive, every zoo loss) as in evosax."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "disable")
# one OpenMP thread per test process (and the subprocesses it starts), as the library's entry
# points train: xdist runs one process per core, and torch's default of one thread per core
# made the OpenMP workers of two processes spin against each other (10x slower updates)
os.environ.setdefault("OMP_NUM_THREADS", "1")

from metapg_gp.zoo import ZOO  # noqa: E402
from primitives.actor_critic import actor_critic_set  # noqa: E402


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "op_name" in metafunc.fixturenames:
        metafunc.parametrize("op_name", sorted(actor_critic_set().ops))
    if "zoo_name" in metafunc.fixturenames:
        metafunc.parametrize("zoo_name", list(ZOO))
