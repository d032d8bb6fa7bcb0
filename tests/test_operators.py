"""Search operators from Cartesian GP practice: active mutation, mutation sized to the active
graph, tournament size, neutral drift and de-duplication by fingerprint
(``EvolutionConfig.mutation``, ``selection``, ``tournament``), and the (1 + lambda)-ES."""

from __future__ import annotations

import functools
import hashlib
import json
import random
import zlib
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from metapg_gp.errors import ConfigError
from metapg_gp.genome.mutation import (
    NODE_COUNTS,
    NODE_MUTATION_PROB,
    MutationPlan,
    active_mutation,
    active_part,
    get_mutation,
    mutate,
    mutate_with_plan,
    relative_count,
    relative_mutation,
)
from metapg_gp.genome.sampling import pad, random_graph
from metapg_gp.search.config import SURROGATE_EVALUATOR, EvolutionConfig
from metapg_gp.search.es import OnePlusLambda
from metapg_gp.search.evolve import Evolution
from metapg_gp.search.keys import key_fingerprint
from metapg_gp.search.loop import distinct_pool
from metapg_gp.search.nsga import deap_classes, tournament
from metapg_gp.search.schedule import AsyncEvolution
from metapg_gp.zoo import get_loss


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
@example(seed=3624)  # two active genes of ~90: the step budget ran out
def test_active_mutation_always_changes_the_active_part(seed: int) -> None:
    rng = random.Random(seed)
    parent = pad(get_loss("sac"), rng, 40) if seed % 2 else random_graph(rng, size=30)
    state = rng.getstate()
    child = active_mutation(parent, rng)
    assert child.is_consistent
    if active_part(child) == active_part(parent):
        # only when its step budget (4 per node) ran out, on a graph with a handful of active
        # genes (here ~2.5 % of draws); more steps then find the change
        assert len(active_part(parent)) <= 4
        rng.setstate(state)
        longer = active_mutation(parent, rng, max_steps=50 * len(parent))
        assert active_part(longer) != active_part(parent)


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


# ------------------------------------------------------- active mutation: the same draws, cheaper
# active_mutation applies steps on inactive nodes without building a graph; this is the
# step-by-step algorithm it replaced (every draw built and checked by mutate_with_plan), and
# tests/data/mutation-equivalence.json the mutants the code before the change gave.
EQUIVALENCE_DATA = Path(__file__).parent / "data" / "mutation-equivalence.json"


def _reference_active_mutation(graph: Any, rng: random.Random, *, max_steps: int | None = None,
                               max_tries: int = 100) -> Any:
    before = active_part(graph)
    child = graph
    for _ in range(max_steps if max_steps is not None else 4 * len(graph)):
        child = mutate_with_plan(child, rng, MutationPlan(
            "node" if rng.random() < NODE_MUTATION_PROB else "edge", 1), max_tries=max_tries)
        if active_part(child) != before:
            return child
    return child


@functools.cache
def _equivalence_parents() -> list[tuple[str, Any]]:
    """Symbolic and actor-critic graphs of 16, 60 and 80 nodes: random, padded zoo losses
    (mostly inactive) and random actor-critic ones whose active part is inconsistent (every
    step retried; a symbolic graph is never inconsistent)."""
    from primitives.symbolic import register_symbolic

    register_symbolic()
    out = []
    for lang in ("symbolic", "actor_critic"):
        for size in (16, 60, 80):
            for seed in range(12):
                rng = random.Random(seed * 7 + size)
                if lang == "actor_critic" and size > 16 and seed % 3 == 2:
                    g = pad(get_loss(("sac", "walker_perf")[seed % 2]), rng, size)
                else:
                    g = random_graph(rng, size=size, language=lang, consistent=seed % 4 != 3)
                out.append((f"{lang}-{size}-{seed}", g))
    for lang in ("actor_critic",):
        for size in (16, 60):
            found = 0
            for seed in range(200):
                g = random_graph(random.Random(seed), size=size, language=lang, consistent=False)
                if not g.is_consistent:
                    out.append((f"inconsistent-{lang}-{size}-{seed}", g))
                    found += 1
                    if found == 4:
                        break
    return out


