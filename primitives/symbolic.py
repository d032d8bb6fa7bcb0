"""A scalar symbolic-regression language, declared only through the public API.

The README's "Extending the search language" made real for a language that is not about
reinforcement learning: it brings its own inputs, output and evaluator, and the same
:class:`~metapg_gp.language.primitive_set.TypedPrimitiveSet` checks its primitives when they
are declared. Graphs in it are :class:`metapg_gp.genome.graph.LossGraph` objects with
``language="symbolic"``, mutated and evaluated by the same code as the paper's losses.

Inputs: ``x`` (a batch of points, shape ``[B,1]``) and ``one`` (the constant 1.0, a broadcast
scalar ``[1,1]``, the only constant; every other one must be built from it). The second
language, ``"symbolic_c"``, adds a constant input ``c`` (a ``[1,1]`` scalar whose value the
context carries, e.g. drawn once per run: the DAG's counterpart of the tree GP's ephemeral random
constants, as constant inputs are in Cartesian GP practice, Miller 2011). Output: ``y``, the
prediction on the batch. Operations: Koza's function set (Koza 1992; DEAP's symbolic
regression example; the Nguyen benchmarks of Uy et al. 2011): ``add``, ``sub``, ``mul``,
protected ``div``, ``sin``, ``cos``, clipped ``exp`` and protected ``log``.

Protected forms (Koza's, with a tolerance): ``div(x, y) = 1`` where ``|y| <= 1e-6``,
``log(x) = log|x|`` and ``0`` where ``|x| <= 1e-6``, ``exp(x) = exp(min(x, 20))``. Their SymPy
views are the unprotected ``x/y``, ``log(|x|)`` and ``exp(x)``.

The evaluator: :class:`RegressionContext` is what the inputs read (the batch of ``x``) and
:func:`regression_errors` scores a prediction against the targets (root mean squared error and
maximum absolute error over the points; non-finite predictions score ``inf``).

Nothing is registered on import; call :func:`register_symbolic` (or name a module that calls
it in ``METAPG_PLUGINS`` for worker processes).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import sympy
import torch

from metapg_gp.language.kinds import SCALAR, Shape, Tensor, broadcast
from metapg_gp.language.primitive_set import InputSpec, OutputSpec, TypedPrimitiveSet
from metapg_gp.language.registry import LANGUAGES, register_language

LANGUAGE = "symbolic"
TARGET = "primitives.symbolic:build_symbolic_set"
LANGUAGE_CONSTANTS = "symbolic_c"
TARGET_CONSTANTS = "primitives.symbolic:build_symbolic_constants_set"
EPS = 1e-6
EXP_MAX = 20.0
OPS = ("add", "sub", "mul", "div", "sin", "cos", "exp", "log")
"""Koza's function set, in declaration order."""


@dataclass(frozen=True)
class RegressionContext:
    """The evaluation context of a symbolic graph: the batch of points it is evaluated on.

    Attributes:
        x: Points ``[..., B, 1]`` (float64).
        one: The constant 1.0 as ``[1, 1]`` of the same dtype, broadcast against ``x``.
        c: The constant input of ``"symbolic_c"`` as ``[1, 1]`` (0.0 unless set).
    """

    x: torch.Tensor
    one: torch.Tensor
    c: torch.Tensor

    @classmethod
    def from_points(cls, points: Sequence[float] | torch.Tensor, constant: float = 0.0
                    ) -> RegressionContext:
        """A context on ``points`` (a flat sequence of ``B`` numbers).

        Args:
            points: The sample of ``x``.
            constant: The value of the input ``c``.
        """
        x = torch.as_tensor(points, dtype=torch.float64).reshape(-1, 1)
        return cls(x, torch.ones(1, 1, dtype=torch.float64),
                   torch.full((1, 1), float(constant), dtype=torch.float64))

    def with_constant(self, constant: float) -> RegressionContext:
        """This context with ``c`` set to ``constant``.

        Args:
            constant: The value of the input ``c``.
        """
        return RegressionContext(self.x, self.one,
                                 torch.full((1, 1), float(constant), dtype=self.x.dtype))


