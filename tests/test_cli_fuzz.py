"""The command line under bad input (the reproducibility issue, item 4): for every ``metapg``
command, arguments of the wrong type, unknown options and commands (hypothesis), and out-of-range
numbers and unknown names for each of its options, exit with code 2 and one line on stderr,
never a traceback, and write nothing. (The ``bench`` commands forward to the benchmark scripts,
whose parser, tyro, prints its own usage message; they are checked for exit 2 without a
traceback.)"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
import typer.main
from cli_helpers import SURROGATE
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from metapg_gp.cli import app

runner = CliRunner()
ROOT = typer.main.get_command(app)


def _leaves(cmd: object = ROOT, path: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
    subs = getattr(cmd, "commands", None)
    if subs:
        for name, sub in subs.items():
            yield from _leaves(sub, (*path, name))
    else:
        yield path


COMMANDS = [p for p in _leaves() if p[0] != "bench"]
BENCH = [p for p in _leaves() if p[0] == "bench"]
RUN_ARGUMENT = {"show", "resume", "validate", "test", "merge", "upgrade", "plot"}
NAMES = {"env", "loss", "budget", "preset", "protocol", "engine", "algorithm", "backend",
         "schedule", "mutation", "selection", "fidelity", "member", "rows", "sampler",
         "objectives", "warm_start", "language", "evaluator", "task", "baselines"}


def _command(path: tuple[str, ...]) -> object:
    cmd: object = ROOT
    for name in path:
        cmd = cmd.commands[name]  # type: ignore[attr-defined]
    return cmd


def _options(path: tuple[str, ...]) -> list[tuple[str, type, bool]]:
    """``(flag, annotation, is_flag)`` of each option of a command."""
    out = []
    for p in _command(path).params:  # type: ignore[attr-defined]
        if p.param_type_name == "option" and not p.hidden:
            ann = getattr(p.type_descriptor, "annotation", str)
            out.append((p.opts[0], ann, bool(p.is_flag)))
    return out


def _files(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


def _one_line(result: object) -> None:
    assert result.exit_code == 2, (result.exit_code, result.output)  # type: ignore[attr-defined]
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        result.exception  # type: ignore[attr-defined]
    lines = result.stderr.strip().splitlines()  # type: ignore[attr-defined]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small finished run (the surrogate evaluator), copied by the tests that need one."""
    d = tmp_path_factory.mktemp("fuzz") / "run"
    r = runner.invoke(app, ["evolve", "--run-dir", str(d), "--backend", "serial", "--quiet",
                            "--generations", "1", "--population", "4", *SURROGATE])
    assert r.exit_code == 0, r.output
    return d


def _args(path: tuple[str, ...], where: Path, run_dir: Path) -> list[str]:
    """The command's path and its positional argument (a copy of the small run)."""
    if path[-1] in RUN_ARGUMENT:
        copy = where / "run"
        shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns("*.lock"))
        return [*path, str(copy)]
    return list(path)


JUNK = st.sampled_from(["x", "", "1.5e", "--", "é", "nan?", "-", "1,2,x", "0x1G"])


@settings(max_examples=120, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_wrong_types_and_unknown_options_are_one_line(tmp_path: Path, run_dir: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      data: st.DataObject) -> None:
    path = data.draw(st.sampled_from(COMMANDS))
    where = tmp_path / f"c{len(list(tmp_path.iterdir()))}"
    where.mkdir()
    base = _args(path, where, run_dir)
    numeric = [(f, a) for f, a, is_flag in _options(path) if a in (int, float) and not is_flag]
    kinds = ["unknown option", "unknown command"] + (["wrong type"] if numeric else [])
    kind = data.draw(st.sampled_from(kinds))
    if kind == "wrong type":
        flag, _ = data.draw(st.sampled_from(numeric))
        bad = [flag, data.draw(JUNK)]
    elif kind == "unknown option":
        bad = [data.draw(st.sampled_from(["--no-such-option", "--seedz", "-q", "--x=1"]))]
    else:
        base, bad = [*path[:-1], data.draw(st.sampled_from(["nosuch", "evolv", "Show"]))], []
    monkeypatch.chdir(where)
    before = _files(where)
    _one_line(runner.invoke(app, [*base, *bad]))
    assert _files(where) == before


def _semantic_cases() -> Iterator[tuple[tuple[str, ...], str, str]]:
    for path in COMMANDS:
        for flag, ann, is_flag in _options(path):
            name = flag.lstrip("-").replace("-", "_")
            if is_flag:
                continue
            if ann is int:
                yield path, flag, "-5"
            elif ann is float:
                yield path, flag, "-1"
                yield path, flag, "nan"
            elif name in NAMES:
                yield path, flag, "no-such-name"


CHEAP = {"--backend": "serial", "--evaluator": SURROGATE[1], "--generations": "0",
         "--population": "2", "--trials": "1", "--seeds": "1"}
"""Settings that keep a command cheap when the value under test happens to be accepted."""


@pytest.mark.parametrize(("path", "flag", "value"), list(_semantic_cases()),
                         ids=lambda x: " ".join(x) if isinstance(x, tuple) else str(x))
def test_out_of_range_numbers_and_unknown_names_are_one_line(
        tmp_path: Path, run_dir: Path, monkeypatch: pytest.MonkeyPatch,
        path: tuple[str, ...], flag: str, value: str) -> None:
    import metapg_gp.scoring.evaluate as evaluate_module
    from metapg_gp.search.tasks import load_evaluator

    def trained(*args: object, **kw: object) -> object:
        raise AssertionError(f"{' '.join(path)} {flag} {value} started training")

    # nothing here may train: the real evaluator fails the test if it is reached
    monkeypatch.setattr(evaluate_module, "evaluate", trained)
    monkeypatch.setattr(evaluate_module, "evaluate_many", trained)
    load_evaluator.cache_clear()
    base = _args(path, tmp_path, run_dir)
    flags = {f for f, _, _ in _options(path)}
    for cheap, setting in CHEAP.items():
        if cheap in flags and cheap != flag:
            base += [cheap, setting]
    if "--run-dir" in flags and flag != "--run-dir":
        base += ["--run-dir", str(tmp_path / "new")]
    monkeypatch.chdir(tmp_path)
    before = _files(tmp_path)
    result = runner.invoke(app, [*base, flag, value])
    load_evaluator.cache_clear()
    if result.exit_code == 0:
        pytest.skip(f"{flag} {value} is a valid value here")
    _one_line(result)
    assert _files(tmp_path) == before, f"{' '.join(path)} {flag} {value} wrote files"


@pytest.mark.parametrize("path", BENCH, ids=" ".join)
def test_bench_commands_refuse_an_unknown_option_without_a_traceback(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, path: tuple[str, ...]) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "80")
    result = runner.invoke(app, [*path, "--no-such-option"])
    assert result.exit_code == 2, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert "Traceback" not in result.output and os.listdir(tmp_path) == []
