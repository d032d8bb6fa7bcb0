"""LossGraph: random graphs, consistency, JSON and tree round trips, padding, mutation."""

from __future__ import annotations

import collections
import functools
import random

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from metapg_gp.genome.compile import compile_graph
from metapg_gp.genome.fingerprint import fingerprint
from metapg_gp.genome.graph import (
    GraphError,
    LossGraph,
    Node,
    arg_kinds_of,
    infer_shapes,
    update_shapes,
)
from metapg_gp.genome.mutation import (
    mutate,
    mutate_with_plan,
    sample_plan,
)
from metapg_gp.genome.sampling import pad, random_graph, random_node
from metapg_gp.genome.trees import canonical, from_trees, to_trees
from metapg_gp.language.kinds import DUMMY_SIZES, concrete
from metapg_gp.language.nets import LossInputs, MLPNetworks
from metapg_gp.zoo import ZOO, sac

# Property tests over random graphs: a bounded, reproducible set of examples (derandomized,
# no example database), each graph drawn from its seed.
PROPERTY = settings(max_examples=150, deadline=None, derandomize=True, database=None)
SEEDS = st.integers(0, 2**32 - 1)


@functools.cache
def _batch() -> tuple[MLPNetworks, LossInputs]:
    torch.manual_seed(0)
    B, S, A, K = (DUMMY_SIZES[d] for d in "BSAK")
    nets = MLPNetworks(S, A, (16,), K)
    done = (torch.rand(B, 1) < 0.2).float()
    batch = LossInputs(torch.randn(B, S), torch.rand(B, A) * 2 - 1, torch.randn(B, 1),
                       torch.randn(B, S), 0.99 * (1 - done))
    return nets, batch


@PROPERTY
@given(seed=SEEDS, size=st.integers(12, 60), consistent=st.booleans())
def test_random_graphs_compile_or_are_rejected(seed: int, size: int, consistent: bool) -> None:
    """A consistent graph compiles, each output has its inferred shape and non-finite losses
    are flagged by the fingerprint; an inconsistent graph is rejected by both."""
    g = random_graph(random.Random(seed), size=size, consistent=consistent)
    if not g.is_consistent:
        with pytest.raises(GraphError, match="inconsistent"):
            compile_graph(g)
        assert not fingerprint(g).valid
        return
    nets, batch = _batch()
    B, A = DUMMY_SIZES["B"], DUMMY_SIZES["A"]
    compiled = compile_graph(g)
    noise = compiled.noise((), B, A, generator=torch.Generator().manual_seed(seed))
    for out, idx in g.output_indices.items():
        arg = g.nodes[idx].args[0]
        value = compiled.loss_values(out, nets, batch, noise)[arg]
        assert tuple(value.shape) == concrete(g.shapes[arg])
    if not all(torch.isfinite(x) for x in compiled(nets, batch, noise)):
        assert not fingerprint(g).valid, "non-finite losses must be flagged"


def test_random_graphs_mix_consistent_and_inconsistent() -> None:
    """The generator gives both kinds, so the property above sees both."""
    rng = random.Random(1234)
    counts = collections.Counter(
        random_graph(rng, size=rng.randint(12, 60), consistent=k % 2 == 0).is_consistent
        for k in range(300))
    assert counts[False] > 15 and counts[True] > 200, counts


def test_json_round_trip_zoo(zoo_name: str) -> None:
    g = ZOO[zoo_name]()
    back = LossGraph.from_json(g.to_json())
    assert back == g and back.max_size == g.max_size and back.name == g.name


@settings(PROPERTY, max_examples=100)
@given(seed=SEEDS)
def test_json_round_trip_random(seed: int) -> None:
    g = random_graph(random.Random(seed))
    back = LossGraph.from_json(g.to_json())
    assert back == g and back.max_size == g.max_size and back.name == g.name


def test_tree_round_trip(zoo_name: str) -> None:
    g = ZOO[zoo_name]()
    assert from_trees(to_trees(g), max_size=g.max_size, name=g.name) == g


@settings(PROPERTY, max_examples=100)
@given(seed=SEEDS)
def test_tree_round_trip_random_graphs_is_canonical(seed: int) -> None:
    g = random_graph(random.Random(seed))
    c = canonical(g)
    assert from_trees(to_trees(c)) == c
    assert {str(t) for t in to_trees(c).values()} == {str(t) for t in to_trees(g).values()}
    if not any(g.nodes[i].op == "sample" for i in g.active()):
        # Without sample nodes hash-consing cannot change noise sharing: same losses.
        nets, batch = _batch()
        lg, lc = compile_graph(g)(nets, batch, None), compile_graph(c)(nets, batch, None)
        for x, y in zip(lg, lc):
            torch.testing.assert_close(x, y, equal_nan=True)


