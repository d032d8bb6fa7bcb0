"""Shared fixtures: registry-parametrized (every primitive, every zoo loss) as in evosax."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "disable")

from metapg_gp.zoo import ZOO  # noqa: E402
from primitives.actor_critic import actor_critic_set  # noqa: E402


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "op_name" in metafunc.fixturenames:
        metafunc.parametrize("op_name", sorted(actor_critic_set().ops))
    if "zoo_name" in metafunc.fixturenames:
        metafunc.parametrize("zoo_name", list(ZOO))
