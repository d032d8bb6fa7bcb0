"""Asynchronous steady-state NSGA-II, re-mutation of duplicates and the front's hypervolume
on the surrogate evaluator."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from cli_helpers import METAPG, finished, kill_when, last_generation, nothing_redone, resume
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.search.config import SURROGATE_EVALUATOR, EvolutionConfig
from metapg_gp.search.evolve import Callback, Evolution
from metapg_gp.search.nsga import hypervolume
from metapg_gp.search.schedule import AsyncEvolution
from metapg_gp.search.store import RunStore

runner = CliRunner()
SLOW = ["--evaluator", "metapg_gp.scoring.surrogate:slow_evaluate"]
TIMING = {"cpu_s", "wall_s", "utilization"}


def config(**kw: object) -> EvolutionConfig:
    base: dict[str, object] = {"population": 8, "generations": 4, "seed": 3,
                               "evaluator": SURROGATE_EVALUATOR, "schedule": "async"}
    return EvolutionConfig(**{**base, **kw})


def rows(logbook: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in logbook]


class _Sizes(Callback):
    def __init__(self) -> None:
        self.sizes: list[int] = []

    def on_record(self, evo: Evolution, outcome: object) -> None:
        self.sizes.append(len(evo.population))


def test_hypervolume_of_a_known_front_by_hand() -> None:
    # two points (0.5, 0.2), (0.2, 0.5) against the reference (0, 0): 0.1 + 0.1 - 0.04
    assert hypervolume([(0.5, 0.2), (0.2, 0.5)], [1, 1]) == pytest.approx(0.16)
    # a dominated point and a failure (below the reference) add nothing
    assert hypervolume([(0.5, 0.2), (0.2, 0.5), (0.1, 0.1), (-2.0, -2.0)], [1, 1]) == \
        pytest.approx(0.16)
    # a minimized objective: reference 10 (0.5 x (10 - 2))
    assert hypervolume([(0.5, 2.0)], [1, -1]) == pytest.approx(4.0)
    assert hypervolume([], [1, 1]) == 0.0


def test_async_keeps_population_size_and_stores_every_record() -> None:
    sizes = _Sizes()
    store = RunStore(":memory:")
    evo = AsyncEvolution(config(), store=store, callbacks=[sizes])
    result = evo.run()
    assert len(result.population) == 8 and max(sizes.sizes) <= 8
    assert evo.completed == 8 * 5 and result.generation == 4  # generations 0..4
    stored = {e.key for e in store.evaluations("train")}
    assert all(ind.key in stored for ind in result.population)
    hvs = [row["hypervolume"] for row in result.logbook]
    assert hvs == sorted(hvs) and hvs[-1] > 0  # the front only grows, from a real front
    assert hvs[-1] == pytest.approx(evo.front_hypervolume(), abs=1e-6)  # the logged is the front's
    assert result.front and all(evo.usable(ind) for ind in result.front)


def test_async_serial_runs_are_reproducible() -> None:
    a, b = AsyncEvolution(config()).run(), AsyncEvolution(config()).run()
    assert rows(list(a.logbook)) == rows(list(b.logbook))
    assert [i.key for i in a.front] == [i.key for i in b.front]
    c = AsyncEvolution(config(seed=9)).run()
    assert [i.key for i in a.population] != [i.key for i in c.population]


def test_async_on_the_process_backend(tmp_path: Path) -> None:
    d = tmp_path / "p"
    r = runner.invoke(app, ["evolve", "--run-dir", str(d), "--schedule", "async", "--backend",
                            "process", "--workers", "2", "--generations", "2", "--population",
                            "6", "--quiet", "--evaluator", SURROGATE_EVALUATOR])
    assert r.exit_code == 0, r.output
    with RunStore.open(d) as store:
        log = store.logbook()
        assert len(log) == 3 and store.config["schedule"] == "async"
        assert all(0 <= row["utilization"] <= 1 for row in log if row["utilization"] is not None)
    assert runner.invoke(app, ["show", str(d)]).exit_code == 0


def test_async_kill9_then_resume_loses_nothing(tmp_path: Path) -> None:
    """SIGKILL between two checkpoints of a real ``metapg evolve --schedule async``
    (serial backend, slowed surrogate); ``metapg resume`` redoes no finished evaluation and
    ends with the logbook and front of an uninterrupted run."""
    args = ["--schedule", "async", "--generations", "4", "--population", "6", "--seed", "2",
            "--backend", "serial", "--quiet", *SLOW]
    ref = tmp_path / "ref"
    assert runner.invoke(app, ["evolve", "--run-dir", str(ref), *args]).exit_code == 0
    killed = tmp_path / "killed"
    db = killed / "run.sqlite"
    kill_when([*METAPG, "evolve", "--run-dir", str(killed), *args],
              lambda: last_generation(db) >= 1, "generation 1",
              settle=0.25)  # one or two more evaluations past the checkpoint
    before = finished(db)
    assert last_generation(db) < 4
    resume(killed)
    nothing_redone(before, finished(db))
    with RunStore.open(killed) as a, RunStore.open(ref) as b:
        assert rows(a.logbook()) == rows(b.logbook())
    fronts = [json.loads((d / "pareto.json").read_text())["members"] for d in (killed, ref)]
    assert [m["fingerprint"] for m in fronts[0]] == [m["fingerprint"] for m in fronts[1]]


def test_remutation_avoids_fingerprints_in_the_population(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``remutate`` tries, a mutant whose fingerprint is in the population is drawn
    again while tries remain (neutral mutations of inactive padding are common), then kept."""
    from metapg_gp.search.loop import as_individual

    evo = Evolution(config(schedule="generational", generations=0, remutate=3))
    evo.run()
    population = {ind.key.split("|", 1)[0] for ind in evo.population}
    real = evo._mutant  # the mutation the loss search draws from
    calls = {"n": 0, "forced": 0}

    def counted(parent):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        return (as_individual(evo.Individual, parent) if calls["n"] <= calls["forced"]
                else real(parent))

    monkeypatch.setattr(evo, "_mutant", counted)
    fresh = 0
    for parent in evo.population * 5:
        evo._known_digests = set(population)
        calls["n"] = 0
        digest = evo.evaluation.fingerprint(evo._mutate(parent)).digest
        if digest in population:
            assert calls["n"] == 4, "returned a duplicate while tries remained"
        else:
            fresh += 1
    assert fresh > 20
    evo._known_digests = set(population)
    calls["n"], calls["forced"] = 0, 10  # every draw a duplicate: kept after the 3 retries
    child = evo._mutate(evo.population[0])
    assert calls["n"] == 4 and evo.evaluation.fingerprint(child).digest in population


