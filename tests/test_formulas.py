"""The readable-formula path is total: every valid graph prints, simplified or not."""

from __future__ import annotations

from pathlib import Path

import pytest

from metapg_gp import formulas as fm
from metapg_gp.genome.graph import LossGraph

DATA = Path(__file__).parent / "data"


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
