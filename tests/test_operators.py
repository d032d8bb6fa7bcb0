"""Search operators from Cartesian GP practice: active mutation, tournament size, neutral drift
and de-duplication by fingerprint (``EvolutionConfig.mutation``, ``selection``,
``tournament``)."""

from __future__ import annotations

import random
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from metapg_gp.errors import ConfigError
from metapg_gp.genome.mutation import active_mutation, active_part, get_mutation, mutate
from metapg_gp.genome.sampling import pad, random_graph
from metapg_gp.search.config import SURROGATE_EVALUATOR, EvolutionConfig
from metapg_gp.search.evolve import Evolution
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.loop import distinct_pool
from metapg_gp.search.nsga import binary_tournament, tournament
from metapg_gp.search.schedule import AsyncEvolution
from metapg_gp.zoo import get_loss


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_active_mutation_always_changes_the_active_part(seed: int) -> None:
    rng = random.Random(seed)
    parent = pad(get_loss("sac"), rng, 40) if seed % 2 else random_graph(rng, size=30)
    child = active_mutation(parent, rng)
    assert child.is_consistent
    assert active_part(child) != active_part(parent)


def test_paper_mutation_often_leaves_the_active_part_alone() -> None:
    # the disease active mutation cures: App. B node mutation hits inactive padding
    rng = random.Random(0)
    parent = pad(get_loss("sac"), rng, 60)
    same = sum(active_part(mutate(parent, rng)) == active_part(parent) for _ in range(200))
    assert same > 60


def test_active_mutation_gives_back_the_last_mutant_when_steps_run_out() -> None:
    rng = random.Random(1)
    parent = pad(get_loss("sac"), rng, 60)
    child = active_mutation(parent, rng, max_steps=0)
    assert child is parent
    with pytest.raises(ValueError, match="unknown mutation"):
        get_mutation("cgp")


def _ranked(rank: int, crowd: float) -> Any:
    return SimpleNamespace(fitness=SimpleNamespace(rank=rank, crowding_dist=crowd))


def test_tournament_of_two_is_the_binary_tournament_draw_for_draw() -> None:
    pop = [_ranked(r, c) for r, c in [(0, 1.0), (1, 2.0), (0, 0.5), (2, 9.0), (1, 1.0)]]
    a = binary_tournament(pop, 50, random.Random(4))
    b = tournament(pop, 50, random.Random(4), size=2)
    assert [id(x) for x in a] == [id(x) for x in b]
    # a tournament of the whole population always takes the best (rank 0, most crowded)
    assert {id(x) for x in tournament(pop, 20, random.Random(0), size=5)} == {id(pop[0])}


def test_distinct_pool_lets_a_neutral_offspring_take_its_parents_place() -> None:
    parent, other = SimpleNamespace(k="a"), SimpleNamespace(k="b")
    child = SimpleNamespace(k="a")  # same fingerprint as its parent: neutral
    pool = distinct_pool(lambda i: i.k, 2)([parent, other], [child])
    ids = [id(i) for i in pool]
    assert ids[0] == id(child) and id(other) in ids and id(parent) not in ids


@settings(max_examples=60, deadline=None)
@given(keys=st.lists(st.integers(0, 6), min_size=1, max_size=20), k=st.integers(1, 10))
def test_distinct_pool_never_keeps_two_equal_keys_while_distinct_ones_remain(
        keys: list[int], k: int) -> None:
    items = [SimpleNamespace(k=x) for x in keys]
    half = len(items) // 2
    pool = distinct_pool(lambda i: i.k, k)(items[:half], items[half:])
    chosen = [i.k for i in pool]
    distinct = len(set(keys))
    assert len(set(chosen)) == distinct  # every distinct key is there
    if distinct >= k:
        assert len(chosen) == distinct  # and no repeat
    else:
        assert len(chosen) == min(k, len(keys))  # repeats fill up to k


def _config(**kw: Any) -> EvolutionConfig:
    base: dict[str, Any] = {"population": 8, "generations": 4, "seed": 5,
                            "evaluator": SURROGATE_EVALUATOR}
    return EvolutionConfig(**{**base, **kw})


@pytest.mark.parametrize("schedule", ["generational", "async"])
def test_distinct_selection_keeps_one_individual_per_fingerprint(schedule: str) -> None:
    evo = (Evolution if schedule == "generational" else AsyncEvolution)(
        _config(selection="distinct", mutation="active", schedule=schedule))
    result = evo.run()
    prints = [key_fingerprint(ind.key) for ind in result.population]
    paper = (Evolution if schedule == "generational" else AsyncEvolution)(
        _config(schedule=schedule)).run()
    paper_prints = [key_fingerprint(ind.key) for ind in paper.population]
    assert len(set(prints)) > len(set(paper_prints))


def test_the_operators_are_config_settings_with_one_line_errors() -> None:
    cfg = EvolutionConfig.from_dict({"mutation": "active", "selection": "distinct",
                                     "tournament": 4})
    assert (cfg.mutation, cfg.selection, cfg.tournament) == ("active", "distinct", 4)
    assert EvolutionConfig.from_dict(cfg.to_dict()) == cfg
    for bad, match in (({"mutation": "x"}, "unknown mutation"),
                       ({"selection": "x"}, "unknown selection"),
                       ({"tournament": 0}, "tournament must be at least 1")):
        with pytest.raises(ConfigError, match=match):
            EvolutionConfig(**bad)
