"""The genome: a loss DAG stored as a list of nodes (docs/design.md "The genome", CGP layout).

Input nodes come first in the language's fixed order, then operation nodes whose arguments
point only at earlier nodes, then the output nodes (``policy_loss``, ``critic_loss``). The size
is bounded (60 for RWRL/Gym, 80 for Brax; paper Sec. 3.1). Only nodes reachable from an output
are active; shapes are propagated node by node (paper Sec. 3.3 "Operation consistency").
This module holds the graph, its checks and its JSON form; random valid nodes and graphs
(mutation's draws, padding) are in :mod:`metapg_gp.genome.sampling`.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from types import MappingProxyType
from typing import Any

from metapg_gp.errors import MetaPGError
from metapg_gp.language.kinds import Shape, ShapeError, Tensor, format_shape
from metapg_gp.language.primitive_set import TypedPrimitiveSet
from metapg_gp.language.registry import get_language

FORMAT = "metapg-graph/1"
DEFAULT_MAX_SIZE = 60
MAX_GRAPH_SIZE = 1000  # far above the paper's 60/80; a bound on what a file may ask for
_MAX_JSON_CHARS = 200 * MAX_GRAPH_SIZE


_SHARED = ("pset", "output_indices", "_active", "_shape_info")
"""What a graph derives from its nodes and language, cached in its ``__dict__``, shared by a
copy of the same node tuple."""
_DERIVED = (*_SHARED, "_shape_prefix")
"""All that a graph derives (``_shape_prefix``: shapes known from a base, not yet extended)."""


def _is_int(x: Any) -> bool:
    """An int that is not a bool (JSON ``true`` must not pass as node index 1)."""
    return isinstance(x, int) and not isinstance(x, bool)


class GraphError(MetaPGError, ValueError):
    """A malformed graph: unknown op, bad argument index or kind, wrong layout."""


@dataclass(frozen=True)
class Node:
    """One node: an op (or input/output name) and the indices of its arguments."""

    op: str
    args: tuple[int, ...] = ()


class LossGraph:
    """A typed loss DAG over a primitive set.

    Args:
        nodes: Inputs, then operations, then outputs.
        max_size: Maximum number of nodes (inputs and outputs included).
        language: Name of the primitive set (see :mod:`metapg_gp.language.registry`).
        name: Optional human name (zoo entries carry one); not part of identity.
        base: A graph already checked, of this size limit and language, that ``nodes``
            were made from (a parent, or the graph copied as another class): when the node
            tuple *is* ``base``'s (the same object), nothing is checked again and what it
            derived (shapes, active sets) is shared; when it has as many nodes, only the
            positions whose node differs are checked (all of them if one changes its kind)
            and shapes are inferred again from the first of them. Any other ``base`` is
            ignored and the graph checked whole. The result is the same either way.

    Raises:
        GraphError: when the layout, an op name, an argument index or a kind is wrong.

    The graph keeps the primitive set it was checked against (looked up once, not per use),
    and derives its shapes, output positions and active sets once: a graph is immutable.
    """

    def __init__(self, nodes: Iterable[Node], *, max_size: int = DEFAULT_MAX_SIZE,
                 language: str = "actor_critic", name: str | None = None,
                 base: LossGraph | None = None) -> None:
        if not _is_int(max_size) or not 1 <= max_size <= MAX_GRAPH_SIZE:
            raise GraphError(f"max_size must be an integer in 1..{MAX_GRAPH_SIZE}, "
                             f"got {max_size!r}")
        self.nodes: tuple[Node, ...] = tuple(nodes)  # a tuple is kept as the same object
        self.max_size = max_size
        self.language = language
        self.name = name
        if base is None or (base.max_size, base.language) != (max_size, language):
            self._validate()
        elif base.nodes is self.nodes:
            base._shape_info  # noqa: B018 - derived once (from a prefix base may hold), shared
            for key in _SHARED:
                if key in base.__dict__:
                    self.__dict__[key] = base.__dict__[key]
        else:
            self._validate_from(base)

    def _validate_from(self, base: LossGraph) -> None:
        """:meth:`_validate`, knowing that ``base`` (this size limit and language) passed it.

        A node's checks depend on its position, the graph's length, its own op and arguments
        and its arguments' kinds; a kind is its node's op's. So with as many nodes, a node
        equal to ``base``'s at its position passes again unless a node it points at changed
        kind; the layout (inputs first, outputs last) is checked whole. Shapes of the nodes
        before the first change are ``base``'s. The graph keeps ``base``'s primitive set.
        """
        self.__dict__["pset"] = pset = base.pset
        old = base.nodes
        if len(old) != len(self.nodes):
            self._validate()
            return
        changed = [i for i, (a, b) in enumerate(zip(self.nodes, old)) if a is not b and a != b]
        if any(_kind_of(self.nodes[i].op, pset) is not _kind_of(old[i].op, pset)
               for i in changed):
            self._validate()
            return
        self._validate(changed)
        if changed and "_shape_info" in base.__dict__:
            shapes, errors = base._shape_info
            first = changed[0]
            self.__dict__["_shape_prefix"] = (list(shapes[:first]),
                                              {j: e for j, e in errors.items() if j < first})

    # ----------------------------------------------------------------- structure
    @cached_property
    def pset(self) -> TypedPrimitiveSet:
        """The primitive set of :attr:`language` (the one the graph was checked against)."""
        return get_language(self.language)

    @property
    def n_inputs(self) -> int:
        return len(self.pset.inputs)

    @property
    def op_indices(self) -> range:
        """Indices of operation nodes."""
        return range(self.n_inputs, len(self.nodes) - len(self.pset.outputs))

    @cached_property
    def output_indices(self) -> Mapping[str, int]:
        """Position of each output node, by output name (read-only)."""
        n = len(self.nodes)
        names = self.pset.output_names
        return MappingProxyType({o: n - len(names) + k for k, o in enumerate(names)})

    def kind(self, i: int) -> type:
        """Kind of the value node ``i`` produces (outputs produce a Tensor loss)."""
        return _kind_of(self.nodes[i].op, self.pset)

    def arg_kinds(self, i: int) -> tuple[type, ...]:
        """Kinds node ``i`` expects for its arguments."""
        return arg_kinds_of(self.nodes[i].op, self.pset)

    def _validate(self, where: Sequence[int] | None = None) -> None:
        """Check the layout and the nodes at ``where`` (default: all)."""
        pset = self.pset
        inputs, outputs = pset.input_names, pset.output_names
        n = len(self.nodes)
        if n > self.max_size:
            raise GraphError(f"graph has {n} nodes, more than max_size={self.max_size}")
        if n < len(inputs) + len(outputs):
            raise GraphError(f"graph has {n} nodes; it needs at least the {len(inputs)} inputs "
                             f"and {len(outputs)} outputs")
        head = tuple(nd.op for nd in self.nodes[:len(inputs)])
        if head != inputs:
            raise GraphError(f"graph must start with the inputs {list(inputs)}, got {list(head)}")
        tail = tuple(nd.op for nd in self.nodes[n - len(outputs):])
        if tail != outputs:
            raise GraphError(f"graph must end with the outputs {list(outputs)}, got {list(tail)}")
        for i in range(n) if where is None else where:
            node = self.nodes[i]
            if i < len(inputs):
                if node.args:
                    raise GraphError(f"input node {i} ({node.op}) cannot have arguments")
                continue
            if i < n - len(outputs) and node.op not in pset.ops:
                raise GraphError(f"node {i}: unknown op {node.op!r}")
            want = arg_kinds_of(node.op, pset)  # one language lookup per graph, not per node
            if len(node.args) != len(want):
                raise GraphError(f"node {i} ({node.op}) takes {len(want)} arguments, "
                                 f"got {len(node.args)}")
            for a, k in zip(node.args, want):
                if (not ((type(a) is int or _is_int(a)) and 0 <= a < i)  # an int, fast
                        or a >= n - len(outputs)):
                    raise GraphError(f"node {i} ({node.op}): argument {a} must point at an "
                                     f"earlier input or operation node")
                got = _kind_of(self.nodes[a].op, pset)
                if got is not k:
                    raise GraphError(f"node {i} ({node.op}): argument {a} is a "
                                     f"{got.__name__}, expected {k.__name__}")

    # ----------------------------------------------------------------- activity and shapes
    def active(self, output: str | None = None) -> frozenset[int]:
        """Nodes reachable from one output (or from both); outputs themselves excluded."""
        known = self.__dict__.setdefault("_active", {})
        if output not in known:
            known[output] = self._reach(output)
        return known[output]

    def _reach(self, output: str | None) -> frozenset[int]:
        outs = self.output_indices
        stack = [self.nodes[outs[o]].args[0] for o in ([output] if output else outs)]
        seen: set[int] = set()
        while stack:
            i = stack.pop()
            if i not in seen:
                seen.add(i)
                stack.extend(self.nodes[i].args)
        return frozenset(seen)

    @cached_property
    def _shape_info(self) -> tuple[tuple[Shape | None, ...], dict[int, str]]:
        shapes, errors = self.__dict__.pop("_shape_prefix", ([], {}))  # from a base
        extend_shapes(self.nodes, self.pset, shapes, errors)
        return tuple(shapes), errors

    @property
    def shapes(self) -> tuple[Shape | None, ...]:
        """Symbolic shape of every node (None for networks and inconsistent nodes)."""
        return self._shape_info[0]

    def shape_ok(self, i: int) -> bool:
        """Whether node ``i`` is shape-consistent."""
        return i not in self._shape_info[1]

    @property
    def shape_errors(self) -> Mapping[int, str]:
        """Why each shape-inconsistent node is (active or not), by position (read-only)."""
        return MappingProxyType(self._shape_info[1])

    def errors(self) -> list[str]:
        """Consistency errors among active nodes and outputs (empty when consistent)."""
        errs = self._shape_info[1]
        relevant = sorted(self.active() | set(self.output_indices.values()))
        return [f"node {i}: {errs[i]}" for i in relevant if i in errs]

    @property
    def is_consistent(self) -> bool:
        return not self.errors()

    # ----------------------------------------------------------------- identity, copies
    def replace(self, nodes: Iterable[Node]) -> LossGraph:
        """A graph of the same size limit and language with other nodes (only the nodes
        that differ from this graph's are checked again: see ``base``)."""
        return type(self)(nodes, max_size=self.max_size, language=self.language, name=None,
                          base=self)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LossGraph) and (self.nodes, self.language) == \
            (other.nodes, other.language)

    def __hash__(self) -> int:
        return hash((self.nodes, self.language))

    def __len__(self) -> int:
        return len(self.nodes)

    def __repr__(self) -> str:
        label = f" {self.name!r}" if self.name else ""
        return f"<LossGraph{label}: {len(self.nodes)} nodes, {len(self.active())} active>"

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        for key in _DERIVED:  # derived again on use; a primitive set need not pickle
            state.pop(key, None)
        return state

    # ----------------------------------------------------------------- JSON
    def to_dict(self) -> dict[str, Any]:
        """Stable JSON-able form: ``{"format", "language", "max_size", "nodes": [{op, args}]}``."""
        d: dict[str, Any] = {"format": FORMAT, "language": self.language,
                             "max_size": self.max_size,
                             "nodes": [{"op": nd.op, "args": list(nd.args)} for nd in self.nodes]}
        if self.name:
            d["name"] = self.name
        return d

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, d: Any) -> LossGraph:
        """Inverse of :meth:`to_dict`.

        Raises:
            GraphError: one clear line for anything malformed: a wrong type anywhere (JSON
                ``true`` is not a node index), a size above :data:`MAX_GRAPH_SIZE`, an unknown
                op or language, a bad argument.
        """
        if not isinstance(d, dict) or not isinstance(d.get("nodes"), list):
            raise GraphError("graph JSON must be an object with a 'nodes' list")
        if d.get("format", FORMAT) != FORMAT:
            raise GraphError(f"unsupported graph format {d.get('format')!r}; expected {FORMAT}")
        max_size = d.get("max_size", DEFAULT_MAX_SIZE)
        if not _is_int(max_size) or not 1 <= max_size <= MAX_GRAPH_SIZE:
            raise GraphError(f"'max_size' must be an integer in 1..{MAX_GRAPH_SIZE}, "
                             f"got {max_size!r}")
        if len(d["nodes"]) > max_size:
            raise GraphError(f"graph has {len(d['nodes'])} nodes, more than max_size={max_size}")
        language, name = d.get("language", "actor_critic"), d.get("name")
        if not isinstance(language, str):
            raise GraphError(f"'language' must be a string, got {language!r}")
        if name is not None and not isinstance(name, str):
            raise GraphError(f"'name' must be a string, got {name!r}")
        nodes = []
        for k, raw in enumerate(d["nodes"]):
            if not isinstance(raw, dict) or not isinstance(raw.get("op"), str):
                raise GraphError(f"node {k} must be an object with an 'op' string")
            args = raw.get("args", [])
            if not isinstance(args, list) or not all(_is_int(a) for a in args):
                raise GraphError(f"node {k}: 'args' must be a list of integers")
            nodes.append(Node(raw["op"], tuple(args)))
        try:
            return cls(nodes, max_size=max_size, language=language, name=name)
        except GraphError:
            raise
        except ValueError as exc:  # an unknown language (ConfigError)
            raise GraphError(str(exc)) from None

    @classmethod
    def from_json(cls, text: str) -> LossGraph:
        """A graph from its JSON text (see :meth:`from_dict`).

        Raises:
            GraphError: malformed JSON (nesting beyond any graph's depth included) or graph.
        """
        if not isinstance(text, str):
            raise GraphError(f"graph JSON must be text, got {type(text).__name__}")
        if len(text) > _MAX_JSON_CHARS:
            raise GraphError(f"graph JSON of {len(text)} characters is larger than any graph "
                             f"of at most {MAX_GRAPH_SIZE} nodes")
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise GraphError(f"malformed graph JSON: {exc}") from None
        except RecursionError:
            raise GraphError("malformed graph JSON: nested too deeply") from None
        return cls.from_dict(data)

    @classmethod
    def load(cls, path: str | Path) -> LossGraph:
        """Read a graph JSON file."""
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise GraphError(f"cannot read graph file {path}: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise GraphError(f"graph file {path} is not text (UTF-8 JSON expected)") from None
        return cls.from_json(text)


def _kind_of(op: str, pset: TypedPrimitiveSet) -> type:
    """Kind of the value a node of ``op`` produces (outputs produce a Tensor loss)."""
    if op in pset.inputs:
        return pset.inputs[op].kind
    if op in pset.ops:
        return pset.ops[op].out_kind
    return Tensor


def arg_kinds_of(op: str, pset: TypedPrimitiveSet) -> tuple[type, ...]:
    """Kinds a node of ``op`` expects for its arguments."""
    if op in pset.ops:
        return pset.ops[op].in_kinds
    if op in pset.outputs:
        return (Tensor,)
    return ()


def infer_shapes(nodes: Sequence[Node], pset: TypedPrimitiveSet
                 ) -> tuple[list[Shape | None], dict[int, str]]:
    """Propagate symbolic shapes node by node (paper Sec. 3.3, "Operation consistency").

    Works on whole graphs and on prefixes without outputs. Returns every node's shape (None
    for networks and inconsistent nodes) and, for each inconsistent node, why.
    """
    shapes: list[Shape | None] = []
    errors: dict[int, str] = {}
    extend_shapes(nodes, pset, shapes, errors)
    return shapes, errors


def extend_shapes(nodes: Sequence[Node], pset: TypedPrimitiveSet, shapes: list[Shape | None],
                  errors: dict[int, str], stop: int | None = None) -> None:
    """:func:`infer_shapes` going on from a prefix: ``shapes`` and ``errors`` hold what it
    gives for ``nodes[:len(shapes)]`` (a node's shape depends only on earlier nodes); the
    nodes up to ``stop`` (default: all) are appended to them in place."""
    for i in range(len(shapes), len(nodes) if stop is None else stop):
        shape, error = _node_shape(nodes[i], pset, shapes, errors)
        shapes.append(shape)
        if error is not None:
            errors[i] = error


def update_shapes(nodes: Sequence[Node], pset: TypedPrimitiveSet, shapes: list[Shape | None],
                  errors: dict[int, str], changed: int) -> bool:
    """Bring ``shapes`` and ``errors`` of ``nodes[:len(shapes)]`` up to date in place after
    node ``changed`` was replaced: what :func:`infer_shapes` gives for that prefix.

    The node is inferred again, then each later node pointing at a node whose shape or
    consistency changed (a node's shape and consistency depend only on its op and on its
    arguments' shapes and consistency); the pass ends where nothing more can change.

    Returns:
        Whether a node's consistency changed (the keys of ``errors``).
    """
    dirty: set[int] = set()
    flipped = False
    for j in range(changed, len(shapes)):
        if j != changed and not any(a in dirty for a in nodes[j].args):
            continue
        was = (shapes[j], j in errors)
        errors.pop(j, None)
        shape, error = _node_shape(nodes[j], pset, shapes, errors)
        shapes[j] = shape
        if error is not None:
            errors[j] = error
        if (error is not None) != was[1]:
            flipped = True
        if (shape, error is not None) != was:
            dirty.add(j)
        elif not dirty:
            break  # the changed node infers as before: no later node can differ
    return flipped


def _node_shape(node: Node, pset: TypedPrimitiveSet, shapes: Sequence[Shape | None],
                errors: Mapping[int, str]) -> tuple[Shape | None, str | None]:
    """Shape of ``node`` given its arguments' shapes and errors, and why it is inconsistent
    (None when it is not)."""
    if node.op in pset.inputs:
        return pset.inputs[node.op].shape, None
    bad = [a for a in node.args if a in errors] if errors else None
    if bad:
        return None, f"depends on inconsistent node {bad[0]}"
    if node.op in pset.outputs:
        return shapes[node.args[0]], None
    try:
        return pset.ops[node.op].shape(*(shapes[a] for a in node.args)), None
    except ShapeError as exc:
        return None, (f"{node.op}({', '.join(format_shape(shapes[a]) for a in node.args)})"
                      f": {exc}")
