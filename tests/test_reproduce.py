"""Reproducing the paper: the shipped numbers are the paper's, the tables' statistics and
seed-paired verdicts on synthetic cells (holds, reversed, unresolved), tables rebuilt from a
cells file without training, the reproduce command end to end with a killed run resumed, and
the entropy / gradient-norm log of both engines."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from cli_helpers import finished, kill_when
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from typer.testing import CliRunner

from metapg_gp.cli import app
from metapg_gp.errors import ConfigError
from metapg_gp.reports import reproduce as rp
from metapg_gp.reports.paper import reported_scores, reported_transfer
from metapg_gp.scoring import stats
from metapg_gp.scoring.records import EvalResult
from metapg_gp.search.cells import Row, baseline_rows, default_rows, select_rows
from metapg_gp.status import Status

runner = CliRunner()

# The paper's App. D tables (comparison_cartpole, _walker, _pendulum, _ant, _humanoid):
# f_perf, f~_perf, f_gen, f~_gen, instability perf, instability gen; transcribed from the LaTeX.
PAPER_SCORES = """
cartpole|Pareto 1: Best performer|0.871|0.868|0.475|0.459|0.33|0.59
cartpole|Pareto 2|0.857|0.856|0.513|0.488|0.11|0.93
cartpole|Pareto 3|0.857|0.855|0.514|0.489|0.22|0.93
cartpole|Pareto 4|0.856|0.854|0.517|0.493|0.22|0.89
cartpole|Pareto 5|0.855|0.853|0.520|0.497|0.22|0.85
cartpole|Pareto 6|0.854|0.852|0.531|0.514|0.22|0.63
cartpole|Pareto 7|0.798|0.788|0.540|0.524|1.11|0.59
cartpole|Pareto 8|0.794|0.784|0.546|0.528|1.11|0.67
cartpole|Pareto 9|0.783|0.776|0.569|0.543|0.78|0.96
cartpole|Pareto 10: Best generalizer|0.770|0.756|0.570|0.551|1.55|0.70
cartpole|Warm-start SAC|0.845|0.836|0.487|0.460|1.0|1.0
cartpole|ACME SAC HPT Perf|0.865|0.864|0.372|0.312|0.11|2.22
cartpole|ACME SAC HPT Gen|0.845|0.833|0.518|0.478|1.33|1.48
walker|Pareto 1: Best performer|0.963|0.961|0.544|0.526|1.0|18.0
walker|Pareto 2|0.962|0.959|0.536|0.524|1.0|12.0
walker|Pareto 3|0.960|0.958|0.542|0.527|1.5|15.0
walker|Pareto 4|0.959|0.956|0.541|0.528|1.0|13.0
walker|Pareto 5|0.960|0.955|0.541|0.532|1.5|9.0
walker|Pareto 6|0.954|0.951|0.555|0.546|2.5|9.0
walker|Pareto 7: Best generalizer|0.955|0.950|0.569|0.554|2.5|15.0
walker|Warm-start SAC|0.028|0.026|0.033|0.032|1.0|1.0
walker|ACME SAC HPT Perf|0.968|0.965|0.444|0.430|1.5|14.0
walker|ACME SAC HPT Gen|0.926|0.918|0.510|0.498|4.0|12.0
pendulum|Pareto 1: Best performer|0.887|0.877|0.360|0.349|0.45|0.73
pendulum|Pareto 2|0.885|0.876|0.381|0.364|0.41|1.13
pendulum|Pareto 3|0.887|0.877|0.391|0.377|0.45|0.93
pendulum|Pareto 4|0.887|0.876|0.392|0.379|0.45|0.87
pendulum|Pareto 5|0.887|0.876|0.393|0.386|0.41|0.47
pendulum|Pareto 6|0.886|0.876|0.433|0.415|0.45|1.20
pendulum|Pareto 7|0.886|0.875|0.437|0.418|0.45|1.27
pendulum|Pareto 8: Best generalizer|0.868|0.834|0.445|0.424|1.55|1.40
pendulum|Warm-start SAC|0.879|0.857|0.383|0.368|1.0|1.0
pendulum|ACME SAC HPT Perf|0.880|0.866|0.392|0.380|0.64|0.80
pendulum|ACME SAC HPT Gen|0.879|0.865|0.400|0.391|0.64|0.60
ant|Ant performer|0.770|0.729|0.627|0.592|0.77|0.97
ant|Humanoid performer|0.643|0.526|0.553|0.467|2.21|2.39
ant|Warm-start SAC (HP tuned)|0.685|0.632|0.573|0.537|1.0|1.0
humanoid|Ant performer|0.440|0.374|0.420|0.384|0.63|0.51
humanoid|Humanoid performer|0.474|0.391|0.462|0.420|0.80|0.60
humanoid|Warm-start SAC (HP tuned)|0.514|0.410|0.450|0.380|1.0|1.0
"""

# App. E.4 tables benchmark_cartpole, _walker, _pendulum: f~_perf, f~_gen under the best-
# performance configuration, then under the best-generalizability configuration.
PAPER_TRANSFER = """
cartpole|Cartpole|0.868|0.459|0.756|0.551
cartpole|Walker Perf.|0.839|0.403|0.802|0.415
cartpole|Walker Gen.|0.576|0.335|0.576|0.335
cartpole|Pendulum Perf.|0.856|0.478|0.846|0.523
cartpole|Pendulum Gen.|0.804|0.438|0.687|0.469
cartpole|ACME SAC|0.864|0.312|0.833|0.478
walker|Cartpole Perf.|0.955|0.477|0.952|0.521
walker|Cartpole Gen.|0.029|0.031|0.024|0.034
walker|Walker|0.961|0.526|0.950|0.554
walker|Pendulum Perf.|0.466|0.230|0.466|0.230
walker|Pendulum Gen.|0.905|0.465|0.903|0.483
walker|ACME SAC|0.965|0.430|0.918|0.498
pendulum|Cartpole Perf.|0.862|0.329|0.857|0.349
pendulum|Cartpole Gen.|0.821|0.323|0.821|0.323
pendulum|Walker Perf.|0.860|0.324|0.813|0.375
pendulum|Walker Gen.|0.849|0.319|0.679|0.388
pendulum|Pendulum|0.877|0.349|0.834|0.424
pendulum|ACME SAC|0.865|0.380|0.865|0.391
"""


def _rows(text: str) -> list[list[str]]:
    return [line.split("|") for line in text.strip().splitlines()]


def test_shipped_paper_scores_equal_the_papers_tables() -> None:
    shipped = [(r.env, r.algorithm, r.f_perf, r.f_perf_adj, r.f_gen, r.f_gen_adj,
                r.instability_perf, r.instability_gen) for r in reported_scores()]
    want = [(e, a, *map(float, xs)) for e, a, *xs in _rows(PAPER_SCORES)]
    assert shipped == want
    assert {r.table for r in reported_scores()} == {
        f"tab:comparison_{e}" for e in ("cartpole", "walker", "pendulum", "ant", "humanoid")}


def test_shipped_transfer_numbers_equal_the_papers_tables() -> None:
    shipped = [(r.env, r.algorithm, *r.perf_config, *r.gen_config) for r in reported_transfer()]
    assert shipped == [(e, a, *map(float, xs)) for e, a, *xs in _rows(PAPER_TRANSFER)]


SAC_PERF, SAC_GEN = [0.80, 0.85, 0.90], [0.40, 0.45, 0.50]


def _record(env: str, f_perf: list[float], f_gen: list[float], seeds: list[int] | None = None
            ) -> EvalResult:
    scores = {}
    for m, xs in (("f_perf", f_perf), ("f_gen", f_gen)):
        scores[m], scores[f"{m}_adj"] = float(np.mean(xs)), float(np.mean(xs) - np.std(xs))
    return EvalResult(fingerprint="x", status=Status.OK, scores=scores,
                      per_seed={"f_perf": f_perf, "f_gen": f_gen},
                      seeds=seeds or [1000, 1001, 1002], env=env, budget="paper",
                      extra={"cpu_s": 1.0, "per_config": {}}, protocol="train200-eval2000")


def _table(gen_delta: list[float]) -> list[rp.Cell]:
    """Synthetic pendulum cells: the performer is above SAC on every seed, the generalizer
    differs from SAC by ``gen_delta`` per seed."""
    rows = {r.key: r for r in default_rows("pendulum")}
    perf = [x + d for x, d in zip(SAC_PERF, (0.04, 0.06, 0.08))]
    gen = [x + d for x, d in zip(SAC_GEN, gen_delta)]
    return rp.cells([rows["sac"], rows["perf"], rows["gen"]],
                    [_record("pendulum", SAC_PERF, SAC_GEN), _record("pendulum", perf, SAC_GEN),
                     _record("pendulum", SAC_PERF, gen)], "pendulum", 1.0)


def test_table_gives_t_intervals_std_adjusted_and_paired_verdicts() -> None:
    lines = {ln["row"]: ln for ln in rp.table_rows(_table([0.05, -0.04, 0.01]))}
    sac, perf, gen = lines["sac"], lines["perf"], lines["gen"]
    half = 4.302653 * 0.05 / 3 ** 0.5  # t_2 * s / sqrt(n), s the sample std
    assert sac["f_perf ours"] == f"0.850 [{0.85 - half:.3f}, {0.85 + half:.3f}]"
    assert sac["f_perf std"] == f"{np.std(SAC_PERF):.3f}"  # ddof = 0
    assert sac["f_perf_adj ours"] == f"{0.85 - np.std(SAC_PERF):.3f}" and sac["n"] == "3"
    assert sac["f_perf paper"] == "0.879" and sac["verdict"] == ""
    assert sac["Δf_perf vs SAC (paired)"] == "—"
    # the performer: above SAC on every seed, a paired interval above 0
    assert perf["Δf_perf vs SAC (paired)"] == "+0.060 [+0.010, +0.110]"
    assert perf["P(f_perf > SAC)"] == f"{7 / 9:.3f}" and perf["verdict"] == "holds"
    assert perf["paper's direction"].startswith("above SAC on f_perf_adj (0.877 vs 0.857)")
    # the generalizer: above SAC in the point estimate, but its paired interval holds 0
    assert float(gen["f_gen ours"].split()[0]) > float(sac["f_gen ours"].split()[0])
    assert gen["verdict"] == "unresolved at n = 3"
    gen_seeds = [x + d for x, d in zip(SAC_GEN, (0.05, -0.04, 0.01))]
    assert gen["f_gen IQM"] == f"{stats.iqm(gen_seeds):.3f}"


def test_verdict_reversed_and_paper_below() -> None:
    lines = {ln["row"]: ln for ln in rp.table_rows(_table([-0.03, -0.04, -0.05]))}
    assert lines["gen"]["verdict"] == "reversed"
    rows = {r.key: r for r in default_rows("humanoid")}  # the paper: below SAC on humanoid
    table = rp.cells([rows["sac"], rows["humanoid_perf"]],
                     [_record("humanoid", SAC_PERF, SAC_GEN),
                      _record("humanoid", [x - 0.1 for x in SAC_PERF], SAC_GEN)],
                     "humanoid", 1.0)
    line = rp.table_rows(table)[1]
    assert line["paper's direction"].startswith("below SAC") and line["verdict"] == "holds"


def test_walker_rows_include_the_target_critic_reading_without_a_paper_value() -> None:
    rows = {r.key: r for r in default_rows("walker")}
    reading = rows["walker_gen_targ"]
    assert reading.loss == "walker_gen_targ" and reading.selected_for is None
    assert "not the printed equation" in reading.note
    assert "walker_gen_targ" not in {r.key for r in default_rows("cartpole")}


def test_rows_keep_every_baseline_named_on_the_command_line() -> None:
    paper, ppo = default_rows("pendulum"), baseline_rows(["sb3-ppo"])

    def keys(rows: list[Row]) -> list[str]:
        return [r.key for r in rows]

    assert keys(select_rows(paper, ppo, ["sac"], "pendulum")) == ["sac", "sb3-ppo"]
    assert keys(select_rows(paper, ppo, ["sb3-ppo", "sac"], "pendulum")) == ["sb3-ppo", "sac"]
    assert keys(select_rows(paper, ppo, [], "pendulum")) == [*keys(paper), "sb3-ppo"]
    assert keys(select_rows(paper, [], ["gen"], "pendulum")) == ["gen"]
    with pytest.raises(ConfigError, match="unknown or unavailable rows \\['sb3-sac'\\]"):
        select_rows(paper, ppo, ["sb3-sac"], "pendulum")


def test_an_interval_end_near_zero_keeps_its_sign() -> None:
    iv = stats.Interval(-0.0057, -0.0112, -0.00024, 4)
    assert stats.format_interval(iv, signed=True) == "-0.006 [-0.011, -0.0002]"


def test_rows_on_other_seeds_are_not_paired() -> None:
    table = _table([0.1, 0.1, 0.1])
    table[2].record.seeds = [2000, 2001, 2002]
    line = rp.table_rows(table)[2]
    assert line["Δf_gen vs SAC (paired)"] == "—" and line["verdict"] == "—"


def test_table_from_cells_file_trains_nothing(tmp_path: Path) -> None:
    table = _table([0.05, -0.04, 0.01])
    path = tmp_path / "pendulum-cells.json"
    path.write_text(rp.summary_json(table) + "\n")
    env, rows, records = rp.load_cells(path)
    assert env == "pendulum" and [r.key for r in rows] == ["sac", "perf", "gen"]
    again = rp.cells(rows, records, env, 1.0)
    assert rp.summary_json(again) == rp.summary_json(table)
    assert rp.table_rows(again) == rp.table_rows(table)
    out = tmp_path / "out"
    r = runner.invoke(app, ["reproduce", "scores", "--from-cells", str(path), "--out", str(out)])
    assert r.exit_code == 0, r.output
    md = (out / "pendulum-scores.md").read_text()
    assert "| verdict |" in md and "unresolved at n = 3 |" in md and "| holds |" in md
    assert "ddof = 0" in md and "t_2 = 4.30" in md and "same env seeds" in md
    with open(out / "pendulum-scores.csv", newline="") as f:
        assert [ln["verdict"] for ln in csv.DictReader(f)] == ["", "holds",
                                                               "unresolved at n = 3"]
    bad = runner.invoke(app, ["reproduce", "scores", "--from-cells", str(path), "--env",
                              "cartpole"])
    assert bad.exit_code == 2 and "holds cells of pendulum" in bad.output
    ignored = runner.invoke(app, ["reproduce", "scores", "--from-cells", str(path), "--rows",
                                  "sac", "--workers", "2"])  # would be silently ignored
    assert ignored.exit_code == 2 and "--rows, --workers choose what to train" in ignored.output


RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


@pytest.mark.parametrize("cells", sorted(RESULTS.rglob("*-cells.json")),
                         ids=lambda p: str(p.relative_to(RESULTS)))
def test_committed_tables_are_their_cells_and_verdicts_follow_the_paired_interval(
        cells: Path) -> None:
    table = cells.with_name(cells.name.replace("-cells.json", "-scores.csv"))
    if not table.exists():
        pytest.skip("a protocol study or transfer table")
    env, rows, records = rp.load_cells(cells)
    rebuilt = rp.table_rows(rp.cells(rows, records, env, records[0].kappa))
    with open(table, newline="") as f:
        committed = list(csv.DictReader(f))
    assert committed == rebuilt, "re-issue it: metapg reproduce scores --from-cells ..."
    assert "| verdict |" in table.with_suffix(".md").read_text()
    for line in committed:
        if line["verdict"] in ("holds", "reversed"):
            metric = "f_perf" if "Δf_perf" in line["paper's direction"] else "f_gen"
            low, high = line[f"Δ{metric} vs SAC (paired)"].split("[")[1].rstrip("]").split(",")
            assert float(low) > 0 or float(high) < 0, line["row"]


def test_tuned_rows_come_back_from_their_cells(tmp_path: Path) -> None:
    hp = {"learning_rate": 0.001}
    rows = [r for r in default_rows("pendulum", {"sac": {"hpt-gen": hp},
                                                 "sb3-sac": {"hpt-perf": hp}})
            if "hpt" in r.key]
    table = rp.cells(rows, [_record("pendulum", SAC_PERF, SAC_GEN)] * 2, "pendulum", 1.0)
    path = tmp_path / "cells.json"
    path.write_text(rp.summary_json(table))
    assert rp.load_cells(path)[1] == rows


PLUGIN = """
from metapg_gp.scoring.budgets import Budget, register_budget
register_budget(Budget(name="tiny-repro", train_episodes={"pendulum": 3}, eval_episodes=1,
                       hyperparams={"hidden": (16, 16), "learning_starts": 200},
                       protocols={"pendulum": "train200-eval200"}))
