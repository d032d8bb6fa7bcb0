"""The benchmark scripts run end to end through ``metapg bench`` (tiny settings: this checks
that they measure and print every figure, not how fast anything is)."""

from __future__ import annotations

import json
import re

import pytest
from cli_helpers import SURROGATE, finished, nothing_redone, read_store
from typer.testing import CliRunner

from metapg_gp.cli import app

runner = CliRunner()


def test_bench_trainer_prints_rates_breakdown_and_command() -> None:
    out = runner.invoke(app, ["bench", "trainer", "--seeds", "2", "--hidden", "32",
                              "--updates", "5", "--rounds", "1", "--warmup-updates", "2",
                              "--fill", "300", "--e2e-steps", "10", "--no-stock",
                              "--profile-updates", "3", "--threads", "1"])
    assert out.exit_code == 0, out.output
    text = out.output
    for label in ("SB3 SAC", "EvolvedSAC (sac graph)", "lockstep, 2 seeds"):
        assert re.search(rf"{re.escape(label)}\s+\d+\.\d+\s+\d+\.\d+", text), label
    shares = re.search(r"(\d+)% batched matmuls, (\d+)% Adam \+ Polyak, (-?\d+)% everything",
                       text)
    assert shares is not None and abs(sum(int(x) for x in shares.groups()) - 100) <= 2
    assert "ceiling if everything else were free" in text
    assert "end to end" in text and "re-run: python benchmarks/bench_trainer.py" in text


def test_bench_evaluate_prints_both_times_and_ratio() -> None:
    out = runner.invoke(app, ["bench", "evaluate", "--seeds", "2", "--episodes", "1",
                              "--train-episodes", "2", "--threads", "1"])
    assert out.exit_code == 0, out.output
    assert re.search(r"metapg evaluate \(lockstep\)\s+\d+\.\d", out.output)
    assert re.search(r"SB3 SAC, x2 seeds \(scaled\)\s+\d+\.\d", out.output)
    assert re.search(r"speed-up: \d+\.\dx", out.output)
    assert "command: python benchmarks/bench_evaluate.py" in out.output


def test_bench_nsga_prints_both_selections_and_the_ratio() -> None:
    out = runner.invoke(app, ["bench", "nsga", "--populations", "8", "30", "--repeats", "1"])
    assert out.exit_code == 0, out.output
    for mu in (8, 30):
        assert re.search(rf"^\s+{mu}\s+{2 * mu}\s+\d+\.\d+\s+\d+\.\d+\s+\d+\.\dx$",
                         out.output, re.M), mu
    assert "command: python benchmarks/bench_nsga.py --populations 8 30" in out.output


@pytest.mark.slow
def test_bench_alternatives_prints_each_comparison() -> None:
    # torch.compile's part is left out here: it compiles C++ for ~10 s and is not behaviour
    for part, pattern in (("squash", r"generic \d+\.\d us, fused \d+\.\d us"),
                          ("processes", r"two 1-thread processes of 1 seeds \d+"),
                          ("vector-env", r"one by one \d+\.\d us, VectorPendulum \d+\.\d us"),
                          ("adam", r"StackedAdam \d+ us/step, torch.optim.Adam\(fused=True\) "
                                   r"\d+ us, foreach \d+ us; whole update \d+ vs \d+")):
        out = runner.invoke(app, ["bench", "alternatives", "--only", part, "--seeds", "2",
                                  "--hidden", "32", "--updates", "5", "--rounds", "1",
                                  "--threads", "1"])
        assert out.exit_code == 0, out.output
        assert re.search(pattern, out.output), out.output
        assert "command: python benchmarks/bench_alternatives.py" in out.output


