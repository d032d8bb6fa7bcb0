"""Kinds (DEAP types) and symbolic tensor shapes of the search language (App. A.1;
docs/design.md "Kinds and shapes").

Every ``Tensor`` value is concretely a tensor ``[..., rows, cols]``; its symbolic shape is the
pair ``(rows, cols)`` with rows in ``{"B", "1"}`` and cols in ``{"S", "A", "K", "1"}``. A
whole-array reduction gives ``("1", "1")``: a scalar kept two-dimensional, so that every
operation is polymorphic in leading dimensions (the lockstep trainer may evaluate a loss for
all seeds at once on ``[N, B, ...]`` tensors without ``vmap``). Broadcasting follows numpy on
symbolic dims: equal, or one of them is ``"1"``.
"""

from __future__ import annotations

from collections.abc import Mapping


class Tensor:
    """Kind of tensor-valued nodes (DEAP type)."""


class Dist:
    """Kind of an action distribution ``pi(.|state)`` (a tanh-squashed Gaussian, as in SB3)."""


class PolicyNet:
    """Kind of the policy network input."""


class CriticNet:
    """Kind of the (stacked) critic and target-critic inputs."""


Shape = tuple[str, str]
"""Symbolic shape ``(rows, cols)``; ``("1", "1")`` is a scalar."""

SCALAR: Shape = ("1", "1")

# Concrete sizes used to check shape rules against torch; all distinct so that a rule that
# confuses two dims is caught.
DUMMY_SIZES: Mapping[str, int] = {"B": 7, "S": 5, "A": 3, "K": 2, "1": 1}


class ShapeError(ValueError):
    """Raised by a shape rule when its argument shapes are incompatible."""


def broadcast(*shapes: Shape) -> Shape:
    """Numpy broadcasting on symbolic shapes.

    Raises:
        ShapeError: when two dims on one axis differ and neither is ``"1"``.
    """
    first = shapes[0]
    for s in shapes:
        if s != first:
            break
    else:  # the common case in a graph: equal shapes, nothing to check
        return first
    out: list[str] = []
    for axis in range(2):
        dims = {s[axis] for s in shapes} - {"1"}
        if len(dims) > 1:
            raise ShapeError(f"cannot broadcast {' with '.join(map(format_shape, shapes))}")
        out.append(dims.pop() if dims else "1")
    return (out[0], out[1])


def format_shape(shape: Shape | None) -> str:
    """``("B", "K")`` -> ``"[B,K]"``; scalars print as ``"[]"``."""
    if shape is None:
        return "?"
    return "[]" if shape == SCALAR else f"[{shape[0]},{shape[1]}]"


def concrete(shape: Shape, sizes: Mapping[str, int] = DUMMY_SIZES) -> tuple[int, int]:
    """Concrete sizes of a symbolic shape."""
    return (sizes[shape[0]], sizes[shape[1]])