_OPERATORS: dict[str, Any] = {"active": active_mutation, "relative": relative_mutation,
                              "paper": mutate}


def _record() -> dict[str, list[Any]]:
    """Per case: a digest of a chain of 4 mutants (drifted parents too) and the next draw."""
    out: dict[str, list[Any]] = {}
    for label, parent in _equivalence_parents():
        for name, op in _OPERATORS.items():
            for suffix, kw in (("", {}), ("-t1", {"max_tries": 1})):
                case = f"{label}-{name}{suffix}"
                rng, child, text = random.Random(zlib.crc32(case.encode())), parent, ""
                for _ in range(4):
                    child = op(child, rng, **kw)
                    text += child.to_json()
                out[case] = [hashlib.sha256(text.encode()).hexdigest()[:16], rng.random()]
    return out


def test_mutants_and_draws_are_those_of_the_code_before_the_fast_path() -> None:
    recorded = json.loads(EQUIVALENCE_DATA.read_text())
    assert _record() == recorded and len(recorded) == 480


def test_active_mutation_is_the_step_by_step_algorithm_draw_for_draw() -> None:
    options = [{}, {"max_tries": 1}, {"max_steps": 3}, {"max_steps": 0}]
    for n, (label, parent) in enumerate(_equivalence_parents()[::2]):
        kw: dict[str, Any] = options[n % len(options)]
        fast, slow = random.Random(label), random.Random(label)
        a = b = parent
        for _ in range(3):  # drifted parents too
            a, b = active_mutation(a, fast, **kw), _reference_active_mutation(b, slow, **kw)
            assert a.nodes == b.nodes and (a is parent) == (b is parent), label
            assert type(a) is type(b) and a.max_size == b.max_size
            assert fast.getstate() == slow.getstate(), label


def _ranked(rank: int, crowd: float) -> Any:
    return SimpleNamespace(fitness=SimpleNamespace(rank=rank, crowding_dist=crowd))


@pytest.mark.parametrize("size", [2, 3])
def test_a_tournament_prefers_the_lower_rank_then_the_larger_crowding_distance(
        size: int) -> None:
    """The crowded comparison (Deb et al. 2002): rank decides; at equal rank the larger
    crowding distance (the less crowded) wins; at equal both, either, by a coin."""
    front, second = _ranked(0, 0.1), _ranked(1, 9.0)
    assert {id(x) for x in tournament([second, front], 40, random.Random(1), size=size)} \
        == {id(front)}
    lonely, crowded = _ranked(0, 3.0), _ranked(0, 0.2)
    assert {id(x) for x in tournament([crowded, lonely], 40, random.Random(2), size=size)} \
        == {id(lonely)}
    a, b = _ranked(0, 1.0), _ranked(0, 1.0)
    assert {id(x) for x in tournament([a, b], 40, random.Random(3), size=size)} \
        == {id(a), id(b)}
    # a tournament of the whole population always takes the best (rank 0, least crowded)
    pop = [_ranked(r, c) for r, c in [(0, 1.0), (1, 2.0), (0, 0.5), (2, 9.0), (1, 1.0)]]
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
    assert len(prints) == 8 and len(set(prints)) == len(prints)  # one per fingerprint
    paper = (Evolution if schedule == "generational" else AsyncEvolution)(
        _config(schedule=schedule)).run()
    paper_prints = [key_fingerprint(ind.key) for ind in paper.population]
    assert len(set(paper_prints)) < len(paper_prints)  # the paper's keeps copies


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


# ----------------------------------------------------------------------------- relative mutation
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_relative_mutation_changes_the_active_part_and_nothing_else(seed: int) -> None:
    rng = random.Random(seed)
    parent = pad(get_loss("sac"), rng, 40) if seed % 2 else random_graph(rng, size=30)
    child = relative_mutation(parent, rng)
    assert child.is_consistent
    assert active_part(child) != active_part(parent)
    inactive = set(parent.op_indices) - parent.active()
    assert all(child.nodes[i] == parent.nodes[i] for i in inactive)  # only active genes move


