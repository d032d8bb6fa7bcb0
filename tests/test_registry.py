"""One registry rule: envs, budgets, presets and languages register, refuse a taken name,
overwrite on request, load plugins on a miss and word their errors alike; DEAP's own ways to
extend the typed primitive set are refused in favour of ``add_op``."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import pytest
from cli_helpers import SURROGATE

import metapg_gp
from metapg_gp.errors import ConfigError
from metapg_gp.language.kinds import Tensor
from metapg_gp.language.primitive_set import PrimitiveError
from metapg_gp.plugins import PLUGINS_VAR
from metapg_gp.registry import Registry
from metapg_gp.scoring.records import Status
from metapg_gp.search.store import RunStore


class Case(NamedTuple):
    kind: str
    registry: Registry[Any]
    register: Callable[..., Any]  # register(name, **kw): registers a value named ``name``
    get: Callable[[str], Any]
    source: str  # plugin module source registering 'from-plugin'


def _cases() -> list[Case]:
    from metapg_gp import (
        get_budget,
        get_env,
        get_language,
        get_preset,
        register_budget,
        register_env,
        register_language,
        register_preset,
    )
    from metapg_gp.envs.registry import ENV_SPECS
    from metapg_gp.language.registry import LANGUAGES
    from metapg_gp.scoring.budgets import BUDGETS
    from metapg_gp.search.presets import PRESETS

    def env(name: str, **kw: Any) -> Any:
        return register_env(dataclasses.replace(get_env("pendulum"), name=name), **kw)

    def budget(name: str, **kw: Any) -> Any:
        return register_budget(dataclasses.replace(get_budget("quick"), name=name), **kw)

    def preset(name: str, **kw: Any) -> Any:
        return register_preset(dataclasses.replace(get_preset("pendulum-quick"), name=name),
                               **kw)

    def language(name: str, **kw: Any) -> Any:
        return register_language(name, "primitives.symbolic:build_symbolic_set", **kw)

    def plugin(call: str) -> str:
        body = call.replace("NAME", "'from-plugin'")
        return f"import dataclasses\nimport metapg_gp as m\n{body}\n"

    return [
        Case("env", ENV_SPECS, env, get_env, plugin(
            "m.register_env(dataclasses.replace(m.get_env('pendulum'), name=NAME))")),
        Case("budget", BUDGETS, budget, get_budget, plugin(
            "m.register_budget(dataclasses.replace(m.get_budget('quick'), name=NAME))")),
        Case("preset", PRESETS, preset, get_preset, plugin(
            "m.register_preset(dataclasses.replace(m.get_preset('pendulum-quick'), "
            "name=NAME))")),
        Case("language", LANGUAGES, language, get_language, plugin(
            "m.register_language(NAME, 'primitives.symbolic:build_symbolic_set')")),
    ]


CASES = {c.kind: c for c in _cases()}


@pytest.fixture(params=sorted(CASES))
def case(request: pytest.FixtureRequest) -> Iterator[Case]:
    c = CASES[request.param]
    before = dict(c.registry)
    yield c
    for name in set(c.registry) - set(before):
        del c.registry[name]


def test_register_then_get(case: Case) -> None:
    value = case.register("mine")
    assert case.registry["mine"] == value
    got = case.get("mine")
    if case.kind != "language":  # a language is the set its function builds
        assert got.name == "mine"


def test_a_taken_name_is_refused_unless_overwrite(case: Case) -> None:
    case.register("mine")
    with pytest.raises(ConfigError, match=rf"^{case.kind} 'mine' is already registered "
                                          r"\(pass overwrite=True\)$"):
        case.register("mine")
    case.register("mine", overwrite=True)
    assert "mine" in case.registry


def test_unknown_and_bad_names_fail_in_one_line(case: Case) -> None:
    with pytest.raises(ConfigError) as err:
        case.get("no-such-name")
    assert str(err.value) == (f"unknown {case.kind} 'no-such-name'; expected one of: "
                              + ", ".join(sorted(case.registry)))
    with pytest.raises(ConfigError, match=rf"^{case.kind} must be a name, got int$"):
        case.get(3)  # type: ignore[arg-type]


def test_a_miss_loads_the_plugins(tmp_path: Path) -> None:
    """In a fresh interpreter: each registry, missing a name, imports METAPG_PLUGINS."""
    (tmp_path / "registry_plugin.py").write_text("\n".join(c.source for c in CASES.values()))
    code = ("import metapg_gp as m\n"
            + "".join(f"m.get_{kind}('from-plugin')\n" for kind in CASES)
            + "print('found')\n")
    env = {**os.environ, PLUGINS_VAR: "registry_plugin",
           "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 0 and "found" in proc.stdout, proc.stderr


def test_registries_are_one_class_with_paired_names() -> None:
    assert all(isinstance(c.registry, Registry) for c in CASES.values())
    for kind in CASES:
        assert callable(getattr(metapg_gp, f"register_{kind}"))
        assert callable(getattr(metapg_gp, f"get_{kind}"))


# ------------------------------------------------------------------------------ languages
def test_a_language_registers_a_module_level_function_by_its_import_path() -> None:
    from metapg_gp.language.registry import LANGUAGES, get_language, register_language
    from primitives.symbolic import build_symbolic_set

    try:
        assert register_language("by-function", build_symbolic_set) == \
            "primitives.symbolic:build_symbolic_set"
        assert tuple(get_language("by-function").ops) == tuple(build_symbolic_set().ops)
    finally:
        LANGUAGES.pop("by-function", None)


@pytest.mark.parametrize("factory", [lambda: None, "no-colon", "primitives.symbolic:"],
                         ids=["lambda", "no-colon", "no-function"])
def test_a_language_without_an_import_path_is_refused(factory: Any) -> None:
    from metapg_gp.language.registry import LANGUAGES, register_language

    with pytest.raises(ConfigError, match="language 'bad'"):
        register_language("bad", factory)
    assert "bad" not in LANGUAGES


def test_a_language_whose_path_does_not_import_fails_in_one_line() -> None:
    from metapg_gp.language.registry import LANGUAGES, get_language, register_language

    try:
        register_language("missing", "no_such_module_anywhere:build")
        with pytest.raises(ConfigError, match="language 'missing': cannot import"):
            get_language("missing")
    finally:
        LANGUAGES.pop("missing", None)


# ------------------------------------------------------------------------- primitive set
@pytest.mark.parametrize("call", [
    lambda p: p.addPrimitive(abs, [Tensor], Tensor, name="abs2"),
    lambda p: p.addTerminal(1.0, Tensor, name="one"),
    lambda p: p.addEphemeralConstant("c", lambda: 1.0, Tensor),
    lambda p: p.addADF(p),
], ids=["addPrimitive", "addTerminal", "addEphemeralConstant", "addADF"])
def test_deaps_unchecked_extensions_are_refused_naming_add_op(call: Any) -> None:
    from primitives.symbolic import build_symbolic_set

    pset = build_symbolic_set()
    before = (dict(pset.ops), pset.prims_count, pset.terms_count)
    with pytest.raises(PrimitiveError, match=r"add_op\(name, in_kinds, out_kind, fn"):
        call(pset)
    assert (dict(pset.ops), pset.prims_count, pset.terms_count) == before


def test_add_op_still_declares_through_deap() -> None:
    from primitives.symbolic import build_symbolic_set

    pset = build_symbolic_set()
    n = pset.prims_count
    pset.add_op("neg", [Tensor], Tensor, lambda x: -x, shape=lambda s: s, sympy=lambda x: -x)
    assert pset.prims_count == n + 1 and "neg" in pset.mapping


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
