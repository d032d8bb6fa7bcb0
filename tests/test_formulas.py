"""The readable-formula path is total and bounded: every valid graph prints, simplified or
not; SymPy's deadline leaves other timers alone, and a graph whose tree is too large to write
out is shown node by node, never handed to SymPy."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from cli_helpers import one_line_error
from typer.testing import CliRunner

from metapg_gp import formulas as fm
from metapg_gp.cli import app
from metapg_gp.genome.graph import LossGraph
from metapg_gp.zoo import GraphBuilder

DATA = Path(__file__).parent / "data"
runner = CliRunner()


@pytest.mark.parametrize("name", ["formula-escape-777-0.json", "formula-escape-777-1.json"])
def test_graphs_sympy_cannot_order_still_print(name: str) -> None:
    """Two random valid graphs whose ``Min``/``Max`` of unorderable numbers (``std(1)``,
    ``cumsum(sum_i(0))``) made SymPy raise ``ValueError: ... is not comparable``."""
    graph = LossGraph.load(DATA / name)
    text = fm.formulas(graph)
    assert set(text) == {"policy_loss", "critic_loss"}
    assert all(line.startswith(("L_π", "L_Q_i")) for line in text.values())
    assert fm.formulas(graph, latex=True)["critic_loss"].startswith("L_{Q_i}")
    assert fm.format_diff(fm.diff(graph))


def test_opaque_node_keeps_the_op_name_and_arguments() -> None:
    import sympy

    x = sympy.Symbol("x")
    expr = fm.opaque("min2", [x, sympy.Integer(1)])
    assert str(expr) == "min2(x, 1)"


def chain_graph(pairs: int = 23) -> LossGraph:
    """23 nested ``add2(atan(x), x)`` pairs over one critic value: 60 nodes, a tree of 2^24."""
    b = GraphBuilder()
    x = b.op("q", b.critic, b.s, b.a)
    for _ in range(pairs):
        x = b.op("add2", b.op("atan", x), x)
    lp = b.op("log_prob", b.op("dist", b.policy, b.s), b.op("sample", b.op("dist", b.policy, b.s)))
    nodes = [*b.nodes]
    from metapg_gp.genome.graph import Node

    return LossGraph([*nodes, Node("policy_loss", (lp,)), Node("critic_loss", (x,))])


@pytest.mark.timeout(60)
def test_simplify_deadline_keeps_other_timers() -> None:
    """The deadline is a child process: a SIGALRM handler and interval timer that another
    tool installed (pytest-timeout does) stay untouched."""
    fired: list[int] = []
    old = signal.signal(signal.SIGALRM, lambda *_: fired.append(1))
    signal.setitimer(signal.ITIMER_REAL, 50.0)
    try:
        x = __import__("sympy").Symbol("x")
        hard = sum(__import__("sympy").sin(x + k) ** k for k in range(1, 40))
        assert fm.simplify(hard, timeout_s=0.2) == hard
        assert signal.getitimer(signal.ITIMER_REAL)[0] > 0  # still armed
        assert signal.getsignal(signal.SIGALRM) is not old and not fired
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@pytest.mark.timeout(120)
def test_readable_formula_path_is_bounded(tmp_path: Path) -> None:
    g = chain_graph()
    assert len(g) == 60 and g.is_consistent and fm.too_large(g) == ["critic_loss"]
    text = fm.formulas(g)
    assert text["critic_loss"].startswith("L_Q_i = v") and "atan" in text["critic_loss"]
    assert fm.formulas(g, latex=True) == text  # node by node for LaTeX too
    with pytest.raises(fm.FormulaTooLargeError):
        fm.diff(g)
    path = tmp_path / "chain.json"
    path.write_text(g.to_json())
    for flags in ([], ["--latex"]):
        r = runner.invoke(app, ["show", str(path), *flags])
        assert r.exit_code == 0 and "v5" in r.output, r.output
    one_line_error(runner.invoke(app, ["show", str(path), "--diff"]), "too large")