def test_busy_intervals_are_clipped_to_the_window() -> None:
    from metapg_gp.search.busy import busy_seconds, record_interval, utilization

    # two workers over [10, 20]: one busy 5..15 (5 s inside), one 12..30 (8 s inside)
    intervals = [(5.0, 15.0), (12.0, 30.0)]
    assert busy_seconds(intervals, 10.0, 20.0) == pytest.approx(13.0)
    assert utilization(intervals, 10.0, 20.0, 2) == pytest.approx(0.65)
    # crediting whole evaluations to the window they finish in would read 10 / 20 = 50 % for
    # the first one alone; clipping never reads above 100 % for back-to-back evaluations
    chain = [(float(t), float(t + 3)) for t in range(0, 30, 3)]
    assert utilization(chain, 4.0, 11.0, 1) == pytest.approx(1.0)
    assert utilization(chain, 4.0, 4.0, 1) == 0.0
    assert record_interval({"busy": [1, 2.5]}) == (1.0, 2.5)
    assert record_interval({"busy": "x"}) is None and record_interval({}) is None


def test_every_trained_record_carries_its_busy_interval() -> None:
    store = RunStore(":memory:")
    before = time.time()
    AsyncEvolution(config(generations=1), store=store).run()
    trained = [e.record for e in store.evaluations("train") if e.source == "evaluated"]
    assert trained
    for rec in trained:
        a, b = rec.extra["busy"]
        assert before <= a <= b <= time.time()


@pytest.mark.parametrize("G", [1, 3])
def test_async_groups_resume_to_the_uninterrupted_run(tmp_path: Path, G: int) -> None:
    """With ``group`` 3 a worker gets three offspring at once; a run stopped at a generation
    boundary (a group's members half joined) and resumed ends as the uninterrupted one."""
    from metapg_gp.search.schedule import resume_run

    whole = AsyncEvolution(config(group=G, generations=4), store=RunStore(":memory:")).run()
    store = RunStore.create(tmp_path / "run", config(group=G, generations=1).to_dict())
    with store:
        AsyncEvolution(config(group=G, generations=1), store=store).run()
    with RunStore.open(tmp_path / "run") as store:
        again = resume_run(store, generations=4).run()
    assert [i.key for i in again.front] == [i.key for i in whole.front]
    assert rows(list(again.logbook)) == rows(list(whole.logbook))
    assert again.evaluations == whole.evaluations


def test_groups_keep_the_evaluation_budget() -> None:
    trained = {}
    for group in (1, 4):
        store = RunStore(":memory:")
        AsyncEvolution(config(group=group, generations=None, max_evaluations=13),
                       store=store).run()
        trained[group] = sum(e.source == "evaluated" for e in store.evaluations("train"))
    assert trained[1] == 13
    assert 13 <= trained[4] <= 13 + 3  # a group never starts once the budget is met