"""


@pytest.fixture()
def plugin_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    (tmp_path / "repro_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("METAPG_PLUGINS", "repro_plugin")
    return {**os.environ, "METAPG_PLUGINS": "repro_plugin",
            "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


@pytest.mark.slow
def test_reproduce_scores_end_to_end(tmp_path: Path, plugin_env: dict[str, str],
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "out"
    argv = ["reproduce", "scores", "--env", "pendulum", "--seeds", "2", "--budget", "tiny-repro",
            "--backend", "serial", "--rows", "sac,gen", "--run-dir", str(tmp_path / "run"),
            "--out", str(out)]
    monkeypatch.setattr(sys, "argv", ["metapg", *argv])  # as the console script sees it
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.output
    md = (out / "pendulum-scores.md").read_text()
    assert f"- command: metapg {' '.join(argv)}" in md  # the table names its command
    assert "f_perf paper" in md and "f_perf ours" in md and "paper's direction" in md
    assert "| sac | Warm-start SAC | ok | 2 | 0.879 |" in md and "| verdict |" in md
    assert "| gen | Pareto 8: Best generalizer |" in md
    cells = json.loads((out / "pendulum-cells.json").read_text())
    assert [c["row"] for c in cells] == ["sac", "gen"] and cells[0]["seeds"] == [1000, 1001]
    assert {p.name for p in out.glob("*.png")} >= {"pendulum-perturbation.png",
                                                   "pendulum-training.png"}
    bad = runner.invoke(app, ["reproduce", "scores", "--env", "pendulum", "--rows", "hpt-perf",
                              "--run-dir", str(tmp_path / "run")])
    assert bad.exit_code == 2 and "need --tuning" in bad.stderr


@pytest.mark.slow
def test_killed_reproduction_resumes_without_rerunning_cells(
        tmp_path: Path, plugin_env: dict[str, str]) -> None:
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "metapg_gp.cli", "reproduce", "scores", "--env", "pendulum",
           "--seeds", "2", "--budget", "tiny-repro", "--backend", "serial", "--run-dir",
           str(run), "--out", str(tmp_path / "out")]
    db = run / "run.sqlite"
    kill_when(cmd, lambda: len(finished(db)) >= 1, "a finished cell", env=plugin_env)
    before = finished(db)
    assert 1 <= len(before) < 3, "killed before the last cell"
    res = subprocess.run(cmd, capture_output=True, text=True, env=plugin_env, timeout=300)
    assert res.returncode == 0, res.stderr
    after = finished(db)
    assert len(after) == 3 and all(after[k] == t for k, t in before.items())
    assert "| perf | Pareto 1: Best performer | ok |" in res.stdout


def test_entropy_and_grad_norm_logs_equal_across_engines() -> None:
    """On the same weights, batches and noise, the lockstep trainer's per-seed entropy and
    actor gradient norm are EvolvedSAC's (the paper's analysis figure, Sec. 4.3)."""
    from sb3_weights import sb3_to_mlp

    from metapg_gp.genome.compile import compile_graph
    from metapg_gp.language.nets import LossInputs
    from metapg_gp.train.hyperparams import SACHyperparams
    from metapg_gp.train.learner import LockstepLearner
    from metapg_gp.train.sb3 import EvolvedSAC
    from metapg_gp.train.stacked import StackedParams
    from metapg_gp.zoo import get_loss

    S, A, B, n = 3, 1, 64, 2
    loss = compile_graph(get_loss("cartpole_gen"))
    models = []
    for i in range(n):
        models.append(EvolvedSAC("MlpPolicy", "Pendulum-v1", loss="cartpole_gen",
                                 reward_scale=5.0, batch_size=B, learning_starts=0, seed=i,
                                 log_every=1))
    params = StackedParams.init([torch.Generator().manual_seed(0)] * n, S, A)
    for i, m in enumerate(models):
        params.load_seed(i, sb3_to_mlp(m, S, A))
    learner = LockstepLearner(loss, params, SACHyperparams(batch_size=B))
    entropy_gens = [torch.Generator().manual_seed(i) for i in range(n)]  # EvolvedSAC's
    gen = torch.Generator().manual_seed(1)
    ours: dict[str, list[list[float]]] = {"entropy": [[] for _ in range(n)],
                                         "actor_grad_norm": [[] for _ in range(n)]}
    for _ in range(3):
        done = (torch.rand(n, B, 1, generator=gen) < 0.1).float()
        batch = LossInputs(torch.randn(n, B, S, generator=gen),
                           torch.tanh(torch.randn(n, B, A, generator=gen)),
                           5 * torch.randn(n, B, 1, generator=gen),
                           torch.randn(n, B, S, generator=gen), 0.99 * (1 - done))
        noise = loss.noise((n,), B, A, generator=gen)
        eps = torch.stack([torch.randn(B, A, generator=g) for g in entropy_gens])
        learner.update(batch, noise, eps)
        for i in range(n):
            ours["entropy"][i].append(float(learner.last_entropy[i]))
            ours["actor_grad_norm"][i].append(float(learner.last_grad_norm[i]))
        for i, m in enumerate(models):
            sample = ReplayBufferSamples(observations=batch.s[i], actions=batch.a[i],
                                         next_observations=batch.s_next[i], dones=done[i],
                                         rewards=batch.r[i] / 5.0)
            m.replay_buffer.sample = lambda *a, _s=sample, **k: _s  # type: ignore[method-assign]
            m.compiled_loss.noise = lambda *a, _z=noise[i], **k: _z  # type: ignore[method-assign]
            m.train(gradient_steps=1, batch_size=B)
    for i, m in enumerate(models):
        assert m.diagnostics["updates"] == [1, 2, 3]
        for key in ("entropy", "actor_grad_norm"):
            assert ours[key][i] == pytest.approx(m.diagnostics[key], rel=1e-4, abs=1e-5), key


def test_transfer_lines_compare_each_line_with_acme_sac_of_the_same_choice(
        tmp_path: Path) -> None:
    """No warm-start SAC row in a transfer table: HPT Perf lines pair with ACME SAC's HPT
    Perf line, HPT Gen with HPT Gen, and the verdict is on the paper's side of ACME SAC."""
    import dataclasses

    from metapg_gp.reports import transfer as tr

    planned = [dataclasses.replace(p, missing=None) for p in tr.plan("pendulum", tmp_path)
               if p.candidate.loss in ("walker_perf", "sb3-sac")]
    assert [p.row.key for p in planned] == ["walker_perf hpt-perf", "walker_perf hpt-gen",
                                            "sb3-sac hpt-perf", "sb3-sac hpt-gen"]
    acme_gen = [0.50, 0.55, 0.60]
    per_seed = {"walker_perf hpt-perf": ([x + d for x, d in zip(SAC_PERF, (0.04, 0.06, 0.08))],
                                         SAC_GEN),
                "walker_perf hpt-gen": (SAC_PERF, [x - d for x, d in
                                                   zip(acme_gen, (0.03, 0.04, 0.05))]),
                "sb3-sac hpt-perf": (SAC_PERF, SAC_GEN), "sb3-sac hpt-gen": (SAC_PERF, acme_gen)}
    table = [rp.score_cell(p.row, _record("pendulum", *per_seed[p.row.key]), p.paper, 1.0)
             for p in planned]
    lines = {ln["row"]: ln for ln in tr.transfer_lines(planned, table)}
    perf, gen = lines["walker_perf hpt-perf"], lines["walker_perf hpt-gen"]
    assert "Δf_perf vs SAC (paired)" not in perf
    assert perf["Δf_perf vs ACME SAC (paired)"] == "+0.060 [+0.010, +0.110]"
    # the paper: Walker Perf. below ACME SAC under HPT Perf (0.860 vs 0.865); ours above
    assert perf["paper's direction"].startswith("below ACME SAC on f_perf_adj (0.860 vs 0.865)")
    assert perf["verdict"] == "reversed"
    # HPT Gen pairs with ACME SAC's HPT Gen line (f_gen 0.50-0.60), not its HPT Perf line
    assert gen["Δf_gen vs ACME SAC (paired)"] == "-0.040 [-0.065, -0.015]"
    assert gen["paper's direction"].startswith("below ACME SAC on f_gen_adj (0.375 vs 0.391)")
    assert gen["verdict"] == "holds"
    acme = lines["sb3-sac hpt-perf"]
    assert acme["Δf_perf vs ACME SAC (paired)"] == "—" and acme["verdict"] == ""
