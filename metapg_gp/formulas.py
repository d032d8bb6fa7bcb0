"""Readable formulas of a loss graph with SymPy (paper Sec. 4.3 and App. E style).

The graph is converted by walking it, each primitive through its declared SymPy mapping
(never ``sympify(str(...))``). Each loss is shown as the expression inside the paper's E[...]
(the output node averages it over the batch, and over critics for a ``[B,K]`` loss).

The whole path is bounded, so no graph can hang ``metapg show`` or the end of a run:

- **size**: a DAG whose loss, written out as a tree (shared nodes repeated), has more than
  :data:`MAX_TREE_NODES` nodes is never handed to SymPy (23 nested ``add2(atan(x), x)`` pairs
  are 60 nodes but a tree of 2^24); it is shown node by node (:func:`node_listing`);
- **time**: ``sympy.simplify`` runs in a child process that is killed at its deadline (a
  signal-based timeout can be swallowed inside a garbage-collection callback and replaces
  other timers, such as pytest-timeout's); on timeout the unsimplified form is kept;
- **totality**: a primitive whose SymPy mapping refuses its arguments (``Min`` of two numbers
  it cannot order, such as ``std(1)``) becomes an opaque function of the op's name for that
  node (:func:`opaque`), so every valid graph has a formula.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import sympy

from metapg_gp.genome.graph import LossGraph
from metapg_gp.genome.trees import tree_size

DEFAULT_TIMEOUT_S = 5.0
MAX_TREE_NODES = 400
LOSS_LABELS = {"policy_loss": "L_π", "critic_loss": "L_Q_i"}
LATEX_LABELS = {"policy_loss": r"L_{\pi}", "critic_loss": r"L_{Q_i}"}


class FormulaTooLargeError(ValueError):
    """A loss whose tree form exceeds :data:`MAX_TREE_NODES` (shown node by node instead)."""


def too_large(graph: LossGraph, limit: int = MAX_TREE_NODES) -> list[str]:
    """The outputs whose expression tree would exceed ``limit`` nodes."""
    return [o for o, i in graph.output_indices.items()
            if tree_size(graph, graph.nodes[i].args[0]) > limit]


def opaque(op: str, args: Sequence[sympy.Basic]) -> sympy.Basic:
    """``op(args)`` as an undefined SymPy function: printed as is, never evaluated."""
    return sympy.Function(op)(*args)


def expressions(graph: LossGraph, *, limit: int = MAX_TREE_NODES) -> dict[str, sympy.Basic]:
    """Unsimplified SymPy expression of each output's argument.

    Raises:
        FormulaTooLargeError: when a loss's tree exceeds ``limit`` nodes.
    """
    big = too_large(graph, limit)
    if big:
        raise FormulaTooLargeError(f"the {big[0]} expression has more than {limit} nodes")
    pset = graph.pset
    memo: dict[int, sympy.Basic] = {}
    for i in sorted(graph.active()):
        node = graph.nodes[i]
        if node.op in pset.inputs:
            memo[i] = pset.inputs[node.op].symbol
        else:
            args = [memo[a] for a in node.args]
            try:
                memo[i] = pset.ops[node.op].sympy(*args)
            except (ValueError, TypeError):  # SymPy refuses e.g. Min of unorderable numbers
                memo[i] = opaque(node.op, args)
    return {o: memo[graph.nodes[i].args[0]] for o, i in graph.output_indices.items()}


def node_listing(graph: LossGraph) -> dict[str, str]:
    """Each loss as its active nodes in order (the fallback view, linear in graph size):
    ``L_π = v24 where v9 = dist(policy, s); v10 = sample(v9); ...``."""
    out = {}
    inputs = graph.pset.inputs
    for o, i in graph.output_indices.items():
        root = graph.nodes[i].args[0]

        def name(j: int) -> str:
            return graph.nodes[j].op if graph.nodes[j].op in inputs else f"v{j}"

        steps = [f"v{j} = {graph.nodes[j].op}({', '.join(name(a) for a in graph.nodes[j].args)})"
                 for j in sorted(graph.active(o)) if graph.nodes[j].op not in inputs]
        out[o] = f"{LOSS_LABELS.get(o, o)} = {name(root)}" + (
            f" where {'; '.join(steps)}" if steps else "")
    return out


# ---------------------------------------------------------------------------- simplification
def _serve(conn: Any) -> None:
    """Child process: simplify each expression received until the pipe closes."""
    while True:
        try:
            expr = conn.recv()
        except EOFError:
            return
        try:
            conn.send(sympy.simplify(expr))
        except Exception:  # noqa: BLE001 - simplification is best effort
            conn.send(None)


class Simplifier:
    """``sympy.simplify`` in a child process with a hard deadline per expression.

    One child serves many expressions; a child that runs past a deadline is killed and the
    next expression starts a fresh one. Where no child can be started (a daemonic worker
    process, say) expressions are returned unsimplified.

    Args:
        timeout_s: Seconds each expression may take.
    """

    def __init__(self, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        self.timeout_s = timeout_s
        self._proc: Any = None
        self._conn: Any = None

    def _start(self) -> bool:
        method = "fork" if sys.platform.startswith("linux") else "spawn"
        ctx: Any = multiprocessing.get_context(method)
        try:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(child,), daemon=True)
            proc.start()
        except (OSError, AssertionError, ValueError):  # e.g. inside a daemonic process
            return False
        child.close()
        self._proc, self._conn = proc, parent
        return True

    def __call__(self, expr: sympy.Basic) -> sympy.Basic | None:
        """The simplified expression, or None on timeout, error or no child."""
        if self.timeout_s <= 0 or (self._proc is None and not self._start()):
            return None
        try:
            self._conn.send(expr)
            if self._conn.poll(self.timeout_s):
                return self._conn.recv()
        except (OSError, EOFError, ValueError):
            pass
        self.close()  # past its deadline (or broken): kill it
        return None

    def close(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.join(1.0)
            self._conn.close()
        self._proc = self._conn = None

    def __enter__(self) -> Simplifier:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _keep_shorter(expr: sympy.Basic, out: sympy.Basic | None) -> sympy.Basic:
    """The simplified form only when it has strictly fewer operations, so an expression
    already in the paper's shape (``(r + gamma (...) - Q)^2``) stays as written."""
    if out is None or sympy.count_ops(out) >= sympy.count_ops(expr):
        return expr
    return out


