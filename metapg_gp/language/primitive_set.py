"""A DEAP typed primitive set whose primitives also carry shape rules and SymPy mappings.

Each primitive declares its kinds (DEAP types), a symbolic shape rule, a torch implementation
and a SymPy mapping, and is checked when declared (gplearn's ``make_function`` habit): it is
run on dummy values of the shapes its rule accepts, and the torch result must have the
predicted shape and be finite; a missing SymPy mapping or a disagreeing rule fails at once
with one clear message. Mapping to SymPy sits next to the operator (PySR's habit).

The set knows nothing about any particular language: a language brings its inputs, outputs,
the evaluation context its context-aware primitives read (``check_context``) and dummy values
for its non-tensor kinds (``dummies``). The paper's actor-critic language is one such
language (:mod:`primitives.actor_critic`); a scalar symbolic-regression language is another
(:mod:`primitives.symbolic`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import sympy
import torch
from deap import gp

from metapg_gp.errors import MetaPGError
from metapg_gp.language.kinds import SCALAR, Shape, ShapeError, Tensor, concrete, format_shape

ShapeRule = Callable[..., Shape]
SympyMap = Callable[..., sympy.Basic]
DummyFactory = Callable[[Any, "Shape | None", torch.Generator], Any]
"""``dummy(check_context, shape, generator) -> value`` of one kind, for declaration checks."""


class PrimitiveError(MetaPGError, ValueError):
    """A primitive failed its check at declaration."""


@dataclass(frozen=True)
class InputSpec:
    """An input node: its kind, symbolic shape (None for networks), SymPy symbol and getter.

    Attributes:
        get: ``get(context) -> value`` when a graph is evaluated.
    """

    name: str
    kind: type
    shape: Shape | None
    symbol: sympy.Basic
    get: Callable[[Any], Any]


@dataclass(frozen=True)
class OutputSpec:
    """An output node of a language (the actor-critic language's losses are the mean over
    all elements of their argument).

    Attributes:
        name: E.g. ``policy_loss``, ``critic_loss`` or ``y``.
        trains: Which parameters its gradient updates (``"policy"`` or ``"critic"``), or None
            for outputs that are not losses.
    """

    name: str
    trains: str | None = None


@dataclass(frozen=True)
class OpSpec:
    """An operation: kinds, shape rule, torch implementation and SymPy mapping.

    Attributes:
        name: Identifier used in graphs, JSON and DEAP trees.
        in_kinds: Kinds of the arguments.
        out_kind: Kind of the result.
        fn: Torch implementation, ``fn(*args)`` or ``fn(ctx, *args)`` when ``context``.
        shape: Shape rule over argument shapes (None for network kinds); raises ShapeError.
        sympy: SymPy mapping over argument expressions.
        context: Whether ``fn`` takes the evaluation context first.
        stochastic: Whether each node of this op draws its own noise slot (``sample``).
    """

    name: str
    in_kinds: tuple[type, ...]
    out_kind: type
    fn: Callable[..., Any]
    shape: ShapeRule
    sympy: SympyMap
    context: bool = False
    stochastic: bool = False

    @property
    def arity(self) -> int:
        return len(self.in_kinds)


EXAMPLE_SHAPES: tuple[Shape, ...] = (("B", "K"), ("B", "1"), ("B", "S"), ("B", "A"), SCALAR)


class TypedPrimitiveSet(gp.PrimitiveSetTyped):
    """``deap.gp.PrimitiveSetTyped`` plus shapes, torch and SymPy per primitive.

    Args:
        name: Name of the set.
        inputs: Input nodes, in graph order (they become DEAP's renamed arguments).
        outputs: Output nodes, in graph order.
        check_context: ``check_context(generator)`` builds the evaluation context that
            context-aware primitives see during declaration checks (None: no context).
        dummies: Dummy values of non-tensor kinds for those checks (a Tensor dummy is a random
            tensor of the shape under test).
        kind_shapes: Candidate shapes per kind for the checks (default: a Tensor may take
            every shape of ``example_shapes``, other kinds ``None``).
        example_shapes: The tensor shapes each rule is tried on.

    Example:
        >>> pset.add_op("softsign", [Tensor], Tensor, lambda x: x / (1 + x.abs()),
        ...             shape=lambda s: s, sympy=lambda x: x / (1 + sympy.Abs(x)))
    """

    def __init__(self, name: str, inputs: Sequence[InputSpec], outputs: Sequence[OutputSpec],
                 *, check_context: Callable[[torch.Generator], Any] | None = None,
                 dummies: Mapping[type, DummyFactory] | None = None,
                 kind_shapes: Mapping[type, Sequence[Shape | None]] | None = None,
                 example_shapes: Sequence[Shape] = EXAMPLE_SHAPES) -> None:
        super().__init__(name, [i.kind for i in inputs], Tensor)
        self.renameArguments(**{f"ARG{k}": spec.name for k, spec in enumerate(inputs)})
        self.inputs: dict[str, InputSpec] = {i.name: i for i in inputs}
        self.outputs: dict[str, OutputSpec] = {o.name: o for o in outputs}
        self.ops: dict[str, OpSpec] = {}
        self._check_context = check_context
        self._dummies = dict(dummies or {})
        self._kind_shapes = {Tensor: tuple(example_shapes), **(kind_shapes or {})}
        self._ctx: Any = None

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(self.inputs)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(self.outputs)

    def add_op(self, name: str, in_kinds: Sequence[type], out_kind: type,
               fn: Callable[..., Any], *, shape: ShapeRule, sympy: SympyMap | None,
               context: bool = False, stochastic: bool = False) -> OpSpec:
        """Declare an operation and check it on dummy inputs.

        Raises:
            PrimitiveError: duplicate name, no SymPy mapping, no accepted example shapes,
                or torch disagreeing with the shape rule or returning non-finite values.
        """
        if name in self.ops or name in self.inputs or name in self.outputs:
            raise PrimitiveError(f"primitive {name!r} is already declared")
        if sympy is None:
            raise PrimitiveError(f"primitive {name!r} has no SymPy mapping (pass sympy=...)")
        spec = OpSpec(name, tuple(in_kinds), out_kind, fn, shape, sympy, context, stochastic)
        self._check(spec)
        self.ops[name] = spec
        super().addPrimitive(fn, list(in_kinds), out_kind, name=name)
        return spec

    # DEAP's own ways to extend a set skip the declaration checks, so they are refused here:
    # operations come through add_op, inputs through the constructor's InputSpecs.
    def addPrimitive(self, primitive: Any, in_types: Any, ret_type: Any,  # noqa: N802
                     name: str | None = None) -> None:
        """Refused: declare operations with :meth:`add_op` (it checks them)."""
        raise PrimitiveError(self._refused("addPrimitive", name or primitive))

    def addTerminal(self, terminal: Any, ret_type: Any,  # noqa: N802
                    name: str | None = None) -> None:
        """Refused: a language's terminals are its inputs; use :meth:`add_op` for the rest."""
        raise PrimitiveError(self._refused("addTerminal", name or terminal))

    def addEphemeralConstant(self, name: str, ephemeral: Any,  # noqa: N802
                             ret_type: Any) -> None:
        """Refused: a language's terminals are its inputs; use :meth:`add_op` for the rest."""
        raise PrimitiveError(self._refused("addEphemeralConstant", name))

    def addADF(self, adfset: Any) -> None:  # noqa: N802
        """Refused: use :meth:`add_op`."""
        raise PrimitiveError(self._refused("addADF", getattr(adfset, "name", adfset)))

    def _refused(self, method: str, what: Any) -> str:
        label = getattr(what, "__name__", what)
        return (f"{type(self).__name__}.{method}({label!r}) skips the declaration checks: "
                f"declare operations with add_op(name, in_kinds, out_kind, fn, shape=..., "
                f"sympy=...) and inputs as InputSpecs of the constructor")

    def arg_shape(self, kind: type) -> Sequence[Shape | None]:
        """Candidate shapes of an argument of ``kind`` for checks."""
        return self._kind_shapes.get(kind, (None,))

    def _dummy(self, kind: type, shape: Shape | None, gen: torch.Generator) -> Any:
        if kind in self._dummies:
            return self._dummies[kind](self._ctx, shape, gen)
        if kind is Tensor:
            assert shape is not None
            return torch.randn(*concrete(shape), generator=gen, dtype=torch.float64) * 0.5
        raise PrimitiveError(f"no dummy value for kind {kind.__name__} (pass dummies=...)")

    def _check(self, spec: OpSpec) -> None:
        # Own generators only: declaring a primitive never touches torch's global RNG.
        gen = torch.Generator().manual_seed(0)
        if self._ctx is None and self._check_context is not None:
            self._ctx = self._check_context(torch.Generator().manual_seed(0))
        combos = itertools.product(*(self.arg_shape(k) for k in spec.in_kinds))
        accepted = 0
        for shapes in itertools.islice(combos, 200):
            try:
                out_shape = spec.shape(*shapes)
            except ShapeError:
                continue
            accepted += 1
            args = [self._dummy(k, s, gen) for k, s in zip(spec.in_kinds, shapes)]
            try:
                out = spec.fn(self._ctx, *args) if spec.context else spec.fn(*args)
            except Exception as exc:  # noqa: BLE001 - reported as a declaration error
                raise PrimitiveError(f"primitive {spec.name!r} failed on shapes "
                                     f"{[format_shape(s) for s in shapes]}: {exc}") from exc
            value = getattr(out, "mean", out) if not isinstance(out, torch.Tensor) else out
            if isinstance(value, torch.Tensor) and out_shape is not None:
                got = tuple(value.shape)
                want = concrete(out_shape)
                if got != want:
                    raise PrimitiveError(
                        f"primitive {spec.name!r}: shape rule says {format_shape(out_shape)} "
                        f"{want} for {[format_shape(s) for s in shapes]} but torch gives {got}")
                if not torch.isfinite(value).all():
                    raise PrimitiveError(f"primitive {spec.name!r} is not finite on dummy inputs")
        if accepted == 0:
            raise PrimitiveError(f"primitive {spec.name!r}: its shape rule accepts no inputs")
        symbols = [sympy.Symbol(f"x{k}") for k in range(spec.arity)]
        try:
            expr = spec.sympy(*symbols)
        except Exception as exc:  # noqa: BLE001
            raise PrimitiveError(f"primitive {spec.name!r}: SymPy mapping failed: {exc}") from exc
        if not isinstance(expr, sympy.Basic):
            raise PrimitiveError(f"primitive {spec.name!r}: SymPy mapping returned {type(expr)}")