@pytest.mark.slow
def test_bench_search_prints_every_part(tmp_path) -> None:
    common = ["--population", "4", "--seed", "1", "--evaluator",
              "metapg_gp.scoring.surrogate:slow_evaluate", "--out", str(tmp_path)]
    for part, extra, pattern in (
            ("schedules", ["--minutes", "0.02", "--workers", "1"],
             r"async / generational: \d+\.\d+x"),
            ("ray", ["--ray-minutes", "0.02", "--ray-populations", "4", "--ray-workers", "2",
                     "--mix", "0.5,0.02,0.05"],
             r"async\s+\d+\s+\d+\s+\d+\s+\d+\s+\d+\.\d%\s+\d+\.\d"),
            ("methods", ["--repeats", "1", "--evaluations", "3", "--workers", "1"],
             r"regularized\s+\d\.\d{4} \[\d\.\d{4}, \d\.\d{4}\]\s+\d\.\d{4} \[")):
        out = runner.invoke(app, ["bench", "search", "--part", part, *common, *extra])
        assert out.exit_code == 0, out.output
        assert re.search(pattern, out.output), out.output
        assert (tmp_path / f"search-{part}.json").exists()
    assert (tmp_path / "search-methods.png").exists()
    assert (tmp_path / "search-schedules.png").exists()
    held = json.loads((tmp_path / "search-methods.json").read_text())
    for runs in held.values():  # every run's two fronts re-scored on S_valid, SAC beside it
        final, at = runs[0]["held_out"]["final"], runs[0]["held_out"]["at_budget"]
        assert final["evals"] >= at["evals"] == 3  # the last generation ends past the budget
        for out in (final, at):
            assert out["seeds"] == [1000, 1001] and out["front"] >= 1
            assert out["hypervolume"] >= 0 and out["train_hypervolume"] >= 0
            assert set(out["warm_start"]) == {"f_perf_adj", "f_gen_adj"}


def test_bench_proxy_prints_the_rank_correlations(tmp_path) -> None:
    out = runner.invoke(app, ["bench", "proxy", "--mutants", "3", "--seeds", "2",
                              "--backend", "serial", "--run-dir", str(tmp_path / "run"),
                              "--evaluator", "metapg_gp.scoring.surrogate:evaluate",
                              "--out", str(tmp_path)])
    assert out.exit_code == 0, out.output
    assert re.search(r"Spearman rho of f_perf_adj: -?\d\.\d{3}", out.output)
    assert re.search(r"Spearman rho of f_gen_adj: -?\d\.\d{3}", out.output)
    assert re.search(r"f_perf_adj: rho 95% bootstrap interval \[(-?\d\.\d\d|n/a), ", out.output)
    assert "separation AUC" in out.output and "retest rho" in out.output
    assert "mutant02" in out.output and (tmp_path / "proxy.png").exists()
    res = json.loads((tmp_path / "proxy.json").read_text())
    assert set(res["formulas"]) == {r["loss"] for r in res["table"]}
    assert all(len(r["paper_per_seed"]["f_perf"]) == 2 for r in res["table"])


def test_proxy_agreement_tells_separation_from_order() -> None:
    from benchmarks.bench_proxy import agreement

    def row(q: float, p: float, seeds: list[float]) -> dict:
        return {"quick_f_perf_adj": q, "paper_f_perf_adj": p, "quick_f_gen_adj": q,
                "paper_f_gen_adj": p, "paper_per_seed": {"f_perf": seeds, "f_gen": seeds}}

    # three that fail, four that learn; the cheap budget separates them but orders the
    # learners backwards; the paper seeds agree on the learners' order
    table = [row(0.1, 0.0, [0.0, 0.0]), row(0.2, 0.0, [0.0, 0.0]), row(0.15, 0.0, [0.0, 0.0]),
             *[row(0.9 - 0.1 * k, 0.6 + 0.1 * k, [0.6 + 0.1 * k, 0.61 + 0.1 * k])
               for k in range(4)]]
    a = agreement(table, resamples=200)["f_perf_adj"]
    assert a["learned"] == 4 and a["auc"] == 1.0
    assert a["rho_learned"] == pytest.approx(-1.0)
    assert a["retest_rho_learned"] == pytest.approx(1.0)
    lo, hi = a["rho_interval"]
    assert -1.0 <= lo <= hi <= 1.0


