"""Seed groups: the split, the merged record (scores over all seeds, per-seed values kept
exactly, failures named), and ``metapg reproduce --seed-groups`` end to end: a row stored
with all its seeds is reused, the others train as groups kept in the store one by one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import Result
from tiny import tiny_budget
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.errors import ConfigError
from metapg_gp.scoring import fitness
from metapg_gp.scoring.budgets import register_budget
from metapg_gp.scoring.evaluate import evaluate
from metapg_gp.scoring.groups import merge_seed_groups, plan_groups, split_seeds
from metapg_gp.scoring.records import EvalResult
from metapg_gp.search.store import RunStore
from metapg_gp.status import Status

TINY = tiny_budget("tiny-groups", episodes=2)
runner = CliRunner()


def test_split_is_consecutive_and_as_equal_as_possible() -> None:
    assert split_seeds(range(10), 4) == [(0, 1, 2), (3, 4, 5), (6, 7), (8, 9)]
    assert split_seeds([5, 6], 1) == [(5, 6)] and split_seeds([5, 6], 2) == [(5,), (6,)]
    for bad in (0, 3):
        with pytest.raises(ConfigError, match="--seed-groups must be between 1 and"):
            split_seeds([5, 6], bad)


def test_plan_reuses_stored_groups_of_any_size_and_cuts_the_rest() -> None:
    seeds = tuple(range(1000, 1010))

    def stored(*groups: tuple[int, ...]):  # type: ignore[no-untyped-def]
        return lambda g: g in groups

    assert plan_groups(seeds, 3, stored()) == [(g, False) for g in split_seeds(seeds, 3)]
    assert plan_groups(seeds, 2, stored(seeds)) == [(seeds, True)]  # stored whole
    # begun as one-seed groups, finished as two groups of five
    assert plan_groups(seeds, 2, stored((1000,), (1001,))) == [
        ((1000,), True), ((1001,), True), ((1002, 1003, 1004), False),
        ((1005, 1006, 1007, 1008, 1009), False)]
    # the longest stored run wins; uncovered seeds on both sides
    plan = plan_groups(seeds, 5, stored((1004,), (1004, 1005, 1006)))
    assert plan == [((1000, 1001), False), ((1002, 1003), False), ((1004, 1005, 1006), True),
                    ((1007,), False), ((1008, 1009), False)]
    assert [s for g, _ in plan for s in g] == list(seeds)  # every seed once, in order


def test_merged_record_is_the_groups_side_by_side() -> None:
    a = evaluate("sac", "pendulum", [0], TINY, hurdle=False)
    b = evaluate("sac", "pendulum", [1, 2], TINY, hurdle=False)
    m = merge_seed_groups([a, b], kappa=1.0)
    assert m.status is Status.OK and m.seeds == [0, 1, 2]
    assert m.per_seed["f_perf"] == a.per_seed["f_perf"] + b.per_seed["f_perf"]
    assert m.scores == fitness.summarize(m.per_seed["f_perf"], m.per_seed["f_gen"], kappa=1.0)
    assert m.extra["seed_groups"] == [[0], [1, 2]]
    assert m.extra["curves"] == a.extra["curves"] + b.extra["curves"]
    assert m.extra["cpu_s"] == pytest.approx(a.extra["cpu_s"] + b.extra["cpu_s"])
    for param, pc in m.extra["per_config"].items():
        rows = a.extra["per_config"][param]["per_seed"] + b.extra["per_config"][param]["per_seed"]
        assert pc["per_seed"] == rows
        np.testing.assert_allclose(pc["mean"], np.mean(rows, axis=0))
    ent = m.extra["diagnostics"]["entropy"]
    assert len(ent) == 3 and ent[0] == a.extra["diagnostics"]["entropy"][0]
    json.dumps(m.extra)  # stays JSON-able (the store keeps it)


def test_a_failed_group_fails_the_row_and_says_which() -> None:
    ok = EvalResult(fingerprint="f", status=Status.OK, scores={"f_perf": 1.0},
                    per_seed={"f_perf": [1.0], "f_gen": [1.0]}, seeds=[0], env="pendulum")
    bad = EvalResult.failure(Status.NONFINITE, "loss became nan", fingerprint="f", seeds=[1],
                             env="pendulum")
    m = merge_seed_groups([ok, bad], kappa=1.0)
    assert m.status is Status.NONFINITE and m.seeds == [0, 1]
    assert m.error is not None and m.error.startswith("seed group [1]: loss became nan")


@pytest.mark.slow
def test_reproduce_with_seed_groups_reuses_a_stored_row_and_keeps_each_group(
        tmp_path: Path) -> None:
    register_budget(tiny_budget("groups-repro", episodes=2), overwrite=True)
    run, out = tmp_path / "run", tmp_path / "out"

    def reproduce(*more: str) -> Result:
        return runner.invoke(app, ["reproduce", "scores", "--env", "pendulum", "--seeds", "3",
                                   "--budget", "groups-repro", "--backend", "serial",
                                   "--run-dir", str(run), "--out", str(out), *more])

    first = reproduce("--rows", "sac")
    assert first.exit_code == 0, first.stderr
    second = reproduce("--rows", "sac,gen", "--seed-groups", "2")
    assert second.exit_code == 0, second.stderr
    with RunStore.open(run, readonly=True) as store:
        seeds = sorted(r[0] for r in store.db.execute("SELECT seeds FROM evaluations"))
    assert len(seeds) == 3  # sac on all seeds (reused), gen as two groups
    assert "pendulum seed group: evaluated ok protocol train200-eval200 seed 1002" in \
        second.stderr
    cells = json.loads((out / "pendulum-cells.json").read_text())
    sac, gen = cells
    assert sac["seeds"] == gen["seeds"] == [1000, 1001, 1002]
    assert "seed_groups" not in json.dumps(sac)
    md = (out / "pendulum-scores.md").read_text()
    assert "gen: trained as 2 lockstep groups of seeds [[1000, 1001], [1002]]" in md
    assert "| gen | Pareto 8: Best generalizer | ok | 3 |" in md  # paired with sac
    third = reproduce("--rows", "sac,gen,perf", "--seed-groups", "3")  # gen: its two groups
    assert third.exit_code == 0, third.stderr
    assert third.stderr.count("seed group: evaluated") == 3  # perf only, one seed each
    fourth = reproduce("--rows", "sac,gen,perf")  # no flag: every row from its stored groups
    assert fourth.exit_code == 0 and "seed group" not in fourth.stderr
    assert json.loads((out / "pendulum-cells.json").read_text())[1] == gen  # same groups
    md = (out / "pendulum-scores.md").read_text()
    assert "perf: trained as 3 lockstep groups of seeds [[1000], [1001], [1002]]" in md
    bad = reproduce("--rows", "sac", "--seed-groups", "4")
    assert bad.exit_code == 2 and "--seed-groups must be between 1 and the number of seeds " \
                                   "(3), got 4" in bad.stderr
