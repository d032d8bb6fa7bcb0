"""The benchmark scripts share one settings parser (``benchmarks.settings``): every script's
``--help`` works and lists its settings, settings written back as flags parse to the same
settings, and each flag is read with its field's type."""

from __future__ import annotations

import dataclasses
import importlib
import subprocess
import sys
import typing
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from benchmarks.settings import command, flags, parse_settings, pop_switch

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.stem for p in (ROOT / "benchmarks").glob("*.py")
                 if p.stem not in ("__init__", "settings"))
WITH_ARGS = [*[s for s in SCRIPTS if s != "bench_gp"], "gp.symbolic_regression"]


def _module(name: str) -> ModuleType:
    return importlib.import_module(f"benchmarks.{name}")


def _other(value: Any, field: dataclasses.Field[Any], hint: Any = None) -> Any:
    """A value of the field's type (``hint``, resolved) other than ``value``."""
    if typing.get_origin(hint) is typing.Literal:
        return next(c for c in typing.get_args(hint) if c != value)
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 3
    if isinstance(value, float):
        return value * 2 + 0.25
    if isinstance(value, tuple):
        return value[:1] if len(value) > 1 else (*value, *value)
    return f"{value}x" if field.name not in ("only", "part") else "x"


@pytest.mark.parametrize("script", SCRIPTS)
def test_help_works_and_lists_every_setting(script: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        _module(script).main(["--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    args = _module("gp.symbolic_regression" if script == "bench_gp" else script).Args
    for f in dataclasses.fields(args):
        assert f"--{f.name.replace('_', '-')}" in text, f.name


def test_help_works_as_a_script() -> None:
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_evaluate.py"),
                          "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "--train-episodes INT" in out.stdout, out.stderr


@pytest.mark.parametrize("script", WITH_ARGS)
def test_flags_parse_back_to_the_same_settings(script: str) -> None:
    cls = _module(script).Args
    default = cls()
    assert parse_settings(cls, flags(default), None) == default
    hints = typing.get_type_hints(cls)
    changed = cls(**{f.name: _other(getattr(default, f.name), f, hints[f.name])
                     for f in dataclasses.fields(cls)})
    assert parse_settings(cls, flags(changed), None) == changed
    assert all(type(getattr(changed, f.name)) is type(getattr(default, f.name))
               for f in dataclasses.fields(cls))


def test_each_flag_has_its_fields_type() -> None:
    from benchmarks.bench_evaluate import Args as Evaluate
    from benchmarks.bench_search import Args as Search
    from benchmarks.bench_trainer import Args as Trainer
    from benchmarks.walker_diagnosis import Args as Walker

    ev = parse_settings(Evaluate, ["--protocol", "train2000-eval2000", "--seeds", "2"], None)
    assert ev.protocol == "train2000-eval2000" and ev.seeds == 2
    assert parse_settings(Search, ["--minutes", "0.02", "--mix", "0.5,0.02,0.05"],
                          None).minutes == 0.02
    assert parse_settings(Trainer, ["--no-stock"], None).stock is False
    walker = parse_settings(Walker, ["--arms", "sac", "gradients", "--seeds", "3", "4"], None)
    assert walker.arms == ("sac", "gradients") and walker.seeds == (3, 4)
    with pytest.raises(SystemExit):
        parse_settings(Walker, ["--arms", "no-such-arm"], None)
    with pytest.raises(SystemExit):
        parse_settings(Evaluate, ["--seeds", "two"], None)


def test_internal_switches_and_the_command_line() -> None:
    from benchmarks.bench_trainer import Args as Trainer

    assert pop_switch(["--seeds", "2", "--worker"], "--worker") == (["--seeds", "2"], True)
    assert pop_switch(["--seeds", "2"], "--worker") == (["--seeds", "2"], False)
    line = command("bench_trainer", Trainer(seeds=2, stock=False))
    assert line.startswith("python benchmarks/bench_trainer.py --seeds 2 ")
    assert "--no-stock" in line and "--flush-denormal" in line
