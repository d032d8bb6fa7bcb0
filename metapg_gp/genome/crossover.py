"""Cone crossover: Koza's subtree crossover in the form a typed loss DAG takes.

A DAG has no subtrees to swap, but every node has a *cone*: the node with all the operation
nodes it reads from, directly or not (its ancestors; inputs are shared by every graph of a
language, so they are not part of it). The child of ``receiver`` and ``donor`` is the receiver
with one of its active operation nodes ``i`` replaced by an active node ``j`` of the donor of
the same kind and the same symbolic shape, together with ``j``'s cone::

    receiver[:i] + cone(donor, j) + receiver[i:]     every use of i now reads cone(donor, j)'s root

The cone is inserted just before ``i``, so every argument still points at an earlier node;
node ``i`` itself stays, inactive, as the padding of App. B's warm start does. Equal kind and
shape make the child consistent wherever the receiver was: each reader of ``i`` sees the same
kind and shape as before. When the child is larger than the size limit, inactive operation
nodes that nothing reads are removed at random until it fits (never an active one).

This is the DAG analogue of the subgraph crossover that Kalkreuth, Rudolph & Droschinsky
(2017, "A new subgraph crossover for Cartesian genetic programming", EuroGP) proposed for
Cartesian GP, which also takes an active part of one parent into another; with the paper's two
outputs (``policy_loss``, ``critic_loss``) it can exchange a whole critic loss between parents.
The paper's search is mutation only (App. B); crossover is an option, off by default.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

from metapg_gp.genome.graph import LossGraph, Node


def cone(graph: LossGraph, j: int) -> list[int]:
    """The operation nodes node ``j`` reads from, directly or not, and ``j``; ascending, so
    ``j`` is last.

    Args:
        graph: Any graph.
        j: An operation node of ``graph``.
    """
    n_in = graph.n_inputs
    seen: set[int] = set()
    stack = [j]
    while stack:
        k = stack.pop()
        if k >= n_in and k not in seen:
            seen.add(k)
            stack.extend(graph.nodes[k].args)
    return sorted(seen)


def graft(receiver: LossGraph, i: int, donor: LossGraph, j: int) -> list[Node]:
    """The receiver's nodes with ``cone(donor, j)`` inserted before node ``i`` and every
    argument that read ``i`` reading the cone's root instead (see the module docstring).

    Args:
        receiver: The graph that takes the cone.
        i: An operation node of ``receiver``.
        donor: A graph of the same language.
        j: An operation node of ``donor``.
    """
    part = cone(donor, j)
    shift = len(part)
    where = {k: i + pos for pos, k in enumerate(part)}
    moved = [Node(donor.nodes[k].op, tuple(where.get(a, a) for a in donor.nodes[k].args))
             for k in part]  # a cone node's argument is an input (same index) or in the cone
    root = i + shift - 1

    def moved_index(a: int) -> int:
        return root if a == i else a + shift if a > i else a

    tail = [Node(nd.op, tuple(moved_index(a) for a in nd.args)) for nd in receiver.nodes[i + 1:]]
    return [*receiver.nodes[:i], *moved, receiver.nodes[i], *tail]


def trim(nodes: Sequence[Node], n_inputs: int, n_outputs: int, size: int,
         rng: random.Random) -> list[Node] | None:
    """``nodes`` with operation nodes that nothing reads removed at random until at most
    ``size`` remain (such nodes are inactive; removing one may free another); None when the
    active part alone is larger.

    Args:
        nodes: A graph's nodes (inputs, operations, outputs).
        n_inputs: Input nodes at the front.
        n_outputs: Output nodes at the back.
        size: The size limit.
        rng: Which unread node goes first.
    """
    out = list(nodes)
    while len(out) > size:
        read = {a for nd in out for a in nd.args}
        unread = [k for k in range(n_inputs, len(out) - n_outputs) if k not in read]
        if not unread:
            return None
        r = rng.choice(unread)
        out = [Node(nd.op, tuple(a - (a > r) for a in nd.args))
               for k, nd in enumerate(out) if k != r]
    return out


def cone_crossover(receiver: LossGraph, donor: LossGraph, rng: random.Random, *,
                   max_tries: int = 10) -> LossGraph:
    """One child of ``receiver`` and ``donor`` (see the module docstring): a random active
    operation node of the receiver replaced by the cone of a random active node of the donor
    of the same kind and shape. Tried up to ``max_tries`` times; the receiver itself when no
    node of the donor matches or no child fits the size limit.

    Args:
        receiver: The parent whose layout the child keeps.
        donor: The parent that gives a cone (same language).
        rng: The random source.
        max_tries: Draws of ``i`` before giving up.

    Raises:
        ValueError: the parents are in different languages.
    """
    if receiver.language != donor.language:
        raise ValueError(f"crossover between languages {receiver.language!r} and "
                         f"{donor.language!r}")
    n_in, n_out = receiver.n_inputs, len(receiver.pset.outputs)
    mine = sorted(k for k in receiver.active() if k >= n_in)
    theirs = sorted(k for k in donor.active() if k >= n_in)
    if not mine or not theirs:
        return receiver
    shapes, donor_shapes = receiver.shapes, donor.shapes
    for _ in range(max_tries):
        i = rng.choice(mine)
        kind = receiver.kind(i)
        matches = [j for j in theirs
                   if donor.kind(j) is kind and donor_shapes[j] == shapes[i]]
        if not matches:
            continue
        j = rng.choice(matches)
        nodes = trim(graft(receiver, i, donor, j), n_in, n_out, receiver.max_size, rng)
        if nodes is None:
            continue
        child = receiver.replace(nodes)
        if child.is_consistent:
            return child
    return receiver


__all__ = ["cone", "cone_crossover", "graft", "trim"]
