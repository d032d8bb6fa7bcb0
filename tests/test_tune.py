"""Hyperparameter tuning (``metapg tune``), the SB3 baselines' records, and the transfer table.

The paper's values are stated here literally (App. E.3, ``tab:hp_tuning_rwrl`` and
``tab:hp_tuning_brax``), not imported from the code under test. Cheap stand-in evaluators
below (loaded by import path, also in worker processes and subprocesses) make the tuning
logic testable in seconds; two tests train for real at a tiny budget.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from tiny import tiny_budget
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.errors import ConfigError
from metapg_gp.scoring.fitness import summarize
from metapg_gp.scoring.records import EvalResult, Status
from metapg_gp.search.backends import ProcessBackend
from metapg_gp.search.tuning.config import TuneConfig
from metapg_gp.search.tuning.results import TrialRow, choose
from metapg_gp.search.tuning.spaces import grid_size, search_space, tuning_seeds
from metapg_gp.search.tuning.study import Tuning, chosen_configs, load, tune

HERE = Path(__file__).resolve().parent
MODULE = Path(__file__).stem  # importable by this name (pytest imports test modules by name)
FAKE = f"{MODULE}:fake_evaluate"
SLOW_FAKE = f"{MODULE}:slow_fake_evaluate"
TINY_EVAL = f"{MODULE}:tiny_evaluate"
TINY = tiny_budget("tiny")  # 600 training steps

PAPER_RWRL = {"gamma": (0.9, 0.99, 0.999), "batch_size": (32, 64, 128),
              "learning_rate": (1e-4, 3e-4, 1e-3), "tau": (0.005, 0.01, 0.05),
              "reward_scale": (0.1, 1.0, 5.0, 10.0)}
PAPER_BRAX = {"gamma": (0.95, 0.99, 0.999), "batch_size": (128, 256, 512),
              "learning_rate": (1e-4, 6e-4, 1e-3), "gradient_steps": (32, 64, 128),
              "reward_scale": (0.1, 1.0, 10.0, 100.0)}
runner = CliRunner()


# ---------------------------------------------------------------------------- stand-ins
def fake_evaluate(graph: Any, env: str, seeds: list[int], budget: str, *, kappa: float = 1.0,
                  hyperparams: dict[str, Any] | None = None, **options: Any) -> EvalResult:
    """Deterministic scores from the hyperparameters and seeds; batch 32 with tau 0.05
    fails (so failure scores reach Optuna)."""
    hp = dict(hyperparams or {})
    base = (0.5 + 0.1 * math.log10(hp.get("learning_rate", 3e-4) / 1e-4)
            - abs(hp.get("gamma", 0.99) - 0.99) + 0.01 * hp.get("reward_scale", 1.0))
    perf, gen = [], []
    for s in seeds:
        h = hashlib.sha256(f"{sorted(hp.items())}:{s}".encode()).digest()
        perf.append(min(1.0, max(0.0, base + h[0] / 2550)))
        gen.append(min(1.0, max(0.0, 0.8 - base / 2 + h[1] / 2550)))
    common: dict[str, Any] = {"env": env, "seeds": list(seeds), "budget": str(budget),
                              "kappa": kappa}
    if hp.get("batch_size") == 32 and hp.get("tau") == 0.05:
        return EvalResult.failure(Status.NONFINITE, "stand-in rule", fingerprint="fake",
                                  **common)
    return EvalResult(fingerprint="fake", status=Status.OK,
                      scores=summarize(perf, gen, kappa=kappa),
                      per_seed={"f_perf": perf, "f_gen": gen}, **common)


def slow_fake_evaluate(*args: Any, **kwargs: Any) -> EvalResult:
    """:func:`fake_evaluate` after 0.3 s (room for a kill mid-trial)."""
    time.sleep(0.3)
    return fake_evaluate(*args, **kwargs)


def tiny_evaluate(graph: Any, env: str, seeds: list[int], budget: str,
                  **options: Any) -> EvalResult:
    """The real ``evaluate`` at the tiny budget (a Budget object cannot travel by name)."""
    from metapg_gp.scoring.evaluate import evaluate

    return evaluate(graph, env, seeds, TINY, **options)


def _table(rows: list[TrialRow]) -> list[tuple[Any, ...]]:
    return [(r.number, sorted(r.params.items()), r.status, r.values,
             sorted(r.scores.items())) for r in rows]


# ---------------------------------------------------------------------------- search space
def test_grid_sampler_enumerates_exactly_the_papers_324_configurations(tmp_path: Path) -> None:
    import optuna

    config = TuneConfig(loss="sac", env="pendulum", sampler="grid", seeds=1,
                           evaluator=FAKE, batch=108)
    with Tuning(tmp_path / "grid", config,
                   storage=optuna.storages.InMemoryStorage()) as tuning:
        assert tuning.n_trials == 324
        result = tuning.run()
    seen = [tuple(r.params[k] for k in PAPER_RWRL) for r in result.rows]
    assert len(seen) == 324 == len(set(seen))
    assert set(seen) == set(itertools.product(*PAPER_RWRL.values()))
    assert {r.status for r in result.rows} == {"ok", "nonfinite"}
    failed = [r for r in result.rows if r.status != "ok"]
    assert len(failed) == 3 * 3 * 4 * 1 * 1  # batch 32 with tau 0.05
    assert all(r.values == (-2.0, -2.0) for r in failed)  # finite failure score -1 - kappa
    assert all(all(math.isfinite(v) for v in r.values) for r in result.rows)


def test_search_spaces_are_the_papers_tables() -> None:
    assert search_space("rwrl_gym") == PAPER_RWRL
    assert search_space("brax") == PAPER_BRAX
    ppo = search_space("rwrl_gym", "sb3-ppo")  # what applies to PPO: no tau
    assert ppo == {k: v for k, v in PAPER_RWRL.items() if k != "tau"}
    assert grid_size(ppo) == 108
    with pytest.raises(ConfigError, match="no tuning grid"):
        search_space("mujoco")


def test_tuning_seeds_are_disjoint_from_the_meta_validation_seeds() -> None:
    seeds = tuning_seeds(10)
    assert seeds[0] == 3000 and len(seeds) == 10
    assert not set(seeds) & set(range(1000, 3000))


# ---------------------------------------------------------------------------- selection
def _row(n: int, perf: float | None, gen: float | None, status: str = "ok") -> TrialRow:
    scores = {} if perf is None else {"f_perf_adj": perf, "f_gen_adj": gen}
    return TrialRow(number=n, params={"gamma": n}, scores=scores, status=status)


def test_hpt_perf_and_hpt_gen_on_hand_made_trial_tables() -> None:
    rows = [_row(0, 0.80, 0.30), _row(1, 0.70, 0.50), _row(2, None, None, "nonfinite"),
            _row(3, 0.80, 0.40), _row(4, None, None, "running"), _row(5, 0.60, 0.50),
            _row(6, 0.95, 0.90, "timed_out")]  # a failed trial never wins, whatever it holds
    chosen = choose(rows)
    assert chosen["hpt-perf"].number == 3  # tie on f_perf_adj: the better f_gen_adj
    assert chosen["hpt-gen"].number == 1   # tie on f_gen_adj: the better f_perf_adj
    assert choose([_row(0, 0.5, 0.5), _row(1, 0.5, 0.5)])["hpt-gen"].number == 0
    one = choose([_row(7, 0.9, 0.9), _row(8, None, None, "error")])
    assert one["hpt-perf"] is one["hpt-gen"] and one["hpt-perf"].number == 7
    assert choose([_row(0, None, None, "error"), _row(1, None, None, "running")]) == {}
    assert choose([_row(0, math.nan, 0.5)]) == {}


# ---------------------------------------------------------------------------- resume
def _states(run_dir: Path) -> tuple[int, int, int]:
    """(complete trials, running trials, stored evaluations); zeros while being created."""
    try:
        opt = sqlite3.connect(f"file:{run_dir / 'optuna.sqlite'}?mode=ro", uri=True, timeout=5)
        run = sqlite3.connect(f"file:{run_dir / 'run.sqlite'}?mode=ro", uri=True, timeout=5)
    except sqlite3.OperationalError:
        return 0, 0, 0
    try:
        states = dict(opt.execute("SELECT state, COUNT(*) FROM trials GROUP BY state"))
        evals = run.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0]
    except sqlite3.OperationalError:
        return 0, 0, 0
    finally:
        opt.close()
        run.close()
    return states.get("COMPLETE", 0), states.get("RUNNING", 0), evals


@pytest.mark.slow
def test_killed_tuning_resumes_with_its_trials_and_its_best_configuration(
        tmp_path: Path) -> None:
    """A real ``metapg tune`` subprocess (TPE, 2 trials per batch, slowed stand-in) is killed
    with SIGKILL while a batch is half evaluated; repeating the command loses no finished
    trial, re-runs no finished evaluation, and ends with the trials and the HPT Perf / Gen of
    an uninterrupted run (trials 10 and 11 are drawn by TPE's model of the history)."""
    args = ["sac", "--env", "pendulum", "--sampler", "tpe", "--trials", "12", "--seeds", "2",
            "--backend", "serial", "--workers", "2", "--seed", "5", "--quiet"]
    ref = tmp_path / "ref"
    r = runner.invoke(app, ["tune", *args, "--run-dir", str(ref), "--evaluator", FAKE])
    assert r.exit_code == 0, r.output
    assert "HPT Perf:" in r.stdout and "HPT Gen:" in r.stdout
    assert {"trials.csv", "trials.md", "chosen.json", "optuna.sqlite", "run.sqlite"} <= \
        {p.name for p in ref.iterdir()}
    want = load(ref)

    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "metapg_gp.cli", "tune", *args, "--run-dir", str(killed),
           "--evaluator", SLOW_FAKE]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get(
        "PYTHONPATH", "")])}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            complete, running, evals = _states(killed)
            if complete >= 4 and running and evals > complete:  # one evaluated, one training
                break
            time.sleep(0.01)
        else:
            pytest.fail(f"never saw a half-evaluated batch: {proc.stderr.read()}")  # type: ignore[union-attr]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    complete, running, evals = _states(killed)
    assert running == 2 and evals > complete and complete < 12, "killed mid-batch"
    con = sqlite3.connect(killed / "run.sqlite")
    before = dict(con.execute("SELECT key, created FROM evaluations").fetchall())
    con.close()
    told = {r.number: r for r in load(killed).rows if r.status != "running"}

    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    assert "resuming" in res.stderr
    got = load(killed)
    con = sqlite3.connect(killed / "run.sqlite")
    after = dict(con.execute("SELECT key, created FROM evaluations").fetchall())
    con.close()
    assert all(after[k] == t for k, t in before.items()), "a finished evaluation was redone"
    assert all(_table([got.rows[n]]) == _table([r]) for n, r in told.items())
    assert _table(got.rows) == _table(want.rows)
    assert {k: v.number for k, v in got.chosen.items()} == \
        {k: v.number for k, v in want.chosen.items()}
    assert chosen_configs(killed) == chosen_configs(ref)

    # repeating a finished tuning runs nothing; other settings are refused in one line
    r = runner.invoke(app, ["tune", *args, "--run-dir", str(ref), "--evaluator", FAKE])
    assert r.exit_code == 0 and _table(load(ref).rows) == _table(want.rows)
    r = runner.invoke(app, ["tune", *args[:-1], "--seed", "6", "--run-dir", str(ref),
                            "--evaluator", FAKE])
    assert r.exit_code == 2 and "other settings: seed 5 (given 6)" in r.output


