"""Mutation of loss graphs (paper App. B, "Mutation"; docs/design.md "The genome").

50% node mutation, 50% edge mutation. Node mutation replaces 1, 2, 4, 8 or 16 operation nodes
with probabilities 1/2, 1/4, 1/8, 1/16, 1/16 by random ops with type-valid arguments; edge
mutation re-points one argument of one node (operation or output) to another earlier node of
the same kind. A mutant must be consistent; the random choices are retried (bounded) and the
parent is returned unchanged when no consistent mutant is found.

:func:`active_mutation` is the Cartesian GP practice (Goldman & Punch 2013, "Length bias and
search limitations in Cartesian genetic programming", the *single* strategy): one-node and
one-edge steps are applied until one changes the active part of the graph, so that no
offspring is a clone of its parent's expression because it only touched inactive nodes;
the inactive changes made on the way are kept (neutral genetic drift).

:func:`relative_mutation` sizes App. B's node mutation to the genome's *active* size: App. B's
1-16 nodes were drawn for 60- and 80-node graphs (paper Sec. 3.1), where 16 nodes are a quarter
of the genome, while a small graph with a dozen active nodes would have most of its expression
rewritten. It keeps App. B's distribution as a fraction of a reference graph of
:data:`REFERENCE_SIZE` nodes and applies that fraction to the active operation nodes (the
mutation rate as a share of the genes, Miller & Smith 2006, "Redundancy and computational
efficiency in Cartesian genetic programming"), choosing only active nodes and edges, so every
offspring differs from its parent in its expression's structure (as in Goldman & Punch 2013).
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from metapg_gp.genome.graph import (
    LossGraph,
    Node,
    arg_kinds_of,
    update_shapes,
)
from metapg_gp.genome.sampling import (
    PrefixInfo,
    consistent_below,
    consistent_pools,
    draw_node,
    random_node,
)
from metapg_gp.language.kinds import Shape

NODE_MUTATION_PROB = 0.5
NODE_COUNTS = (1, 2, 4, 8, 16)
NODE_COUNT_PROBS = (0.5, 0.25, 0.125, 0.0625, 0.0625)
REFERENCE_SIZE = 60
"""The graph size App. B's node counts are a share of (the paper's RWRL/Gym ``max_size``)."""


@dataclass(frozen=True)
class MutationPlan:
    """What a mutation does: ``kind`` is ``"node"`` or ``"edge"``; ``count`` nodes or 1 edge."""

    kind: str
    count: int


def sample_plan(rng: random.Random) -> MutationPlan:
    """Draw a mutation plan with the App. B probabilities."""
    if rng.random() < NODE_MUTATION_PROB:
        return MutationPlan("node", rng.choices(NODE_COUNTS, NODE_COUNT_PROBS)[0])
    return MutationPlan("edge", 1)


def _node_mutation(graph: LossGraph, rng: random.Random, count: int) -> LossGraph:
    nodes = list(graph.nodes)
    targets = sorted(rng.sample(list(graph.op_indices), min(count, len(graph.op_indices))))
    for i in targets:
        nodes[i] = random_node(nodes[:i], rng, language=graph.language, out_kind=graph.kind(i))
    return graph.replace(nodes)


def _edge_mutation(graph: LossGraph, rng: random.Random,
                   where: Sequence[int] | None = None) -> LossGraph | None:
    """Re-point one argument of a node of ``where`` (default: every operation and output)."""
    if where is None:
        where = range(graph.n_inputs, len(graph))
    slots = [(i, k) for i in where for k in range(len(graph.nodes[i].args))]
    if not slots:
        return None
    i, k = rng.choice(slots)
    node = graph.nodes[i]
    kind = graph.arg_kinds(i)[k]
    last = min(i, graph.op_indices.stop)
    pool = [j for j in range(last) if graph.kind(j) is kind and j != node.args[k]
            and graph.shape_ok(j)]
    if not pool:
        return None
    args = list(node.args)
    args[k] = rng.choice(pool)
    nodes = list(graph.nodes)
    nodes[i] = Node(node.op, tuple(args))
    return graph.replace(nodes)


def mutate_with_plan(graph: LossGraph, rng: random.Random, plan: MutationPlan, *,
                     max_tries: int = 100) -> LossGraph:
    """Apply ``plan``; retry until the mutant is consistent, else return ``graph``."""
    for _ in range(max_tries):
        child = (_node_mutation(graph, rng, plan.count) if plan.kind == "node"
                 else _edge_mutation(graph, rng))
        if child is not None and child.is_consistent:
            return child
    return graph


def mutate(graph: LossGraph, rng: random.Random, *, max_tries: int = 100) -> LossGraph:
    """One App. B mutation of ``graph`` (a new graph; ``graph`` is not modified)."""
    return mutate_with_plan(graph, rng, sample_plan(rng), max_tries=max_tries)


def active_part(graph: LossGraph) -> tuple[tuple[int, Node], ...]:
    """The nodes the outputs reach, with their positions, and the output nodes: two graphs
    with the same active part compute the same losses whatever their inactive nodes are."""
    keep = sorted(graph.active() | set(graph.output_indices.values()))
    return tuple((i, graph.nodes[i]) for i in keep)


def active_mutation(graph: LossGraph, rng: random.Random, *, max_steps: int | None = None,
                    max_tries: int = 100) -> LossGraph:
    """Mutate ``graph`` until its active part changes (Goldman & Punch 2013, "single").

    Each step is a consistent App. B mutation of the smallest size: one node replaced (with
    probability :data:`NODE_MUTATION_PROB`) or one edge re-pointed. Steps accumulate; the
    first mutant whose :func:`active_part` differs from ``graph``'s is returned.

    A step that changes an inactive node is applied to the node list without building and
    checking a graph (CGP implementations re-decode only when an active gene is hit); the
    result and the draws are those of :func:`mutate_with_plan` step by step (see below).

    Args:
        graph: The parent (not modified).
        rng: The random source.
        max_steps: Steps before giving up (default: 4 x the number of nodes); the last
            consistent mutant is then returned (its active part equal to the parent's).
        max_tries: Draws per step until it is consistent (as :func:`mutate_with_plan`).
    """
    # Step by step, each draw of _node_mutation(count=1) or _edge_mutation is built by
    # LossGraph.replace, kept when consistent, and ends the search when its active part
    # changed. A draw that changes only an operation node no output reaches needs none of it:
    # - the graph is valid (random_node keeps the node's kind and draws earlier arguments of
    #   the kinds its op takes; an edge moves to an earlier input or operation of the
    #   argument's kind), so replace never raises;
    # - the active set and the active part are the current mutant's, hence the parent's (the
    #   search goes on only while they are), so the search goes on;
    # - consistency looks only at active nodes and outputs, whose shapes depend only on
    #   active nodes: the draw is consistent exactly when the parent is. It is kept when the
    #   parent is consistent and retried when not, as step by step.
    # The draws are the same calls on the same node lists: node kinds never change (node
    # mutation keeps them), shapes start as the parent's and are kept up to date by
    # update_shapes when a node changes, as LossGraph's shape_ok and random_node's prefix
    # compute them, and the edge step's slots are listed again only after a node step
    # (arities change only there).
    before = active_part(graph)
    active = graph.active()
    consistent = graph.is_consistent
    pset = graph.pset
    kinds = [graph.kind(i) for i in range(len(graph))]
    op_list = list(graph.op_indices)
    stop = graph.op_indices.stop
    where = range(graph.n_inputs, len(graph))
    nodes = list(graph.nodes)
    shapes: list[Shape | None] = list(graph.shapes)  # of the current mutant's nodes
    errors = dict(graph.shape_errors)  # its inconsistent nodes
    pools = consistent_pools(kinds, errors)  # its consistent nodes of each kind, ascending
    changed = False
    slots: list[tuple[int, int]] | None = None  # the edge mutation's (node, argument) choices

    def accept(new: list[Node], i: int, node_step: bool) -> None:
        """Make ``new`` (``nodes`` changed at ``i`` by a node or an edge step) the current
        mutant."""
        nonlocal nodes, changed, slots, pools
        nodes, changed = new, True
        if update_shapes(nodes, pset, shapes, errors, i):
            pools = consistent_pools(kinds, errors)
        if node_step:
            slots = None  # the node's arity may differ

    for _ in range(max_steps if max_steps is not None else 4 * len(graph)):
        node_step = rng.random() < NODE_MUTATION_PROB
        for _ in range(max_tries):
            if node_step:  # _node_mutation(count=1)
                if not op_list:
                    i, new = len(nodes), list(nodes)  # no operation: the draw is the graph
                else:
                    i = rng.sample(op_list, 1)[0]
                    info = PrefixInfo.known(kinds, shapes, pools, i)
                    new = list(nodes)
                    new[i] = draw_node(info, pset, rng, out_kind=kinds[i])
            else:  # _edge_mutation
                if slots is None:
                    slots = [(i, k) for i in where for k in range(len(nodes[i].args))]
                if not slots:
                    continue
                i, k = rng.choice(slots)
                node = nodes[i]
                kind = arg_kinds_of(node.op, pset)[k]
                last = min(i, stop)
                pool = [j for j in consistent_below(pools, kind, last) if j != node.args[k]]
                if not pool:
                    continue
                args = list(node.args)
                args[k] = rng.choice(pool)
                new = list(nodes)
                new[i] = Node(node.op, tuple(args))
            if i < stop and i not in active:
                if consistent:
                    accept(new, i, node_step)
                    break
                continue
            child = graph.replace(new)
            if child.is_consistent:
                if active_part(child) != before:
                    return child
                accept(new, i, node_step)
                break
    return graph.replace(nodes) if changed else graph


def relative_count(count: int, active_ops: int, reference: int = REFERENCE_SIZE) -> int:
    """App. B's node count ``count`` as the same share of ``active_ops`` active operation
    nodes as of a ``reference``-node graph: at least 1, at most ``active_ops``.

    Args:
        count: A draw of App. B's 1, 2, 4, 8 or 16.
        active_ops: Active operation nodes of the parent.
        reference: The graph size App. B's counts were drawn for.
    """
    return max(1, min(active_ops, round(count * active_ops / reference)))


def relative_mutation(graph: LossGraph, rng: random.Random, *,
                      reference: int = REFERENCE_SIZE, max_tries: int = 100) -> LossGraph:
    """App. B's mutation sized to the active graph (Miller & Smith 2006; see the module).

    With probability :data:`NODE_MUTATION_PROB`, :func:`relative_count` of the active
    operation nodes (App. B's count scaled by active size / ``reference``) are replaced by
    random ops of the same kind; otherwise one argument of an active node or of an output is
    re-pointed. Draws are retried until the mutant is consistent and its :func:`active_part`
    differs from the parent's.

    Args:
        graph: The parent (not modified).
        rng: The random source.
        reference: The graph size App. B's counts are a share of.
        max_tries: Draws before giving up; the parent is then returned unchanged.
    """
    active = sorted(graph.active() & set(graph.op_indices))
    heads = [*active, *graph.output_indices.values()]
    before = active_part(graph)
    for _ in range(max_tries):
        child: LossGraph | None
        if active and rng.random() < NODE_MUTATION_PROB:
            count = relative_count(rng.choices(NODE_COUNTS, NODE_COUNT_PROBS)[0], len(active),
                                   reference)
            nodes = list(graph.nodes)
            for i in sorted(rng.sample(active, count)):
                nodes[i] = random_node(nodes[:i], rng, language=graph.language,
                                       out_kind=graph.kind(i))
            child = graph.replace(nodes)
        else:
            child = _edge_mutation(graph, rng, heads)
        if child is not None and child.is_consistent and active_part(child) != before:
            return child
    return graph


MUTATIONS = ("paper", "active", "relative")
"""Mutation operators by name: ``paper`` (:func:`mutate`, App. B), ``active``
(:func:`active_mutation`) and ``relative`` (:func:`relative_mutation`)."""


def get_mutation(name: str) -> Callable[[LossGraph, random.Random], LossGraph]:
    """The mutation operator called ``name`` (one of :data:`MUTATIONS`).

    Raises:
        ValueError: for another name.
    """
    if name == "paper":
        return mutate
    if name == "active":
        return active_mutation
    if name == "relative":
        return relative_mutation
    raise ValueError(f"unknown mutation {name!r}; choose from {', '.join(MUTATIONS)}")