def simplify(expr: sympy.Basic, timeout_s: float = DEFAULT_TIMEOUT_S,
             simplifier: Simplifier | None = None) -> sympy.Basic:
    """``sympy.simplify`` under a hard deadline; the input itself on timeout or error.

    Args:
        expr: The expression.
        timeout_s: Seconds it may take.
        simplifier: A running :class:`Simplifier` to reuse (one child for many calls).
    """
    if simplifier is not None:
        return _keep_shorter(expr, simplifier(expr))
    with Simplifier(timeout_s) as own:
        return _keep_shorter(expr, own(expr))


def simplified(graph: LossGraph, timeout_s: float = DEFAULT_TIMEOUT_S,
               simplifier: Simplifier | None = None) -> dict[str, sympy.Basic]:
    """Simplified expression of each loss.

    Raises:
        FormulaTooLargeError: see :func:`expressions`.
    """
    exprs = expressions(graph)
    if simplifier is not None:
        return {o: simplify(e, simplifier=simplifier) for o, e in exprs.items()}
    with Simplifier(timeout_s) as own:
        return {o: simplify(e, simplifier=own) for o, e in exprs.items()}


def formulas(graph: LossGraph, *, latex: bool = False, simplify_: bool = True,
             timeout_s: float = DEFAULT_TIMEOUT_S,
             simplifier: Simplifier | None = None) -> dict[str, str]:
    """Each loss as text (``L_π = E[...]``) or LaTeX; never raises on a valid graph.

    A loss too large to write out is given by :func:`node_listing` (also for ``latex``).

    Args:
        graph: The loss graph.
        latex: LaTeX instead of text.
        simplify_: Simplify first (bounded by ``timeout_s`` per loss).
        timeout_s: Seconds each simplification may take.
        simplifier: A running :class:`Simplifier` to reuse.
    """
    if too_large(graph):
        return node_listing(graph)
    exprs = (simplified(graph, timeout_s, simplifier) if simplify_ else expressions(graph))
    if latex:
        return {o: rf"{LATEX_LABELS.get(o, o)} = \mathbb{{E}}\left[{sympy.latex(e)}\right]"
                for o, e in exprs.items()}
    return {o: f"{LOSS_LABELS.get(o, o)} = E[{text(e)}]" for o, e in exprs.items()}


def text(expr: sympy.Basic) -> str:
    """One-line text of an expression with the readable symbols (γ for gamma)."""
    return sympy.sstr(expr).replace("gamma", "γ")


