"""The public surface: every name of ``metapg_gp.__all__`` imports, ``import metapg_gp`` alone
imports nothing heavy, and no module imports another module's private name."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import metapg_gp

ROOT = Path(__file__).resolve().parents[1]
NEEDED = {"get_loss", "evaluate", "formulas", "LossGraph", "EvolvedSAC", "Evolution",
          "EvolutionConfig", "TypedPrimitiveSet", "Registry", "register_env", "get_env",
          "register_budget", "get_budget", "register_preset", "get_preset",
          "register_language", "get_language"}


@pytest.mark.parametrize("name", metapg_gp.__all__)
def test_every_exported_name_imports(name: str) -> None:
    namespace: dict[str, object] = {}
    exec(f"from metapg_gp import {name}", namespace)
    assert namespace[name] is getattr(metapg_gp, name)


def test_what_a_user_needs_is_exported() -> None:
    assert NEEDED <= set(metapg_gp.__all__), NEEDED - set(metapg_gp.__all__)
    assert set(metapg_gp.__all__) <= set(dir(metapg_gp))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        metapg_gp.nope  # noqa: B018


def test_importing_the_package_is_cheap() -> None:
    code = ("import sys, metapg_gp\n"
            "heavy = {'torch', 'sympy', 'deap', 'stable_baselines3', 'gymnasium', 'numpy'}\n"
            "print(sorted(heavy & set(sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    assert out.strip() == "[]"


def _private_imports(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            found += [f"line {node.lineno}: from {node.module} import {a.name}"
                      for a in node.names if a.name.startswith("_")
                      and not a.name.startswith("__")]
    return found


SOURCES = [p for d in ("metapg_gp", "primitives", "benchmarks", "tests", "docs")
           for p in sorted((ROOT / d).rglob("*.py"))]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_name_is_imported_across_modules(path: Path) -> None:
    assert not _private_imports(path)