def test_bench_fidelity_runs_its_stages_in_order_and_resumes(tmp_path) -> None:
    from benchmarks.bench_fidelity import FIDELITY_LOSSES

    base = ["bench", "fidelity", "--mutants", "3", "--non-learners", "1", "--resamples", "50",
            "--run-dir", str(tmp_path / "run"), *SURROGATE]
    db = tmp_path / "run" / "run.sqlite"
    out = runner.invoke(app, [*base, "--stage", "zoo-reference"])
    assert out.exit_code == 0, out.output
    budgets = [b for (b,) in read_store(db, "SELECT budget FROM evaluations")]
    assert budgets == ["paper"] * len(FIDELITY_LOSSES)  # only the zoo's reference cells
    assert "pending" in out.output
    out = runner.invoke(app, [*base, "--stage", "reference"])
    assert out.exit_code == 2 and "run --stage rungs first" in out.output
    out = runner.invoke(app, [*base, "--out", str(tmp_path)])
    assert out.exit_code == 0, out.output
    assert "pending" not in out.output
    assert re.search(r"^medium\s+11\s+\d+\s+\S+\s+\d+\s+(\d\.\d\d|n/a)", out.output, re.M)
    res = json.loads((tmp_path / "fidelity.json").read_text())
    assert [r["budget"] for r in res["rungs"]] == ["medium", "walker-small-60",
                                                   "walker-paper-50"]
    assert set(FIDELITY_LOSSES) <= set(res["chosen"])
    before = finished(db)
    again = runner.invoke(app, [*base, "--stage", "table"])
    assert again.exit_code == 0, again.output
    nothing_redone(before, finished(db))


def test_fidelity_reference_set_and_separation() -> None:
    from benchmarks.bench_fidelity import Args, Study, summarize
    from metapg_gp.scoring.records import EvalResult, Status

    def rec(perf: float, seeds: tuple[float, float] = (0.0, 0.0)) -> EvalResult:
        return EvalResult(fingerprint=None, status=Status.OK,
                          scores={"f_perf_adj": perf, "f_gen_adj": perf},
                          per_seed={"f_perf": list(seeds), "f_gen": list(seeds)},
                          extra={"cpu_s": 10.0})

    args = Args(mutants=4, rungs=("medium",), non_learners=2)
    study = Study(args)
    names = [n for n, _ in study.graphs]
    rung = {(n, "medium"): rec(0.0) for n in names}
    rung[("mutant02", "medium")] = rec(0.5)  # the one mutant that learns at the rung
    rung[("mutant01", "medium")] = rec(0.05)  # the likeliest false negative
    assert study.reference_set({k: v for k, v in rung.items() if k[0] != "mutant03"}) is None
    chosen = study.reference_set(rung)
    # the zoo (8 of which count as non-learners here) and the learner; no further mutant
    assert chosen is not None and "mutant02" in chosen and "mutant01" not in chosen
    study.args = args = Args(mutants=4, rungs=("medium",), non_learners=10)
    chosen = study.reference_set(rung)
    assert chosen is not None and {"mutant01", "mutant00"} <= set(chosen)
    assert "mutant03" not in chosen  # 8 zoo + the 2 likeliest: mutant01, then mutant00
    ref = {(n, "paper"): rec(0.8 if n in ("mutant02", "walker_perf") else 0.0) for n in names}
    res = summarize(args, names, rung, ref, chosen)
    r = res["rungs"][0]
    # walker_perf learns at the reference but scores 0 at the rung: one false negative; it
    # ties with nine non-learners and loses to mutant01 (0.05), so the AUC of the two
    # positives is (10 + 4.5) / 20
    assert (r["positives"], r["negatives"], r["false_negatives"]) == (2, 10, 1)
    assert r["auc"] == pytest.approx(0.725)
    assert r["cheaper"] == pytest.approx(1.0)


