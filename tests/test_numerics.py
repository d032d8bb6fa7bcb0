"""The numerics fingerprint (metapg_gp.train.numerics): pinned, the same in two fresh processes,
and stamped on every record; rows of different numerics are never paired."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch

from metapg_gp.train.numerics import UNKNOWN, numerics_fingerprint, numerics_of

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "numerics.json"
PROBE = "from metapg_gp.train.numerics import numerics_fingerprint as f; print(f())"


def _fresh() -> str:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         timeout=300, cwd=ROOT, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_training_numerics_are_the_golden_ones() -> None:
    """A failure here means a change altered what training computes, to the last bit."""
    key = f"{torch.__version__} {torch.backends.cpu.get_cpu_capability()}"
    golden = json.loads(GOLDEN.read_text()).get(key)
    got = _fresh()
    stores = sorted(str(p.parent.relative_to(ROOT))
                    for p in (ROOT / "docs" / "results").rglob("run.sqlite"))
    assert golden is not None, (f"no golden numerics for {key!r} in {GOLDEN}: this torch or "
                                f"CPU trains with numerics {got}; add it if that is expected")
    assert got == golden, (
        f"training numerics changed: fingerprint {got}, golden {golden} ({key}). Every "
        f"committed result was trained with numerics {golden} or older (stores: "
        f"{', '.join(stores)}); if the change is intended, put {got} in {GOLDEN.name} and "
        "say in CHANGELOG.md that those results are from older numerics")


def test_the_fingerprint_is_the_same_in_two_fresh_processes_and_this_one() -> None:
    assert _fresh() == _fresh() == numerics_fingerprint()


def test_records_carry_their_stamp_and_old_ones_read_as_unknown() -> None:
    from tiny import tiny_budget

    from metapg_gp.scoring.evaluate import evaluate

    rec = evaluate("sac", "pendulum", [0], tiny_budget("tiny-stamp", episodes=1), hurdle=False)
    assert rec.extra["stamp"]["numerics"] == numerics_fingerprint()
    assert rec.extra["stamp"]["version"]
    assert numerics_of(rec.extra) == numerics_fingerprint()
    assert numerics_of({}) == UNKNOWN == numerics_of({"stamp": "x"})
    bad = evaluate("sac", "pendulum", [0], "no-such-budget")
    assert bad.status.failed and bad.extra["stamp"]["numerics"] == numerics_fingerprint()


def test_rows_of_different_numerics_are_not_paired() -> None:
    from metapg_gp.reports.reproduce import Cell, Row, compare, score_cell
    from metapg_gp.scoring.records import EvalResult, Status

    def rec(numerics: str, perf: list[float]) -> EvalResult:
        return EvalResult(fingerprint="x", status=Status.OK, seeds=[0, 1, 2],
                          per_seed={"f_perf": perf, "f_gen": perf},
                          scores={"f_perf": 0.5, "f_gen": 0.5},
                          extra={"stamp": {"numerics": numerics}})

    row = Row(key="perf", paper="Best performer", loss="sac")
    sac = score_cell(Row(key="sac", paper="Warm-start SAC", loss="sac"),
                     rec("aaa", [0.1, 0.2, 0.3]), None, 1.0)
    same = score_cell(row, rec("aaa", [0.5, 0.6, 0.7]), None, 1.0)
    other = score_cell(row, rec("bbb", [0.5, 0.6, 0.7]), None, 1.0)
    assert compare(same, sac) and compare(other, sac) == {}
    assert isinstance(sac, Cell)