def test_relative_count_is_app_b_share_of_the_active_graph() -> None:
    assert [relative_count(c, 12) for c in NODE_COUNTS] == [1, 1, 1, 2, 3]
    assert [relative_count(c, 60) for c in NODE_COUNTS] == list(NODE_COUNTS)  # App. B itself
    assert relative_count(16, 2) == 1 and relative_count(16, 1000) == 267
    assert get_mutation("relative") is relative_mutation
    assert EvolutionConfig(mutation="relative").mutation == "relative"


# ----------------------------------------------------------------------------- (1 + lambda)-ES
def _es_individuals() -> type:
    return deap_classes([-1.0], base_class=list)


def _scripted_es(scores: list[float], lam: int = 1) -> tuple[OnePlusLambda[Any], list[Any]]:
    """An ES whose k-th evaluated individual gets ``scores[k]`` (minimized)."""
    ind = _es_individuals()
    made: list[Any] = []

    def evaluate(batch: Any) -> None:
        for x in batch:
            x.fitness.values = (scores[len(made)],)
            made.append(x)

    return OnePlusLambda(lam=lam, evaluate=evaluate, mutate=lambda p: ind([*p, 0])), made


def test_es_neutral_drift_an_equal_offspring_replaces_its_parent() -> None:
    es, made = _scripted_es([1.0, 1.0, 2.0, 0.5])
    es.run([_es_individuals()([0])], generations=3)
    # gen 1: equal (1.0) -> replaces (drift); gen 2: worse (2.0) -> kept; gen 3: better -> replaces
    assert es.parent is made[3] and (es.replacements, es.neutral) == (2, 1)
    assert [row["nevals"] for row in es.logbook] == [1, 1, 1, 1]


def test_es_takes_the_first_best_offspring_and_stops_on_its_budget() -> None:
    es, made = _scripted_es([3.0, 2.0, 1.0, 1.0, 5.0, 5.0, 5.0], lam=3)
    result = es.run([_es_individuals()([0])], stop=lambda: len(made) >= 4)
    assert result.population == [made[2]] and result.generation == 1
    with pytest.raises(ValueError, match="lambda"):
        OnePlusLambda(lam=0, evaluate=print, mutate=print)


def test_the_generic_loop_finds_nguyen_1_through_the_public_api() -> None:
    """x^3 + x^2 + x (Nguyen-1, 20 points on [-1, 1]) by the library's (1 + 4)-ES with active
    mutation on 16-node symbolic graphs, at most 2,000 evaluations (seed 5 needs 1,076; about
    one seed in six succeeds at this budget); deterministic by seed."""
    import metapg_gp
    from metapg_gp.genome.compile import CompiledGraph
    from metapg_gp.search.loop import graph_mutation, random_population
    from primitives.symbolic import RegressionContext, register_symbolic, regression_errors

    register_symbolic()
    ctx = RegressionContext.from_points([-1 + 2 * k / 19 for k in range(20)])
    target = ctx.x**3 + ctx.x**2 + ctx.x
    ind = deap_classes([-1.0, -1.0])

    def search(seed: int) -> tuple[int, Any]:
        rng, found, count = random.Random(seed), [], [0]

        def evaluate(batch: Any) -> None:
            for g in batch:
                count[0] += 1
                errors = regression_errors(CompiledGraph(g).output("y", ctx), target)
                g.fitness.values = (min(errors.rmse, 1e10), float(len(g.active())))
                if errors.max_abs < 1e-9:
                    found.append(g)

        es: OnePlusLambda[Any] = metapg_gp.OnePlusLambda(
            lam=4, evaluate=evaluate, mutate=graph_mutation(ind, rng, "active"))
        es.run(random_population(4, rng, ind, language="symbolic", size=16),
               stop=lambda: bool(found), generations=500)
        return count[0], found[0] if found else None

    first, again = search(5), search(5)
    assert first[1] is not None and first[0] <= 2004
    assert first[0] == again[0] and first[1] == again[1]  # same seed, same run