def test_bench_spread_prints_every_context_and_a_seed_is_the_same_in_every_seed_set(
        tmp_path) -> None:
    """Real training on a tiny budget: seed 0 alone, in 0,1 and in 1,0 scores bitwise the same
    at one thread (the independence of batch-mates), which a nondeterministic or
    batch-dependent trainer would break."""
    from tiny import tiny_budget

    from metapg_gp.scoring.budgets import register_budget

    register_budget(tiny_budget("tiny-spread", episodes=2), overwrite=True)
    out = runner.invoke(app, ["bench", "spread", "--budget", "tiny-spread",
                              "--seed-sets", "0", "0,1", "1,0", "--threads", "1", "2",
                              "--full-threads-for", "0,1", "--out", str(tmp_path)])
    assert out.exit_code == 0, out.output
    assert re.search(r"^0,1\s+2\s+-?\d\.\d{4}\s+-?\d\.\d{4}\s+\d\.\d{4} \d\.\d{4}$",
                     out.output, re.M), out.output
    res = json.loads((tmp_path / "spread.json").read_text())
    one = [c for c in res["contexts"] if c["threads"] == 1]
    seed0 = {c["f_perf"][c["seeds"].index(0)] for c in one}
    assert len(seed0) == 1, one  # bitwise one value over the three seed sets
    assert "seed set 0,1 over threads 1, 2" in out.output
    assert "bitwise the same record" in out.output
    assert "command: python benchmarks/bench_spread.py" in (tmp_path / "spread.txt").read_text()


def test_learning_margin_prints_each_trainers_returns_and_command(capsys) -> None:
    from benchmarks.learning_margin import main

    assert main(["--steps", "1020", "--seeds", "0", "1", "--hidden", "8"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"sb3 seed 1: mean return -\d+\.\d, \d+ CPU s", out)
    assert re.search(r"lockstep seeds \[0, 1\]: mean returns -\d+\.\d, -\d+\.\d, \d+ CPU s", out)
    assert "re-run: python benchmarks/learning_margin.py --steps 1020" in out


@pytest.mark.parametrize("method", ["nsga2-cx", "regularized"])
def test_bench_search_methods_resume_a_killed_run(tmp_path, method: str) -> None:
    """With --run-dir a method's run killed after a checkpoint continues from it and ends
    with the logbook of an uninterrupted run; a finished run is read back, not run again."""
    from benchmarks.bench_search import METHODS, method_run
    from metapg_gp.search.backends import SerialBackend
    from metapg_gp.search.config import SURROGATE_EVALUATOR, EvolutionConfig
    from metapg_gp.search.evolve import Callback

    class Kill(Callback):
        def on_generation(self, evo, record) -> None:  # after the generation's checkpoint
            if evo.generation == 2:
                raise KeyboardInterrupt

    cfg = EvolutionConfig(population=4, generations=None, max_evaluations=14, seed=1,
                          evaluator=SURROGATE_EVALUATOR, **METHODS[method])
    timing = {"cpu_s", "wall_s", "utilization"}

    def rows(res: dict) -> list[dict]:
        return [{k: v for k, v in r.items() if k not in timing} for r in res["log"]]

    ref = method_run(cfg, SerialBackend(), tmp_path / "ref")
    with pytest.raises(KeyboardInterrupt):
        method_run(cfg, SerialBackend(), tmp_path / "killed", callbacks=[Kill()])
    assert not (tmp_path / "killed" / "result.json").exists()
    before = finished(tmp_path / "killed" / "run.sqlite")
    resumed = method_run(cfg, SerialBackend(), tmp_path / "killed")
    assert rows(resumed) == rows(ref) and len(ref["log"]) > 3
    nothing_redone(before, finished(tmp_path / "killed" / "run.sqlite"))
    stamp = (tmp_path / "killed" / "result.json").stat().st_mtime_ns
    assert rows(method_run(cfg, SerialBackend(), tmp_path / "killed")) == rows(ref)
    assert (tmp_path / "killed" / "result.json").stat().st_mtime_ns == stamp