def test_padding_keeps_losses_and_fills_to_size() -> None:
    g = sac()
    p = pad(g, random.Random(0), 60)
    assert len(p) == 60 and p.is_consistent
    assert canonical(p) == g
    assert fingerprint(p).digest == fingerprint(g).digest
    assert pad(g, random.Random(1), 60) != p  # different padding for different draws


def test_malformed_graphs_raise_one_line_errors() -> None:
    good = sac().to_dict()
    cases = [
        ({"nodes": "x"}, "'nodes' list"),
        ({**good, "nodes": good["nodes"][:3]}, "at least"),
        ({**good, "nodes": [*good["nodes"][:8], {"op": "nope", "args": []}, *good["nodes"][8:]]},
         "unknown op"),
        ({**good, "nodes": [*good["nodes"][:8], {"op": "sin", "args": [99]},
                            *good["nodes"][8:]]}, "earlier"),
        ({**good, "nodes": [*good["nodes"][:8], {"op": "sin", "args": [0]}, *good["nodes"][8:]]},
         "expected Tensor"),
    ]
    for data, message in cases:
        with pytest.raises(GraphError, match=message) as info:
            LossGraph.from_dict(data)
        assert "\n" not in str(info.value)
    with pytest.raises(GraphError, match="malformed graph JSON"):
        LossGraph.from_json("{not json")
    too_big = pad(sac(), random.Random(0), 60)
    with pytest.raises(GraphError, match="max_size"):
        LossGraph(too_big.nodes, max_size=40)


def test_inconsistent_shapes_are_reported() -> None:
    nodes = list(sac().nodes)
    # critic_loss := s + a  ([B,S] with [B,A] cannot broadcast)
    bad = LossGraph([*nodes[:-2], Node("add2", (3, 5)), nodes[-2],
                     Node("critic_loss", (len(nodes) - 2,))])
    assert not bad.is_consistent and "cannot broadcast" in bad.errors()[0]


def test_mutation_plan_distribution() -> None:
    rng = random.Random(2022)
    n = 40_000
    plans = [sample_plan(rng) for _ in range(n)]
    node = [p for p in plans if p.kind == "node"]
    assert abs(len(node) / n - 0.5) < 0.01
    counts = collections.Counter(p.count for p in node)
    # App. B: 1, 2, 4, 8, 16 nodes with 50 %, 25 %, 12.5 %, 6.25 %, 6.25 % (stated literally)
    paper = {1: 0.5, 2: 0.25, 4: 0.125, 8: 0.0625, 16: 0.0625}
    assert set(counts) == set(paper)
    for c, prob in paper.items():
        assert abs(counts[c] / len(node) - prob) < 0.012, (c, counts[c] / len(node))
    assert all(p.count == 1 for p in plans if p.kind == "edge")


def test_mutants_are_consistent_and_change_what_the_plan_says() -> None:
    rng = random.Random(7)
    parent = pad(sac(), rng, 60)
    changed = 0
    for _ in range(300):
        plan = sample_plan(rng)
        child = mutate_with_plan(parent, rng, plan)
        assert child.is_consistent and len(child) == len(parent)
        diff = [i for i, (a, b) in enumerate(zip(parent.nodes, child.nodes)) if a != b]
        if child == parent:
            continue
        changed += 1
        if plan.kind == "edge":
            assert len(diff) == 1 and parent.nodes[diff[0]].op == child.nodes[diff[0]].op
        else:
            assert len(diff) <= plan.count
            assert all(i in parent.op_indices for i in diff)
    assert changed > 250
    digests = {fingerprint(mutate(parent, rng)).digest for _ in range(100)} - {None}
    assert len(digests) > 5  # mutants of SAC are mostly trainable, and differ
    assert mutate(parent, random.Random(0)) == mutate(parent, random.Random(0))  # seeded


def test_exponential_trees_are_refused() -> None:
    from metapg_gp.genome.trees import to_trees
    from metapg_gp.zoo import GraphBuilder

    b = GraphBuilder()
    x = b.r
    for _ in range(30):
        x = b.op("add2", x, x)  # a 2^30-leaf tree as a 30-node DAG
    nodes = [*b.nodes, Node("policy_loss", (x,)), Node("critic_loss", (x,))]
    g = LossGraph(nodes)
    with pytest.raises(GraphError, match="more than"):
        to_trees(g)


def test_a_copy_of_the_same_node_tuple_shares_the_checks_of_its_base() -> None:
    g = pad(sac(), random.Random(0), 30)
    g.errors()  # derive shapes and active sets on the original
    copy = LossGraph(g.nodes, max_size=g.max_size, language=g.language, base=g)
    assert copy == g and copy.active() is g.active() and copy.shapes is g.shapes
    broken = list(g.nodes)
    broken[-1] = Node(broken[-1].op, (len(broken) - 1,))  # an output pointing at an output
    with pytest.raises(GraphError, match="must point at an earlier"):
        LossGraph(broken, max_size=g.max_size, language=g.language, base=g)
    with pytest.raises(GraphError, match="more than max_size"):  # another limit: checked
        LossGraph(g.nodes, max_size=len(g) - 1, language=g.language, base=g)


