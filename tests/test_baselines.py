"""The baseline schedules of the loss search (random search, regularized evolution): what
each keeps, what it ignores, and that a crashed run resumes to the uninterrupted one."""

from __future__ import annotations

from typing import Any

import pytest

from metapg_gp.errors import ConfigError
from metapg_gp.search.baselines import RandomSearch, RegularizedEvolution
from metapg_gp.search.config import SURROGATE_EVALUATOR, EvolutionConfig
from metapg_gp.search.evolve import Callback, Evolution
from metapg_gp.search.schedule import loop_class, resume_run
from metapg_gp.search.store import RunStore


def config(**kw: Any) -> EvolutionConfig:
    base: dict[str, Any] = {"population": 6, "generations": 3, "evaluator": SURROGATE_EVALUATOR,
                            "seed": 5}
    return EvolutionConfig(**{**base, **kw})


class _Snapshots(Callback):
    """The keys of the population and the offspring after every generation."""

    def __init__(self) -> None:
        self.rows: list[tuple[list[str], list[str]]] = []

    def on_generation(self, evo: Evolution, record: dict[str, Any]) -> None:
        self.rows.append(([i.key for i in evo.population], [i.key for i in evo.offspring]))


def test_the_schedules_pick_the_baselines() -> None:
    assert loop_class(config(schedule="random")) is RandomSearch
    assert loop_class(config(schedule="regularized")) is RegularizedEvolution
    with pytest.raises(ConfigError, match="sample must be at least 1"):
        config(sample=0)


def test_regularized_evolution_keeps_only_the_last_two_generations() -> None:
    """Aging: the children replace the oldest, so generation t's population is generation
    t-1's offspring, whatever its scores."""
    snaps = _Snapshots()
    RegularizedEvolution(config(schedule="regularized"), callbacks=[snaps]).run()
    assert len(snaps.rows) == 4
    for (_, before), (after, children) in zip(snaps.rows, snaps.rows[1:], strict=False):
        assert after == before and len(children) == 6


def test_random_search_ignores_the_scores() -> None:
    """No selection: the graphs it tries do not depend on how they scored (another κ changes
    every adjusted score); NSGA-II's do."""
    def tried(kind: type[Evolution], kappa: float) -> list[str]:
        snaps = _Snapshots()
        kind(config(kappa=kappa), callbacks=[snaps]).run()
        return [k.split("|", 1)[0] for _, children in snaps.rows for k in children]

    assert tried(RandomSearch, 1.0) == tried(RandomSearch, 20.0)
    assert tried(Evolution, 1.0) != tried(Evolution, 20.0)


class _Crash(Callback):
    def on_record(self, evo: Evolution, outcome: Any) -> None:
        if evo.generation >= 2 and outcome.source == "evaluated":
            raise KeyboardInterrupt


@pytest.mark.parametrize("schedule", ["random", "regularized"])
def test_a_crashed_baseline_resumes_to_the_uninterrupted_run(tmp_path, schedule: str) -> None:
    cfg = config(schedule=schedule, generations=3)
    ref = loop_class(cfg)(cfg).run()
    with RunStore.create(tmp_path / "r", cfg.to_dict()) as store:
        with pytest.raises(KeyboardInterrupt):
            loop_class(cfg)(cfg, store=store, callbacks=[_Crash()]).run()
        res = resume_run(store).run()
    assert [i.key for i in res.population] == [i.key for i in ref.population]
    assert [i.key for i in res.offspring] == [i.key for i in ref.offspring]
    assert [i.key for i in res.front] == [i.key for i in ref.front]
