"""Hash-consing: one id per distinct subexpression.

An expression ``op(e_1, ..., e_k)`` whose arguments already have the ids ``i_1, ..., i_k`` is
the node ``Node(op, (i_1, ..., i_k))`` of one table: the first time the table sees that node
it gets the next free id, every later time the same id. Two spellings of one expression (a
DAG's active nodes, a tree that repeats its shared subtrees, a graph written by hand) hence
get one id, and the table's nodes in id order are a DAG without two equal nodes whose
arguments come before their users.

:class:`~metapg_gp.zoo.GraphBuilder` and :func:`~metapg_gp.genome.trees.from_trees` build
graphs through a table; a search keys its candidates on one (the GP benchmark's evaluation
cache keys DAGs and DEAP trees alike, :func:`~metapg_gp.genome.trees.intern_tree`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from metapg_gp.genome.graph import LossGraph, Node


class HashCons:
    """A table of distinct subexpressions; ids are positions in :attr:`nodes`.

    Args:
        leaves: Names interned first, in order (a language's inputs: their ids are then
            their node indices in a graph).

    Attributes:
        nodes: The distinct nodes, in the order they were first interned.
    """

    def __init__(self, leaves: Iterable[str] = ()) -> None:
        self.nodes: list[Node] = []
        self._ids: dict[Node, int] = {}
        for name in leaves:
            self.intern(name)

    def __len__(self) -> int:
        return len(self.nodes)

    def intern(self, op: str, args: Sequence[int] = ()) -> int:
        """The id of ``op(*args)``.

        Args:
            op: An operation or input name.
            args: Ids (in this table) of the arguments.
        """
        node = Node(op, tuple(args))
        found = self._ids.get(node)
        if found is None:
            found = self._ids[node] = len(self.nodes)
            self.nodes.append(node)
        return found

    def intern_graph(self, graph: LossGraph) -> dict[str, int]:
        """The id of the expression each output of ``graph`` denotes (only active nodes are
        interned, in node order).

        Args:
            graph: Any graph; its node indices are not ids of this table.
        """
        ids: dict[int, int] = {}
        for i in sorted(graph.active()):
            node = graph.nodes[i]
            ids[i] = self.intern(node.op, [ids[a] for a in node.args])
        return {out: ids[graph.nodes[i].args[0]] for out, i in graph.output_indices.items()}


__all__ = ["HashCons"]
