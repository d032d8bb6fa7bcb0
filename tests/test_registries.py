"""Registries: user envs and presets, registered in a script or through METAPG_PLUGINS so
that every worker process knows them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from cli_helpers import SURROGATE

from metapg_gp.errors import ConfigError
from metapg_gp.scoring.records import Status
from metapg_gp.search.store import RunStore


def test_register_env_and_preset(tmp_path: Path) -> None:
    from dataclasses import replace

    from metapg_gp.envs import ENV_SPECS, get_env, register_env
    from metapg_gp.search.presets import PRESETS, Preset, get_preset, register_preset

    heavy = replace(get_env("pendulum"), name="heavy-pendulum",
                    train_config={"mass": 2.0, "length": 1.0})
    try:
        register_env(heavy)
        assert get_env("heavy-pendulum").make(seed=0).unwrapped.m == 2.0
        with pytest.raises(ConfigError, match="already registered"):
            register_env(heavy)
        register_preset(Preset(name="heavy-quick", env="heavy-pendulum", population=4,
                               generations=1, max_evaluations=None, seeds=2, budget="quick"))
        assert get_preset("heavy-quick").config().env == "heavy-pendulum"
    finally:
        ENV_SPECS.pop("heavy-pendulum", None)
        PRESETS.pop("heavy-quick", None)


def test_plugins_register_in_every_process(tmp_path: Path) -> None:
    """A preset and an env registered by a METAPG_PLUGINS module: the driver knows the
    preset, and the spawned workers of the process backend know the env."""
    (tmp_path / "my_plugin.py").write_text(
        "from dataclasses import replace\n"
        "from metapg_gp.envs import get_env, register_env\n"
        "from metapg_gp.search.presets import Preset, register_preset\n"
        "register_env(replace(get_env('pendulum'), name='plugin-pendulum'))\n"
        "register_preset(Preset(name='plugin-quick', env='plugin-pendulum', population=3, "
        "generations=1, max_evaluations=None, seeds=2, budget='quick'))\n")
    env = {**os.environ, "METAPG_PLUGINS": "my_plugin",
           "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run([sys.executable, "-m", "metapg_gp.cli", "evolve", "--preset",
                           "plugin-quick", "--run-dir", str(tmp_path / "r"), "--quiet",
                           "--backend", "process", "--workers", "1", *SURROGATE],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    with RunStore.open(tmp_path / "r") as store:
        assert store.config["preset"] == "plugin-quick"
        records = [e.record for e in store.evaluations()]
    assert records and all(r.env == "plugin-pendulum" for r in records)
    assert not any(r.status is Status.ERROR for r in records), [r.error for r in records]
