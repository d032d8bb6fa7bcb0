"""The cone crossover of loss graphs (:mod:`metapg_gp.genome.crossover`) and the NSGA-II loop's
crossover option: the child denotes the receiver's expression with one node's expression
replaced by the donor's, it is consistent, within the size limit, and mutation-only runs draw
nothing more."""

from __future__ import annotations

import random
from collections.abc import Sequence
from typing import Any

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from metapg_gp.genome.crossover import cone, cone_crossover, graft, trim
from metapg_gp.genome.graph import LossGraph, Node
from metapg_gp.genome.sampling import pad, random_graph
from metapg_gp.search.loop import NSGA2Loop, graph_crossover, graph_mutation, random_population
from metapg_gp.search.nsga import deap_classes
from metapg_gp.zoo import ZOO, get_loss


@pytest.fixture(autouse=True, scope="module")
def _symbolic() -> None:
    from primitives.symbolic import register_symbolic

    register_symbolic()


def expr(nodes: Sequence[Node], k: int, sub: dict[int, str] | None = None) -> str:
    """The expression node ``k`` denotes, as text (``sub`` replaces nodes' expressions)."""
    if sub and k in sub:
        return sub[k]
    nd = nodes[k]
    if not nd.args:
        return nd.op
    return f"{nd.op}({', '.join(expr(nodes, a, sub) for a in nd.args)})"


def outputs(graph: LossGraph) -> list[str]:
    return [expr(graph.nodes, k) for k in graph.output_indices.values()]


def pair(seed: int) -> tuple[LossGraph, LossGraph]:
    """Two graphs of one language: random symbolic ones, or padded zoo losses."""
    rng = random.Random(seed)
    if seed % 2:
        return tuple(random_graph(rng, size=16, language="symbolic") for _ in range(2))  # type: ignore[return-value]
    names = sorted(ZOO)
    return (pad(get_loss(rng.choice(names)), rng, 60), pad(get_loss(rng.choice(names)), rng, 60))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), pick=st.integers(0, 10_000))
