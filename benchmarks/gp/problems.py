"""The symbolic-regression problems: Nguyen-1..8 and DEAP's 1-D ``deap.benchmarks.gp`` ones.

Nguyen-1..8 (Uy et al. 2011, "Semantically-based crossover in genetic programming"; the
sampling of the DSR/SRBench literature): 20 points drawn uniformly, ``U[-1, 1]`` for 1..6,
``U[0, 2]`` for 7 and ``U[0, 4]`` for 8. DEAP's ``deap.benchmarks.gp`` has two functions of
one variable: ``salustowicz_1d`` (Keijzer-5 / Vladislavleva, on its documented range
``[0, 10]``, 101 evenly spaced points) and ``unwrapped_ball`` with ``n = 1`` (on its documented
range ``[-2, 8]``, 101 evenly spaced points); the others (kotanchek, salustowicz_2d,
rational_polynomial, sin_cos, ripple, rational_polynomial2) take 2 or 3 variables and do not
fit a one-input language. The targets of the DEAP functions are computed by DEAP's own code.

Each problem's sample is drawn once from a generator seeded by the problem's name, so every
run of both methods sees the same points.

Settings are chosen on other functions, never reported (:data:`SETTINGS_NAMES`): Koza-2
``x^5 - 2x^3 + x`` and Koza-3 ``x^6 - 2x^4 + x^2`` (Koza 1994, "Genetic Programming II"; 20
points ``U[-1, 1]`` as in McDermott et al. 2012, "Genetic programming needs better
benchmarks") and Keijzer-1 ``0.3 x sin(2 pi x)`` (Keijzer 2003, "Improving symbolic regression
with interval arithmetic and linear scaling"; ``x`` in ``[-1, 1]`` step 0.1, 21 points). Koza-1
(``x^4 + x^3 + x^2 + x``) is Nguyen-2 and Keijzer-4 is ``salustowicz_1d``, so neither is used.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass

import torch
from deap.benchmarks import gp as deap_gp

from primitives.symbolic import RegressionContext


@dataclass(frozen=True)
class Problem:
    """One target function and its fixed sample.

    Attributes:
        name: E.g. ``nguyen-1``.
        formula: The target, as text.
        context: The sample of ``x`` (what a graph's inputs read).
        target: The targets ``[B, 1]`` at those points.
    """

    name: str
    formula: str
    context: RegressionContext
    target: torch.Tensor


@dataclass(frozen=True)
class _Spec:
    formula: str
    fn: Callable[[float], float]
    sample: Callable[[random.Random], list[float]]


def _uniform(lo: float, hi: float, n: int = 20) -> Callable[[random.Random], list[float]]:
    return lambda rng: sorted(rng.uniform(lo, hi) for _ in range(n))


def _grid(lo: float, hi: float, n: int = 101) -> Callable[[random.Random], list[float]]:
    return lambda rng: [lo + (hi - lo) * k / (n - 1) for k in range(n)]


SPECS: dict[str, _Spec] = {
    "nguyen-1": _Spec("x^3 + x^2 + x", lambda x: x**3 + x**2 + x, _uniform(-1, 1)),
    "nguyen-2": _Spec("x^4 + x^3 + x^2 + x", lambda x: x**4 + x**3 + x**2 + x, _uniform(-1, 1)),
    "nguyen-3": _Spec("x^5 + x^4 + x^3 + x^2 + x", lambda x: sum(x**k for k in range(1, 6)),
                      _uniform(-1, 1)),
    "nguyen-4": _Spec("x^6 + x^5 + x^4 + x^3 + x^2 + x",
                      lambda x: sum(x**k for k in range(1, 7)), _uniform(-1, 1)),
    "nguyen-5": _Spec("sin(x^2) cos(x) - 1", lambda x: math.sin(x**2) * math.cos(x) - 1,
                      _uniform(-1, 1)),
    "nguyen-6": _Spec("sin(x) + sin(x + x^2)", lambda x: math.sin(x) + math.sin(x + x**2),
                      _uniform(-1, 1)),
    "nguyen-7": _Spec("log(x + 1) + log(x^2 + 1)",
                      lambda x: math.log(x + 1) + math.log(x**2 + 1), _uniform(0, 2)),
    "nguyen-8": _Spec("sqrt(x)", math.sqrt, _uniform(0, 4)),
    "salustowicz_1d": _Spec("exp(-x) x^3 cos(x) sin(x) (cos(x) sin(x)^2 - 1)  [deap]",
                            lambda x: deap_gp.salustowicz_1d([x]), _grid(0, 10)),
    "unwrapped_ball": _Spec("10 / (5 + (x - 3)^2)  [deap, n=1]",
                            lambda x: deap_gp.unwrapped_ball([x]), _grid(-2, 8)),
}
NAMES: tuple[str, ...] = tuple(SPECS)
"""The reported functions."""

SETTINGS_SPECS: dict[str, _Spec] = {
    "koza-2": _Spec("x^5 - 2x^3 + x", lambda x: x**5 - 2 * x**3 + x, _uniform(-1, 1)),
    "koza-3": _Spec("x^6 - 2x^4 + x^2", lambda x: x**6 - 2 * x**4 + x**2, _uniform(-1, 1)),
    "keijzer-1": _Spec("0.3 x sin(2 pi x)", lambda x: 0.3 * x * math.sin(2 * math.pi * x),
                       _grid(-1, 1, 21)),
}
SETTINGS_NAMES: tuple[str, ...] = tuple(SETTINGS_SPECS)
"""The functions settings are chosen on (never reported)."""


def make_problem(name: str) -> Problem:
    """The problem ``name`` (one of :data:`NAMES` or :data:`SETTINGS_NAMES`) with its fixed
    sample.

    Args:
        name: A key of :data:`SPECS` or :data:`SETTINGS_SPECS`.

    Raises:
        ValueError: unknown name.
    """
    specs = {**SPECS, **SETTINGS_SPECS}
    if name not in specs:
        raise ValueError(f"unknown function {name!r}; expected one of: "
                         f"{', '.join(NAMES + SETTINGS_NAMES)}")
    spec = specs[name]
    xs = spec.sample(random.Random(name))
    context = RegressionContext.from_points(xs)
    target = torch.tensor([[spec.fn(x)] for x in xs], dtype=torch.float64)
    return Problem(name, spec.formula, context, target)
