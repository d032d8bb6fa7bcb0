"""The evolution commands end to end: evolve, show, plot, validate, test, merge, resume,
upgrade.

Evaluator: the surrogate fitness (``metapg_gp.scoring.surrogate``), passed by ``EVALUATOR`` below;
drop that flag to run the same checks with the real ``metapg_gp.scoring.evaluate:evaluate``.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
from cli_helpers import (
    METAPG,
    finished,
    kill_when,
    last_generation,
    nothing_redone,
    read_store,
    resume,
)
from typer.testing import CliRunner

from metapg_gp.cli import app

EVALUATOR = ["--evaluator", "metapg_gp.scoring.surrogate:evaluate"]
SLOW = ["--evaluator", "metapg_gp.scoring.surrogate:slow_evaluate"]
runner = CliRunner()


def metapg(*args: str | Path) -> object:
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def log_rows(run_dir: Path) -> list[dict]:
    lines = (run_dir / "logbook.csv").read_text().splitlines()
    head = lines[0].split(",")
    timing = {"cpu_s", "wall_s", "utilization"}  # measured, not determined by the seed
    return [{k: v for k, v in zip(head, line.split(",")) if k not in timing}
            for line in lines[1:]]


def front(run_dir: Path) -> list[tuple]:
    data = json.loads((run_dir / "pareto.json").read_text())
    return [(m["fingerprint"], json.dumps(m["meta_train"]["scores"], sort_keys=True))
            for m in data["members"]]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("quick") / "run"
    r = metapg("evolve", "--preset", "pendulum-quick", "--generations", "1", "--population", "4",
               "--run-dir", d, "--backend", "serial", *EVALUATOR)
    assert r.exit_code == 0, r.output
    assert "best-performer" in r.stdout
    return d


def test_pendulum_quick_then_show_plot_validate_test(quick_run: Path) -> None:
    d = quick_run
    assert {"run.sqlite", "pareto.json", "logbook.csv"} <= {p.name for p in d.iterdir()}
    assert len(log_rows(d)) == 2
    r = metapg("show", d)
    assert r.exit_code == 0 and "fingerprint" in r.stdout and "SAC" in r.stdout
    r = metapg("plot", d)
    assert r.exit_code == 0 and (d / "population.png").exists()
    r = metapg("validate", d, "--seeds", "2", "--backend", "serial")
    assert r.exit_code == 0 and "seeds [1000, 1001]" in r.stdout and "valid " in r.stdout
    r = metapg("test", d, "--env", "pendulum", "--member", "best-generalizer",
               "--backend", "serial")
    assert r.exit_code == 0 and "seeds [2000, 2001]" in r.stdout
    r = metapg("test", d, "--env", "pendulum", "--member", "0", "--backend", "serial")
    assert r.exit_code == 0, r.output
    data = json.loads((d / "pareto.json").read_text())
    assert data["run"]["seeds"]["validation"] == [1000, 1001]
    assert all(m["meta_validation"] for m in data["members"])


def test_presets_and_merge(quick_run: Path, tmp_path: Path) -> None:
    r = metapg("presets")
    assert r.exit_code == 0
    for name in ("pendulum-quick", "pendulum-paper", "cartpole-paper", "walker-paper"):
        assert name in r.stdout
    other = tmp_path / "other"
    assert metapg("evolve", "--generations", "1", "--population", "4", "--seed", "2",
                  "--run-dir", other, "--backend", "serial", "--quiet",
                  *EVALUATOR).exit_code == 0
    r = metapg("merge", quick_run, other, "--out", tmp_path / "merged")
    assert r.exit_code == 0 and (tmp_path / "merged" / "pareto.json").exists()
    assert metapg("show", tmp_path / "merged").exit_code == 0


def test_upgrade_a_store_of_format_1_and_resume_it(tmp_path: Path) -> None:
    """A store written by the code before metapg-run/2 (``tests/data``: a 1-generation
    surrogate run, written at commit 57a9271) shows and resumes as it is, stays format /1
    when resumed, and `upgrade` packs it: it shows the same run and resumes on."""
    d = tmp_path / "run"
    d.mkdir()
    packed = Path(__file__).parent / "data" / "store-metapg-run-1.sqlite.gz"
    (d / "run.sqlite").write_bytes(gzip.decompress(packed.read_bytes()))
    assert metapg("show", d).exit_code == 0
    assert metapg("resume", d, "--generations", "2", "--backend", "serial",
                  "--quiet").exit_code == 0
    assert read_store(d / "run.sqlite", "SELECT value FROM meta WHERE key='format'") == [
        ('"metapg-run/1"',)]
    shown = metapg("show", d).stdout
    r = metapg("upgrade", d)
    assert r.exit_code == 0 and r.stdout.startswith(f"upgraded {d}: run.sqlite")
    assert metapg("show", d).stdout == shown
    assert "already in the current store format" in metapg("upgrade", d).stdout
    assert metapg("resume", d, "--generations", "3", "--backend", "serial",
                  "--quiet").exit_code == 0
    assert len(log_rows(d)) == 4


@pytest.mark.parametrize("args, expected", [
    (["evolve", "--preset", "nope"], "unknown preset 'nope'"),
    (["evolve", "--backend", "gpu-farm"], "unknown backend 'gpu-farm'"),
    (["evolve", "--backend", "process", "--address", "auto"], "needs --backend ray"),
    (["evolve", "--evaluator", "nowhere:evaluate"], "cannot be loaded"),
    (["test", "{run}", "--env", "moon-lander", "--backend", "serial"], "unknown env 'moon-lander'"),
    (["test", "{run}", "--env", "pendulum", "--member", "nobody"], "unknown member 'nobody'"),
    (["evolve", "--run-dir", "{run}"], "already holds a run"),
    (["show", "{bad}"], "not a MetaPG run store"),
    (["resume", "{bad}"], "not a MetaPG run store"),
    (["validate", "{bad}"], "not a MetaPG run store"),
    (["validate", "{run}", "--at", "0"], "--at must be at least 1"),
    (["validate", "{run}", "--at", "3", "--top", "2", "--backend", "serial"],
     "choose one of --all, --top and --at"),
    (["evolve", "--schedule", "hillclimb"], "unknown schedule 'hillclimb'"),
    (["plot", "{bad}"], "not a MetaPG run store"),
    (["resume", "{missing}"], "does not exist"),
])
def test_bad_input_is_one_line(args: list[str], expected: str, quick_run: Path,
                               tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "run.sqlite").write_bytes(b"\x00garbage, not a database\x00" * 64)
    fill = {"{run}": str(quick_run), "{bad}": str(bad), "{missing}": str(tmp_path / "missing")}
    args = [fill.get(a, a) for a in args]
    if args[0] == "evolve" and "--evaluator" not in args:
        args += EVALUATOR
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], r.stderr


@pytest.mark.slow
def test_process_backend_matches_serial(tmp_path: Path) -> None:
    common = ["--generations", "2", "--population", "6", "--seed", "5", "--quiet", *EVALUATOR]
    assert metapg("evolve", "--run-dir", tmp_path / "s", "--backend", "serial",
                  *common).exit_code == 0
    r = metapg("evolve", "--run-dir", tmp_path / "p", "--backend", "process", "--workers", "2",
               *common)
    assert r.exit_code == 0, r.output
    assert log_rows(tmp_path / "p") == log_rows(tmp_path / "s")
    assert front(tmp_path / "p") == front(tmp_path / "s")


def _store_state(db: Path) -> tuple[int, dict[int, int]]:
    """Last finished generation and evaluations per generation (-1, {} while being created)."""
    counts = read_store(db, "SELECT generation, COUNT(*) FROM evaluations WHERE "
                            "source='evaluated' GROUP BY generation")
    return last_generation(db), dict(counts)


@pytest.mark.slow
def test_sigkill_mid_generation_then_resume(tmp_path: Path) -> None:
    """A real ``metapg evolve`` subprocess (serial backend, slowed surrogate evaluator) is
    killed with SIGKILL while a generation is half evaluated; ``metapg resume`` loses no
    finished evaluation and ends with the front and logbook of an uninterrupted run."""
    args = ["--generations", "5", "--population", "8", "--seed", "1", "--backend", "serial",
            "--quiet", *SLOW]
    ref = tmp_path / "ref"
    assert metapg("evolve", "--run-dir", ref, *args).exit_code == 0
    evals = [int(row["evals"]) for row in log_rows(ref)]
    target = next(g for g, n in enumerate(evals) if g >= 1 and n >= 3)  # room to land inside

    killed = tmp_path / "killed"
    db = killed / "run.sqlite"

    def started() -> bool:
        last, counts = _store_state(db)
        return last == target - 1 and counts.get(target, 0) >= 1

    kill_when([*METAPG, "evolve", "--run-dir", str(killed), *args], started,
              f"generation {target} start")
    last, counts = _store_state(db)
    assert last == target - 1 and 1 <= counts[target] < evals[target], "killed mid-generation"
    before = finished(db)
    resume(killed)
    after = finished(db)
    nothing_redone(before, after)
    assert log_rows(killed) == log_rows(ref)
    assert front(killed) == front(ref)
    assert len(after) == len(finished(ref / "run.sqlite"))