def test_graft_replaces_exactly_one_nodes_expression(seed: int, pick: int) -> None:
    """Every output of graft(r, i, d, j) denotes r's expression with node i's replaced by
    d's node j's, and node i stays (inactive) in the child."""
    receiver, donor = pair(seed)
    ops_r = list(receiver.op_indices)
    i = ops_r[pick % len(ops_r)]
    ops_d = [j for j in donor.op_indices if donor.kind(j) is receiver.kind(i)]
    assume(ops_d)
    j = ops_d[(pick // 7) % len(ops_d)]
    nodes = graft(receiver, i, donor, j)
    child = LossGraph(nodes, max_size=len(nodes), language=receiver.language)
    want = [expr(receiver.nodes, k, {i: expr(donor.nodes, j)})
            for k in receiver.output_indices.values()]
    assert outputs(child) == want
    shift = len(cone(donor, j))
    assert child.nodes[i + shift] == receiver.nodes[i] and i + shift not in child.active()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_trim_removes_inactive_nodes_only(seed: int) -> None:
    rng = random.Random(seed)
    graph = pad(get_loss("sac"), rng, 60)
    n_in, n_out = graph.n_inputs, len(graph.pset.outputs)
    active_ops = sum(k >= n_in for k in graph.active())
    size = n_in + active_ops + n_out + rng.randint(0, 10)
    out = trim(graph.nodes, n_in, n_out, size, rng)
    assert out is not None and len(out) <= size
    assert outputs(graph.replace(out)) == outputs(graph)
    assert trim(graph.nodes, n_in, n_out, n_in + n_out, rng) is None  # SAC's active part


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_crossover_child_is_consistent_and_fits(seed: int) -> None:
    receiver, donor = pair(seed)
    rng = random.Random(seed)
    child = cone_crossover(receiver, donor, rng)
    assert child.is_consistent and len(child) <= receiver.max_size
    assert child.language == receiver.language and child.max_size == receiver.max_size


def test_crossover_can_hand_over_a_whole_critic_loss() -> None:
    """With the paper's two outputs, a child may take the donor's whole critic loss and keep
    the receiver's policy loss (the node the critic output reads, replaced)."""
    rng = random.Random(0)
    receiver, donor = pad(get_loss("sac"), rng, 60), pad(get_loss("walker_perf"), rng, 60)
    policy, critic = outputs(receiver)
    seen = {tuple(outputs(cone_crossover(receiver, donor, rng))) for _ in range(400)}
    assert (policy, outputs(donor)[1]) in seen
    assert len(seen) > 10


def test_crossover_gives_back_the_receiver_when_nothing_fits() -> None:
    rng = random.Random(0)
    receiver = random_graph(rng, size=16, language="symbolic")
    while [k for k in receiver.active() if k >= receiver.n_inputs]:
        receiver = random_graph(rng, size=16, language="symbolic")  # output reads an input
    donor = random_graph(rng, size=16, language="symbolic")
    assert cone_crossover(receiver, donor, rng) is receiver
    with pytest.raises(ValueError, match="crossover between languages"):
        cone_crossover(get_loss("sac"), donor, rng)


# ---------------------------------------------------------------------------- the loop option
def test_graph_crossover_falls_back_to_a_mutant() -> None:
    """When no node fits, the loop's crossover gives the receiver's mutant, never a clone."""
    rng = random.Random(2)
    individual = deap_classes([-1.0, -1.0])
    receiver = random_graph(rng, size=16, language="symbolic")
    while [k for k in receiver.active() if k >= receiver.n_inputs]:
        receiver = random_graph(rng, size=16, language="symbolic")
    mutants: list[Any] = []
    mutate = graph_mutation(individual, rng, "active")

    def counted(p: Any) -> Any:
        mutants.append(mutate(p))
        return mutants[-1]

    child = graph_crossover(individual, rng, counted)(
        receiver, random_graph(rng, size=16, language="symbolic"))
    assert mutants == [child] and isinstance(child, individual) and not child.fitness.valid


def _loop(seed: int, cxpb: float | None) -> tuple[NSGA2Loop[Any], list[str]]:
    rng = random.Random(seed)
    individual = deap_classes([-1.0, -1.0])
    mutate = graph_mutation(individual, rng, "active")
    made: list[str] = []

    def counted_mutate(p: Any) -> Any:
        made.append("mutation")
        return mutate(p)

    cross = graph_crossover(individual, rng, mutate)

    def counted_cross(a: Any, b: Any) -> Any:
        made.append("crossover")
        return cross(a, b)

    def evaluate(batch: Sequence[Any]) -> None:
        for ind in batch:
            ind.fitness.values = (float(len(outputs(ind)[0])), float(len(ind.active())))

    kw: dict[str, Any] = {} if cxpb is None else {"crossover": counted_cross, "cxpb": cxpb}
    loop: NSGA2Loop[Any] = NSGA2Loop(mu=8, evaluate=evaluate, mutate=counted_mutate, rng=rng,
                                     **kw)
    loop.run(random_population(8, rng, individual, language="symbolic", size=16),
             generations=3)
    return loop, made


def test_no_crossover_draws_nothing_more() -> None:
    """cxpb 0 (or no crossover) is the mutation-only loop: the same offspring, draw for
    draw."""
    (plain, m1), (zero, m2) = _loop(3, None), _loop(3, 0.0)
    assert m1 == m2 and set(m1) == {"mutation"}
    assert [outputs(i) for i in plain.population] == [outputs(i) for i in zero.population]


def test_crossover_share_of_offspring() -> None:
    _, made = _loop(4, 1.0)
    assert set(made) == {"crossover"}
    _, made = _loop(4, 0.5)
    assert 0.3 < made.count("crossover") / len(made) < 0.7
    with pytest.raises(ValueError, match="crossover share"):
        NSGA2Loop(mu=2, evaluate=lambda b: None, mutate=lambda p: p, rng=random.Random(),
                  crossover=lambda a, b: a, cxpb=1.5)


# ---------------------------------------------------------------------------- the loss evolution
def _evolution_config(**kw: Any) -> Any:
    from metapg_gp.search.config import SURROGATE_EVALUATOR, EvolutionConfig

    base: dict[str, Any] = {"population": 8, "generations": 3, "seed": 5,
                            "evaluator": SURROGATE_EVALUATOR}
    return EvolutionConfig(**{**base, **kw})


@pytest.mark.parametrize("schedule", ["generational", "async"])
def test_evolution_makes_crossover_offspring_reproducibly(schedule: str) -> None:
    from metapg_gp.search.schedule import loop_class

    cfg = _evolution_config(crossover=0.5, schedule=schedule)
    runs = []
    for _ in range(2):
        evo = loop_class(cfg)(cfg)
        made = []
        cross = evo.loop.crossover

        def counted(a: Any, b: Any, cross: Any = cross, made: list[int] = made) -> Any:
            made.append(1)
            return cross(a, b)

        evo.loop.crossover = counted
        result = evo.run()
        runs.append(([i.key for i in result.population], len(made)))
    assert runs[0] == runs[1] and runs[0][1] > 3  # same seed, same run; crossover was used


def test_crossover_resumes_as_the_uninterrupted_run(tmp_path: Any) -> None:
    from metapg_gp.search.evolve import Callback, Evolution
    from metapg_gp.search.schedule import resume_run
    from metapg_gp.search.store import RunStore

    class Crash(Callback):
        def on_record(self, evo: Any, outcome: Any) -> None:
            if evo.generation == 2 and outcome.source == "evaluated":
                raise KeyboardInterrupt

    cfg = _evolution_config(crossover=0.5, generations=4)
    ref = Evolution(cfg).run()
    with RunStore.create(tmp_path / "r", cfg.to_dict()) as store:
        with pytest.raises(KeyboardInterrupt):
            Evolution(cfg, store=store, callbacks=[Crash()]).run()
    with RunStore.open(tmp_path / "r") as store:
        res = resume_run(store).run()
    assert [i.key for i in res.population] == [i.key for i in ref.population]


def test_crossover_is_a_config_setting_with_one_line_errors() -> None:
    from metapg_gp.errors import ConfigError
    from metapg_gp.search.config import EvolutionConfig

    cfg = EvolutionConfig.from_dict({"crossover": 0.25})
    assert cfg.crossover == 0.25 and EvolutionConfig.from_dict(cfg.to_dict()) == cfg
    assert EvolutionConfig().crossover == 0.0  # the paper: mutation only
    with pytest.raises(ConfigError, match=r"crossover must be a share in \[0, 1\], got 1.5"):
        EvolutionConfig(crossover=1.5)
    with pytest.raises(ConfigError, match="'crossover' must be a number"):
        EvolutionConfig.from_dict({"crossover": "half"})
