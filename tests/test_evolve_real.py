"""`metapg evolve --preset pendulum-quick`, shortened, with the real evaluator (lockstep SAC
training on Gym Pendulum), then `show`, `plot` and `validate` on its run directory."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from metapg_gp.cli import app


@pytest.mark.slow
def test_real_quick_evolution_then_show_plot_validate(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    runner = CliRunner()
    d = tmp_path / "run"
    r = runner.invoke(app, ["evolve", "--preset", "pendulum-quick", "--generations", "0",
                            "--population", "2", "--run-dir", str(d), "--backend", "process",
                            "--workers", "2", "--quiet"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    data = json.loads((d / "pareto.json").read_text())
    assert data["members"], "the front is empty"
    from metapg_gp.search.store import RunStore

    with RunStore.open(d, readonly=True) as store:  # the warm start: trained first, always
        sac = [e.record for e in store.evaluations("train")
               if e.key.startswith("65aedd1d14") and e.source == "evaluated"]
    assert len(sac) == 1, "the warm start's record (fingerprint 65aedd1d14) is missing"
    assert sac[0].scores["f_perf_adj"] > 0.6  # trained SAC, well above a random policy's 0.40
    show = runner.invoke(app, ["show", str(d)])
    assert show.exit_code == 0 and "L_π = E[" in show.stdout and "warm start" in show.stdout
    assert runner.invoke(app, ["plot", str(d)]).exit_code == 0
    assert (d / "population.png").exists() and (d / "perturbation.png").exists()
    r = runner.invoke(app, ["validate", str(d), "--seeds", "2", "--top", "1", "--backend",
                            "process", "--workers", "2"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    data = json.loads((d / "pareto.json").read_text())
    assert data["run"]["seeds"]["validation"] == [1000, 1001]
    assert any(m["meta_validation"] for m in data["members"])