@pytest.mark.parametrize("argv, message", [
    (["nowhere", "--env", "pendulum"], "is not a zoo name"),
    (["sac", "--env", "mars"], "unknown env 'mars'"),
    (["sac", "--env", "pendulum", "--sampler", "bayes"], "unknown sampler 'bayes'"),
    (["sac", "--env", "pendulum", "--trials", "0"], "--trials must be at least 1"),
    (["sac", "--env", "pendulum", "--seeds", "0"], "--seeds must be at least 1"),
    (["sac", "--env", "pendulum", "--sampler", "grid", "--trials", "400"],
     "more than the grid's 324"),
    (["sb3-ppo", "--env", "pendulum", "--sampler", "grid", "--trials", "109"],
     "more than the grid's 108"),
    (["sac", "--env", "pendulum", "--budget", "huge"], "unknown budget 'huge'"),
    (["missing.json", "--env", "pendulum"], "does not exist"),
])
def test_tune_bad_input_is_one_line(tmp_path: Path, argv: list[str], message: str) -> None:
    r = runner.invoke(app, ["tune", *argv, "--run-dir", str(tmp_path / "t"), "--backend",
                            "serial", "--evaluator", FAKE])
    assert r.exit_code == 2
    assert message in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "t").exists()


# ---------------------------------------------------------------------------- real training
@pytest.mark.slow
def test_sb3_baselines_return_the_record_format_of_an_evolved_loss() -> None:
    from metapg_gp.scoring.evaluate import evaluate

    hp = {"gamma": 0.9, "batch_size": 32, "learning_rate": 1e-3, "reward_scale": 1.0}
    records = {alg: evaluate("sac", "pendulum", [3000], TINY, hurdle=False, algorithm=alg,
                             hyperparams=hp) for alg in ("graph", "sb3-sac", "sb3-ppo")}
    graph = records["graph"]
    for alg, rec in records.items():
        assert rec.status is Status.OK, (alg, rec.error)
        assert rec.budget == "tiny" and rec.seeds == [3000] and rec.env == "pendulum"
        assert set(rec.scores) == set(graph.scores)
        assert all(math.isfinite(v) for v in rec.scores.values())
        assert set(rec.per_seed) == set(graph.per_seed) == {"f_perf", "f_gen"}
        assert set(rec.extra) == set(graph.extra)
        assert set(rec.extra["per_config"]) == set(graph.extra["per_config"])
        assert rec.extra["algorithm"] == alg
        assert rec.extra["hyperparams"]["gamma"] == 0.9  # the tuned values reached training
        assert EvalResult.from_dict(rec.to_dict()).to_dict() == rec.to_dict()
    assert records["sb3-sac"].fingerprint == "sb3-sac"