def _edited(g: LossGraph, rng: random.Random) -> list[Node]:
    """``g``'s nodes with one to three random edits, valid or not: an operation replaced by a
    random node of its kind or of any kind (its arity and kind may change; shapes may no
    longer fit), an argument re-pointed at an earlier node of any kind or anywhere (a later
    node, an output, out of range), now and then an input or output renamed."""
    nodes = list(g.nodes)
    n_in, stop = g.n_inputs, g.op_indices.stop
    for _ in range(rng.randint(1, 3)):
        if rng.random() < 0.05:
            i = rng.choice([*range(n_in), *range(stop, len(nodes))])
            nodes[i] = Node(rng.choice(g.pset.input_names), nodes[i].args)
            continue
        i = rng.randrange(n_in, len(nodes))
        node = nodes[i]
        if i >= stop or rng.random() < 0.5:
            args = list(node.args)
            args[rng.randrange(len(args))] = (rng.randrange(i) if rng.random() < 0.8
                                              else rng.randrange(-1, len(nodes) + 1))
            nodes[i] = Node(node.op, tuple(args))
        else:
            kind = g.kind(i) if rng.random() < 0.5 else None
            nodes[i] = random_node(g.nodes[:i], rng, language=g.language, out_kind=kind,
                                   consistent=rng.random() < 0.5)
    return nodes


@PROPERTY
@given(seed=SEEDS, size=st.integers(12, 40))
def test_a_graph_made_from_a_base_is_checked_as_a_whole_graph_is(seed: int, size: int) -> None:
    """Only the nodes that differ from the base are checked again and shapes are inferred
    from the first of them on: the outcome (the error, or the shapes and consistency errors)
    is the whole check's, for valid and invalid edits alike."""
    rng = random.Random(seed)
    g = random_graph(rng, size=size)
    if rng.random() < 0.5:
        g.errors()  # the base's shapes known: the child starts from their prefix
    nodes = _edited(g, rng)
    try:
        whole = LossGraph(nodes, max_size=g.max_size, language=g.language)
    except GraphError as exc:
        with pytest.raises(GraphError) as caught:
            g.replace(nodes)
        assert str(caught.value) == str(exc)
        return
    child = g.replace(nodes)
    assert child == whole
    assert (child.shapes, child.errors(), child.active()) == \
        (whole.shapes, whole.errors(), whole.active())
    twin = LossGraph(child.nodes, max_size=g.max_size, language=g.language, base=child)
    assert twin.shapes == whole.shapes  # a copy before its base derived its shapes


def test_a_pickled_graph_derives_again_what_it_cached() -> None:
    import pickle

    g = pad(sac(), random.Random(1), 30)
    expected = (g.active(), g.errors(), dict(g.output_indices), g.shapes)
    state = g.__getstate__()
    assert not {"pset", "output_indices", "_active", "_shape_info"} & set(state)
    back = pickle.loads(pickle.dumps(g))
    assert (back.active(), back.errors(), dict(back.output_indices), back.shapes) == expected
    assert back.pset is g.pset


@PROPERTY
@given(seed=SEEDS, size=st.integers(12, 40))
def test_shapes_updated_after_a_node_changes_are_those_inferred_anew(seed: int,
                                                                     size: int) -> None:
    """``update_shapes`` (active mutation's bookkeeping) gives what ``infer_shapes`` gives
    from scratch, over a run of random node and edge replacements, consistent or not."""
    rng = random.Random(seed)
    g = random_graph(rng, size=size, consistent=rng.random() < 0.5)
    nodes = list(g.nodes)
    upto = rng.randint(g.n_inputs, len(nodes))
    shapes, errors = infer_shapes(nodes[:upto], g.pset)
    for _ in range(5):
        i = rng.randrange(g.n_inputs, g.op_indices.stop)
        if rng.random() < 0.5:
            nodes[i] = random_node(nodes[:i], rng, language=g.language, out_kind=g.kind(i),
                                   consistent=rng.random() < 0.5)
        elif nodes[i].args:
            k = rng.randrange(len(nodes[i].args))
            kind = arg_kinds_of(nodes[i].op, g.pset)[k]
            args = list(nodes[i].args)
            args[k] = rng.choice([j for j in range(i) if g.kind(j) is kind])
            nodes[i] = Node(nodes[i].op, tuple(args))
        if i < len(shapes):
            update_shapes(nodes, g.pset, shapes, errors, i)
        assert (shapes, errors) == infer_shapes(nodes[:upto], g.pset)
