"""Command-line options: the preset < TOML < flags merge, one error line for every bad
option, and a traceback kept for internal bugs."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_helpers import SURROGATE, one_line_error
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.search.store import RunStore

runner = CliRunner()


@pytest.mark.parametrize(("args", "expected"), [
    (["evolve", "--seeds", "0"], "--seeds must be at least 1"),
    (["evolve", "--workers", "0"], "--workers must be at least 1"),
    (["evolve", "--workers", "-3"], "--workers must be at least 1"),
    (["evolve", "--max-cpu-hours", "0"], "--max-cpu-hours must be a positive number"),
    (["evolve", "--max-cpu-hours", "nan"], "--max-cpu-hours must be a positive number"),
    (["resume", "somewhere", "--max-cpu-hours", "-2"],
     "--max-cpu-hours must be a positive number"),
    (["evolve", "--kappa", "nan"], "kappa"),
    (["evolve", "--schedule", "weekly"], "unknown schedule"),
    (["evolve", "--env", "moon"], "unknown env"),
    (["evolve", "--protocol", "nope"], "unknown protocol"),
    (["evolve", "--config", "/nonexistent.toml"], "cannot read config file"),
    (["train", "--seeds", "0"], "--seeds must be at least 1"),
    (["train", "--threads", "0"], "--threads must be at least 1"),
    (["show", "runs/nonexistent"], "run directory"),
])
def test_bad_command_lines_are_one_line(args: list[str], expected: str, tmp_path: Path) -> None:
    if args[0] == "evolve":
        args = [*args, "--run-dir", str(tmp_path / "r"), *SURROGATE]
    one_line_error(runner.invoke(app, args), expected)


def test_internal_bugs_keep_their_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    import metapg_gp.zoo as zoo

    def broken() -> None:
        raise ValueError("a bug, not bad input")

    monkeypatch.setitem(zoo.ZOO, "sac", broken)
    r = runner.invoke(app, ["zoo"])
    assert r.exit_code == 1 and isinstance(r.exception, ValueError)


def test_evolve_options_and_toml_config(tmp_path: Path) -> None:
    toml = tmp_path / "run.toml"
    toml.write_text('population = 5\ngenerations = 1\nkappa = 0.5\nhurdle = false\n')
    d = tmp_path / "r"
    r = runner.invoke(app, ["evolve", "--config", str(toml), "--run-dir", str(d), "--quiet",
                            "--backend", "serial", "--env", "cartpole", "--budget", "quick",
                            "--objectives", "f_perf_adj,-instability_perf", "--kappa", "0.25",
                            "--device", "cpu", *SURROGATE])
    assert r.exit_code == 0, r.output
    with RunStore.open(d) as store:
        cfg = store.config
    assert (cfg["population"], cfg["generations"], cfg["hurdle"], cfg["env"]) == \
        (5, 1, False, "cartpole")
    assert cfg["kappa"] == 0.25 and cfg["objectives"] == [["f_perf_adj", 1.0],
                                                          ["instability_perf", -1.0]]
    assert cfg["protocol"] == "paper"  # recorded by name
    bad = tmp_path / "bad.toml"
    bad.write_text("population = 'five'\n")
    one_line_error(runner.invoke(app, ["evolve", "--config", str(bad), "--run-dir",
                                       str(tmp_path / "b"), *SURROGATE]), "'population'")
