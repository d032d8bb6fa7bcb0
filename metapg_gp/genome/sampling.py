"""Random type- and shape-valid nodes and graphs: the draws behind node mutation, padding and
random initialisation (paper App. B, "Mutation" and "Warm-starting"; Sec. 3.3, "Operation
consistency").

Every draw takes an explicit :class:`random.Random`, so the same seed gives the same graph.
"""

from __future__ import annotations

import random
from bisect import bisect_left
from collections.abc import Container, Sequence

from metapg_gp.genome.graph import DEFAULT_MAX_SIZE, GraphError, LossGraph, Node, infer_shapes
from metapg_gp.language.kinds import Shape, ShapeError, Tensor
from metapg_gp.language.primitive_set import OpSpec, TypedPrimitiveSet
from metapg_gp.language.registry import get_language


def random_node(prefix: LossGraph | Sequence[Node], rng: random.Random, *,
                language: str = "actor_critic", consistent: bool = True,
                out_kind: type | None = None, tries: int = 50) -> Node:
    """A random operation node whose arguments point into ``prefix`` with valid kinds.

    With ``consistent``, arguments are drawn among shape-consistent nodes and the op's shape
    rule must accept them (up to ``tries`` draws, then a safe fallback). ``out_kind`` limits
    the ops to those producing that kind (node mutation keeps a node's kind, so every node
    pointing at it stays type-valid).
    """
    nodes = list(prefix.nodes if isinstance(prefix, LossGraph) else prefix)
    pset = get_language(language)
    return draw_node(PrefixInfo(nodes, pset), pset, rng, consistent=consistent,
                      out_kind=out_kind, tries=tries)


def draw_node(info: PrefixInfo, pset: TypedPrimitiveSet, rng: random.Random, *,
              consistent: bool = True, out_kind: type | None = None, tries: int = 50) -> Node:
    """:func:`random_node` on a prefix's :class:`PrefixInfo` (the same draws)."""
    ops = [op for op in pset.ops.values() if out_kind is None or op.out_kind is out_kind]
    for _ in range(tries):
        spec = rng.choice(ops)
        args = []
        for k in spec.in_kinds:
            pool = info.by_kind(k, consistent)
            if not pool:
                break
            args.append(rng.choice(pool))
        else:
            if not consistent:
                return Node(spec.name, tuple(args))
            try:
                spec.shape(*(info.shapes[a] for a in args))
            except ShapeError:
                continue
            return Node(spec.name, tuple(args))
    return _fallback_node(ops, info, rng)


def _fallback_node(ops: Sequence[OpSpec], info: PrefixInfo, rng: random.Random) -> Node:
    """A consistent node when random draws found none: the first op (declaration order) that
    a same-shape unary use, or the first consistent arguments, make valid."""
    for spec in ops:
        pools = [info.by_kind(k, True) for k in spec.in_kinds]
        if not all(pools):
            continue
        if spec.arity == 1 and spec.in_kinds[0] is spec.out_kind:
            arg = rng.choice(pools[0])
            try:
                spec.shape(info.shapes[arg])
                return Node(spec.name, (arg,))
            except ShapeError:
                pass
        args = tuple(p[0] for p in pools)
        try:
            spec.shape(*(info.shapes[a] for a in args))
            return Node(spec.name, args)
        except ShapeError:
            continue
    raise GraphError("the language has no operation that fits here")


class PrefixInfo:
    """Kinds and shapes of a node prefix, for drawing type- and shape-valid arguments."""

    kinds: Sequence[type]
    shapes: Sequence[Shape | None]
    size: int
    _pools: dict[type, list[int]]

    def __init__(self, nodes: Sequence[Node], pset: TypedPrimitiveSet) -> None:
        kinds = [pset.inputs[n.op].kind if n.op in pset.inputs else pset.ops[n.op].out_kind
                 for n in nodes]
        shapes, errors = infer_shapes(nodes, pset)
        self._set(kinds, shapes, consistent_pools(kinds, errors), len(nodes))

    @classmethod
    def known(cls, kinds: Sequence[type], shapes: Sequence[Shape | None],
              pools: dict[type, list[int]], size: int) -> PrefixInfo:
        """The info of the first ``size`` nodes of a graph whose kinds and shapes are known
        (of those nodes at least) with ``pools``, its shape-consistent nodes of each kind in
        ascending order (:func:`consistent_pools`; later nodes may be in them): what
        ``__init__`` gives for ``nodes[:size]``, without a pass over the prefix."""
        info = cls.__new__(cls)
        info._set(kinds, shapes, pools, size)
        return info

    def _set(self, kinds: Sequence[type], shapes: Sequence[Shape | None],
             pools: dict[type, list[int]], size: int) -> None:
        self.kinds, self.shapes, self._pools, self.size = kinds, shapes, pools, size

    def by_kind(self, kind: type, consistent: bool) -> list[int]:
        """Indices of the nodes of ``kind``, ascending (only shape-consistent ones with
        ``consistent``)."""
        if consistent:
            return consistent_below(self._pools, kind, self.size)
        return [i for i in range(self.size) if self.kinds[i] is kind]


def consistent_pools(kinds: Sequence[type], inconsistent: Container[int]
                     ) -> dict[type, list[int]]:
    """The positions of each kind that are not ``inconsistent``, ascending."""
    pools: dict[type, list[int]] = {}
    for i, k in enumerate(kinds):
        if i not in inconsistent:
            pools.setdefault(k, []).append(i)
    return pools


def consistent_below(pools: dict[type, list[int]], kind: type, size: int) -> list[int]:
    """The positions of ``kind`` in ``pools`` (:func:`consistent_pools`) before ``size``."""
    pool = pools.get(kind, [])
    return pool[:bisect_left(pool, size)]


def random_graph(rng: random.Random, *, size: int = DEFAULT_MAX_SIZE,
                 language: str = "actor_critic", consistent: bool = True) -> LossGraph:
    """A random graph of exactly ``size`` nodes; outputs point at random tensor nodes."""
    pset = get_language(language)
    nodes = [Node(n) for n in pset.input_names]
    for _ in range(size - len(nodes) - len(pset.outputs)):
        nodes.append(random_node(nodes, rng, language=language, consistent=consistent))
    info = PrefixInfo(nodes, pset)
    pool = info.by_kind(Tensor, consistent)
    for out in pset.output_names:
        nodes.append(Node(out, (rng.choice(pool),)))
    return LossGraph(nodes, max_size=size, language=language)


def pad(graph: LossGraph, rng: random.Random, size: int | None = None) -> LossGraph:
    """Insert random consistent inactive operation nodes at random places up to ``size``.

    Active nodes and the losses are unchanged; the padding gives mutation neutral drift
    (paper App. B, "Warm-starting").
    """
    size = graph.max_size if size is None else size
    nodes = list(graph.nodes)
    n_out = len(graph.pset.outputs)
    while len(nodes) < size:
        p = rng.randint(graph.n_inputs, len(nodes) - n_out)
        new = random_node(nodes[:p], rng, language=graph.language)
        shifted = [Node(nd.op, tuple(a + (a >= p) for a in nd.args)) for nd in nodes[p:]]
        nodes = nodes[:p] + [new] + shifted
    return LossGraph(nodes, max_size=max(size, graph.max_size), language=graph.language,
                     name=graph.name)


__all__ = ["pad", "random_graph", "random_node"]