@pytest.mark.slow
def test_real_tiny_tuning_through_the_process_backend(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), os.environ.get(
        "PYTHONPATH", "")]))
    config = TuneConfig(loss="sac", env="pendulum", sampler="random", trials=2, seeds=1,
                           budget="quick", batch=2, evaluator=TINY_EVAL)
    start = time.monotonic()
    with ProcessBackend(2) as be:
        result = tune(tmp_path / "t", config, backend=be)
    wall = time.monotonic() - start
    assert [r.status for r in result.rows] == ["ok", "ok"], [r.error for r in result.rows]
    assert all(r.wall_time and r.wall_time < wall for r in result.rows)
    assert set(result.chosen) == {"hpt-perf", "hpt-gen"}
    configs = chosen_configs(tmp_path / "t")
    assert configs["hpt-perf"] == result.chosen["hpt-perf"].params
    from metapg_gp.search.store import RunStore

    with RunStore.open(tmp_path / "t", readonly=True) as store:
        stored = list(store.evaluations("tune"))
    assert len(stored) == 2 and all(s.record.budget == "tiny" for s in stored)
    for row in result.rows:  # each trial's record, keyed by its hyperparameters
        (s,) = [s for s in stored if all(s.record.extra["hyperparams"][k] == v
                                         for k, v in row.params.items())]
        assert f'"learning_rate": {row.params["learning_rate"]}' in s.key