# ---------------------------------------------------------------------------- diff
@dataclass(frozen=True)
class LossDiff:
    """Terms of one loss added (the paper's blue) and removed (red) relative to a reference."""

    added: tuple[sympy.Basic, ...]
    removed: tuple[sympy.Basic, ...]


_HOLE = sympy.Symbol("·")


def _terms(expr: sympy.Basic) -> set[sympy.Basic]:
    return set(sympy.preorder_traversal(expr))


def _shares(expr: sympy.Basic, ref: set[sympy.Basic]) -> bool:
    return any(e in ref and (e.is_Symbol or not e.is_Atom) for e in sympy.preorder_traversal(expr))


def _changes(expr: sympy.Basic, ref: set[sympy.Basic]) -> list[sympy.Basic]:
    """Outermost pieces of ``expr`` absent from ``ref``.

    A new function wrapped around shared material is reported as the wrapper alone, ``f(·)``,
    plus the changes inside it; an application of a function that ``ref`` never applies,
    whose arguments all appear there (``log π(ã_{t+1}|s_{t+1})`` when ``ã_{t+1}`` and
    ``s_{t+1}`` are used elsewhere), is reported whole; a term of a sum that is new apart
    from its sign is reported with its sign (``-log π(·)``, as the paper marks removed terms).
    """
    if expr in ref:
        return []
    if expr.is_Atom:
        return [expr] if expr.is_Symbol else []
    if isinstance(expr, sympy.Add):
        out = []
        for term in expr.args:
            inner = _changes(term, ref)
            coeff, core = term.as_coeff_Mul()
            out += [term] if coeff != 1 and inner == [core] else inner
        return out
    inner = [c for a in expr.args for c in _changes(a, ref)]
    if isinstance(expr, (sympy.Mul, sympy.Pow)):
        return inner
    if not any(_shares(a, ref) for a in expr.args) or all(a.is_Atom for a in expr.args):
        return [expr]
    if len(expr.args) == 1 and not any(e.func == expr.func for e in ref):
        return [expr.func(_HOLE), *inner]
    if inner or any(e.func == expr.func for e in ref):
        return inner  # the same function is there: the change is in its arguments
    return [expr]


def _unique(terms: list[sympy.Basic]) -> tuple[sympy.Basic, ...]:
    return tuple(dict.fromkeys(terms))


def diff(graph: LossGraph, reference: LossGraph | None = None,
         timeout_s: float = DEFAULT_TIMEOUT_S,
         simplifier: Simplifier | None = None) -> dict[str, LossDiff]:
    """Subexpressions present in one loss and not the other (reference: the SAC warm start).

    Raises:
        FormulaTooLargeError: when either graph is too large to write out.
    """
    if reference is None:
        from metapg_gp.zoo import sac

        reference = sac()
    with Simplifier(timeout_s) as own:
        use = simplifier or own
        mine, theirs = simplified(graph, simplifier=use), simplified(reference, simplifier=use)
    return {o: LossDiff(added=_unique(_changes(mine[o], _terms(theirs[o]))),
                        removed=_unique(_changes(theirs[o], _terms(mine[o]))))
            for o in mine}


def format_diff(d: dict[str, LossDiff]) -> str:
    """Text view of :func:`diff`: one line per added and per removed term."""
    lines = []
    for o, ld in d.items():
        lines.append(f"{LOSS_LABELS.get(o, o)}:")
        lines += [f"  added    {text(t)}" for t in ld.added]
        lines += [f"  removed  {text(t)}" for t in ld.removed]
        if not ld.added and not ld.removed:
            lines.append("  (same as the reference)")
    return "\n".join(lines)


def readable(graph: LossGraph, *, simplifier: Simplifier | None = None) -> dict[str, str]:
    """Formulas for reports: :func:`formulas`, or the node listing when anything fails (a
    display must never fail a report)."""
    try:
        return formulas(graph, simplifier=simplifier)
    except Exception as exc:  # noqa: BLE001
        out = node_listing(graph)
        out["note"] = f"formula unavailable: {type(exc).__name__}"
        return out


def readable_many(graphs: Sequence[LossGraph],
                  timeout_s: float = DEFAULT_TIMEOUT_S) -> list[dict[str, str]]:
    """:func:`readable` for many graphs with one simplification child process."""
    with Simplifier(timeout_s) as simplifier:
        return [readable(g, simplifier=simplifier) for g in graphs]