@dataclass(frozen=True)
class Errors:
    """How far a prediction is from the targets.

    Attributes:
        rmse: Root mean squared error over the points (``inf`` when not finite).
        max_abs: Largest absolute error over the points (``inf`` when not finite).
    """

    rmse: float
    max_abs: float

    def hit(self, threshold: float) -> bool:
        """Whether every point is within ``threshold`` (the usual success test, a "hit" on
        every fitness case).

        Args:
            threshold: The largest absolute error that counts as a hit (e.g. 0.01).
        """
        return self.max_abs < threshold


def regression_errors(prediction: torch.Tensor, target: torch.Tensor) -> Errors:
    """RMSE and max absolute error of ``prediction`` (broadcast to ``target``'s shape).

    Args:
        prediction: The value of the output ``y``, ``[B, 1]`` or ``[1, 1]`` (a constant).
        target: The targets ``[B, 1]``.
    """
    diff = (prediction.expand_as(target) - target).abs()
    if not bool(torch.isfinite(diff).all()):
        return Errors(math.inf, math.inf)
    rmse = float(torch.sqrt(torch.mean(diff * diff)))
    return Errors(rmse if math.isfinite(rmse) else math.inf, float(diff.max()))


def _div(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    safe = y.abs() > EPS
    return torch.where(safe, x / torch.where(safe, y, torch.ones_like(y)), 1.0)


def _log(x: torch.Tensor) -> torch.Tensor:
    safe = x.abs() > EPS
    return torch.where(safe, torch.log(torch.where(safe, x.abs(), torch.ones_like(x))), 0.0)


def _exp(x: torch.Tensor) -> torch.Tensor:
    return torch.exp(x.clamp(max=EXP_MAX))


def _same(s: Shape) -> Shape:
    return s


_BINARY: dict[str, tuple[Callable[..., torch.Tensor], Callable[..., sympy.Basic]]] = {
    "add": (torch.add, lambda x, y: x + y),
    "sub": (torch.sub, lambda x, y: x - y),
    "mul": (torch.mul, lambda x, y: x * y),
    "div": (_div, lambda x, y: x / y),
}
_UNARY: dict[str, tuple[Callable[..., torch.Tensor], Callable[..., sympy.Basic]]] = {
    "sin": (torch.sin, sympy.sin),
    "cos": (torch.cos, sympy.cos),
    "exp": (_exp, sympy.exp),
    "log": (_log, lambda x: sympy.log(sympy.Abs(x))),
}


def build_symbolic_set(constants: bool = False) -> TypedPrimitiveSet:
    """Build the symbolic-regression language (registered as ``"symbolic"`` by
    :func:`register_symbolic`).

    Args:
        constants: Add the constant input ``c`` (the ``"symbolic_c"`` language).
    """
    inputs = [InputSpec("x", Tensor, ("B", "1"), sympy.Symbol("x"), lambda c: c.x),
              InputSpec("one", Tensor, SCALAR, sympy.Integer(1), lambda c: c.one)]
    if constants:
        inputs.append(InputSpec("c", Tensor, SCALAR, sympy.Symbol("c"), lambda c: c.c))
    pset = TypedPrimitiveSet(
        "metapg_symbolic_c" if constants else "metapg_symbolic", inputs, [OutputSpec("y")],
        example_shapes=(("B", "1"), SCALAR))
    for name in OPS:
        if name in _BINARY:
            fn, sym = _BINARY[name]
            pset.add_op(name, [Tensor, Tensor], Tensor, fn, shape=broadcast, sympy=sym)
        else:
            fn, sym = _UNARY[name]
            pset.add_op(name, [Tensor], Tensor, fn, shape=_same, sympy=sym)
    return pset


def build_symbolic_constants_set() -> TypedPrimitiveSet:
    """Build the language with the constant input ``c`` (registered as ``"symbolic_c"``)."""
    return build_symbolic_set(constants=True)


def register_symbolic() -> None:
    """Register both languages, ``"symbolic"`` and ``"symbolic_c"`` (idempotent)."""
    for name, target in ((LANGUAGE, TARGET), (LANGUAGE_CONSTANTS, TARGET_CONSTANTS)):
        if name not in LANGUAGES:
            register_language(name, target)
