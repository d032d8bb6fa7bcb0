"""The failure score: a failed evaluation ranks below every working loss in selNSGA2, with
finite fitness values."""

from __future__ import annotations

import math

from deap import tools

from metapg_gp.scoring.records import EvalResult, Status, failure_score
from metapg_gp.search.nsga import deap_classes, objective_values


def test_failures_rank_below_every_working_score() -> None:
    """With 3 seeds, mean - std of a working but unstable loss is negative; a failed graph
    must still rank below it in selNSGA2."""
    objs = (("f_perf_adj", 1.0), ("f_gen_adj", 1.0))
    unstable = EvalResult(fingerprint="u", status=Status.OK,
                          scores={"f_perf_adj": 1 / 3 - math.sqrt(2) / 3,
                                  "f_gen_adj": 1 / 3 - math.sqrt(2) / 3})
    failed = EvalResult.failure(Status.NONFINITE, "boom")
    assert unstable.scores["f_perf_adj"] < 0  # per-seed [0, 0, 1]
    assert failure_score(1.0) < -0.5 <= unstable.scores["f_perf_adj"]
    cls = deap_classes([1.0, 1.0], list)
    inds = []
    for rec in (failed, unstable):
        ind = cls([rec.fingerprint])
        ind.fitness.values = objective_values(rec, objs)
        inds.append(ind)
    assert tools.selNSGA2(inds, 1)[0][0] == "u"
    assert all(math.isfinite(v) for ind in inds for v in ind.fitness.values)
