"""Conversion between a loss DAG and ``deap.gp.PrimitiveTree`` (docs/design.md "The genome").

Each output's active sub-DAG becomes one tree (shared nodes duplicated) for DEAP interop and
printing; trees convert back to a DAG by hash-consing identical subtrees
(:mod:`metapg_gp.genome.hashcons`). The round trip is therefore the identity on *canonical*
graphs: active nodes only, no two structurally equal nodes, in post-order of the policy tree
then the critic tree (:func:`canonical`). Note that hash-consing merges two structurally
identical ``sample`` nodes, which share noise afterwards.
"""

from __future__ import annotations

from collections.abc import Container, Mapping

from deap import gp

from metapg_gp.genome.graph import DEFAULT_MAX_SIZE, GraphError, LossGraph, Node
from metapg_gp.genome.hashcons import HashCons
from metapg_gp.language.registry import get_language

MAX_TREE_SIZE = 100_000


def tree_size(graph: LossGraph, root: int) -> int:
    """Number of nodes of the tree rooted at ``root`` (shared nodes counted per use)."""
    size: dict[int, int] = {}
    for i in sorted(graph.active()):
        size[i] = 1 + sum(size[a] for a in graph.nodes[i].args)
    return size[root]


def to_trees(graph: LossGraph) -> dict[str, gp.PrimitiveTree]:
    """One ``PrimitiveTree`` per output (keyed ``policy_loss``, ``critic_loss``).

    Raises:
        GraphError: when duplicating shared nodes would exceed ``MAX_TREE_SIZE`` nodes
            (a chain of ``add2(x, x)`` doubles at every step).
    """
    pset = graph.pset
    trees: dict[str, gp.PrimitiveTree] = {}
    for out, idx in graph.output_indices.items():
        root = graph.nodes[idx].args[0]
        if tree_size(graph, root) > MAX_TREE_SIZE:
            raise GraphError(f"the {out} tree would have more than {MAX_TREE_SIZE} nodes")
        prefix: list[gp.Primitive | gp.Terminal] = []
        stack = [root]
        while stack:
            i = stack.pop()
            node = graph.nodes[i]
            prefix.append(pset.mapping[node.op])
            stack.extend(reversed(node.args))
        trees[out] = gp.PrimitiveTree(prefix)
    return trees


def intern_tree(table: HashCons, tree: gp.PrimitiveTree,
                known: Container[str] | None = None) -> int:
    """Intern a prefix-order tree in ``table`` (arguments before their users, left to right);
    returns the root's id. A terminal's label is its value (an input name), a primitive's its
    name, so a tree and a DAG that spell one expression get one id.

    Args:
        table: The hash-consing table.
        tree: A ``PrimitiveTree`` (typed or not).
        known: The labels allowed (None: any).

    Raises:
        GraphError: a label is not in ``known``.
    """
    pending: list[tuple[str, int, list[int]]] = []  # open primitives: label, arity, args
    for item in tree:
        label = item.name if isinstance(item, gp.Primitive) else str(item.value)
        if known is not None and label not in known:
            raise GraphError(f"unknown primitive {label!r}")
        if item.arity:
            pending.append((label, item.arity, []))
            continue
        done = table.intern(label)
        while pending:
            pending[-1][2].append(done)
            op, arity, args = pending[-1]
            if len(args) < arity:
                break
            pending.pop()
            done = table.intern(op, args)
        else:
            return done
    raise GraphError(f"incomplete prefix tree {tree}")


def from_trees(trees: Mapping[str, gp.PrimitiveTree], *, language: str = "actor_critic",
               max_size: int = DEFAULT_MAX_SIZE, name: str | None = None) -> LossGraph:
    """Rebuild a canonical DAG from one tree per output (identical subtrees become one node).

    Raises:
        GraphError: a tree for an output is missing or names an unknown primitive.
    """
    pset = get_language(language)
    table = HashCons(pset.input_names)
    known = {*pset.ops, *pset.inputs}
    roots = []
    for out in pset.output_names:
        if out not in trees:
            raise GraphError(f"missing tree for output {out!r}")
        try:
            roots.append(intern_tree(table, trees[out], known))
        except GraphError as e:
            raise GraphError(f"{e} in tree for {out}") from None
    outs = [Node(o, (r,)) for o, r in zip(pset.output_names, roots)]
    return LossGraph([*table.nodes, *outs], max_size=max_size, language=language, name=name)


def canonical(graph: LossGraph) -> LossGraph:
    """The canonical form of ``graph``: same losses, inactive and duplicate nodes dropped."""
    return from_trees(to_trees(graph), language=graph.language, max_size=graph.max_size,
                      name=graph.name)
