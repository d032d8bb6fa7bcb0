"""Graph JSON from a file: every malformed input is one GraphError line, and sizes are
bounded."""

from __future__ import annotations

import json

import pytest

from metapg_gp.genome.graph import MAX_GRAPH_SIZE, GraphError, LossGraph
from metapg_gp.zoo import sac

SAC = json.loads(sac().to_json())


@pytest.mark.parametrize(("text", "expected"), [
    (json.dumps({**SAC, "max_size": None}), "max_size"),
    (json.dumps({**SAC, "max_size": []}), "max_size"),
    (json.dumps({**SAC, "max_size": {}}), "max_size"),
    (json.dumps(SAC).replace('"max_size": 60', '"max_size": Infinity'), "max_size"),
    (json.dumps({**SAC, "max_size": 20_000, "nodes": SAC["nodes"] * 770}), "at most 1000"),
    (json.dumps({**SAC, "max_size": 20_000}), "'max_size' must be"),
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    (json.dumps([]), "'nodes' list"),
    (json.dumps({}), "'nodes' list"),
    (json.dumps({**SAC, "nodes": [*SAC["nodes"][:10],
                                  {"op": "abs", "args": [True]}, *SAC["nodes"][10:]]}),
     "list of integers"),
    (json.dumps({**SAC, "language": 3}), "'language'"),
    (json.dumps({**SAC, "language": "klingon"}), "unknown language"),
])
def test_malformed_graph_json_is_one_graph_error(text: str, expected: str) -> None:
    with pytest.raises(GraphError, match=expected) as info:
        LossGraph.from_json(text)
    assert len(str(info.value).splitlines()) == 1


def test_graph_size_is_bounded() -> None:
    with pytest.raises(GraphError, match=str(MAX_GRAPH_SIZE)):
        LossGraph(sac().nodes, max_size=MAX_GRAPH_SIZE + 1)