# ---------------------------------------------------------------------------- transfer
def test_transfer_table_scores_tuned_rows_and_marks_the_rest(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from metapg_gp.scoring import budgets

    monkeypatch.setitem(budgets.BUDGETS, "tiny", TINY)  # the serial backend: this process
    root = tmp_path / "tune"
    tune(root / "walker_perf-pendulum",
            TuneConfig(loss="walker_perf", env="pendulum", trials=3, seeds=1,
                          evaluator=FAKE))
    tune(root / "cartpole_gen-pendulum",  # a tuning of another loss under this name
            TuneConfig(loss="cartpole_perf", env="pendulum", trials=1, seeds=1,
                          evaluator=FAKE))
    out = tmp_path / "out"
    argv = ["reproduce", "transfer", "--env", "pendulum", "--seeds", "1", "--tuning-root",
            str(root), "--budget", "tiny", "--protocol", "train200-eval200",  # 200-step episodes
            "--backend", "serial", "--run-dir",
            str(tmp_path / "cells"), "--out", str(out)]
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.output
    with open(out / "pendulum-transfer.csv", newline="") as f:
        rows = {line["row"]: line for line in csv.DictReader(f)}
    assert list(rows) == [f"{loss} {c}" for loss in ("cartpole_perf", "cartpole_gen",
                                                     "walker_perf", "walker_gen", "sb3-sac")
                          for c in ("hpt-perf", "hpt-gen")]
    assert rows["walker_perf hpt-perf"]["status"] == "ok"
    assert rows["walker_perf hpt-perf"]["f_perf_adj paper"] == "0.860"  # tab:benchmark_pendulum
    assert rows["walker_perf hpt-gen"]["f_gen_adj paper"] == "0.375"
    assert rows["sb3-sac hpt-gen"]["f_perf_adj paper"] == "0.865"
    assert rows["sb3-sac hpt-perf"]["status"].startswith("not tuned yet (no tuning in")
    assert "tunes cartpole_perf on pendulum" in rows["cartpole_gen hpt-perf"]["status"]
    assert "not tuned yet" in (out / "pendulum-transfer.md").read_text()
    # repeated: the finished cells come from the run store, none is trained again
    con = sqlite3.connect(tmp_path / "cells" / "run.sqlite")
    before = dict(con.execute("SELECT key, created FROM evaluations").fetchall())
    con.close()
    assert 1 <= len(before) <= 2  # HPT Perf and HPT Gen may be one configuration
    r = runner.invoke(app, argv)
    assert r.exit_code == 0 and "metapg tune sb3-sac --env pendulum" in r.output
    con = sqlite3.connect(tmp_path / "cells" / "run.sqlite")
    assert dict(con.execute("SELECT key, created FROM evaluations").fetchall()) == before
    con.close()
    bad = runner.invoke(app, ["reproduce", "transfer", "--env", "ant"])
    assert bad.exit_code == 2 and "transfer tables for cartpole, walker, pendulum" in bad.output
