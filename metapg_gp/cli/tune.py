"""``metapg tune``: hyperparameter tuning of a loss or a baseline on one env (paper Sec. 4,
App. E.3), an Optuna study in a run directory that resumes where it stopped."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import typer

from metapg_gp.cli.argv import command_line
from metapg_gp.cli.base import app, at_least, fail, user_errors

_FMT_PARAMS = {"learning_rate": "{:.0e}", "gamma": "{:g}", "tau": "{:g}", "reward_scale": "{:g}"}


def _param(name: str, value: Any) -> str:
    return _FMT_PARAMS.get(name, "{}").format(value)


def _score(row: Any, name: str) -> str:
    v = row.scores.get(name)
    return "—" if v is None or not math.isfinite(v) else f"{v:.3f}"


def trial_lines(result: Any) -> list[dict[str, str]]:
    """One line per trial: parameters, scores, status, wall time, and which configuration
    the trial was chosen as.

    Args:
        result: A :class:`~metapg_gp.search.tuning.results.TuningResult`.
    """
    from metapg_gp.search.tuning.results import CHOICES

    labels: dict[int, list[str]] = {}
    for key, label, _, _ in CHOICES:
        if key in result.chosen:
            labels.setdefault(result.chosen[key].number, []).append(label)
    out = []
    for row in result.rows:
        line = {"trial": str(row.number)}
        line.update({k: _param(k, v) for k, v in row.params.items()})
        for m in ("f_perf", "f_perf_adj", "f_gen", "f_gen_adj"):
            line[m] = _score(row, m)
        line["status"] = row.status if row.status in ("ok", "running") else \
            f"failed ({row.status})"
        line["wall s"] = "—" if row.wall_time is None else f"{row.wall_time:.0f}"
        line["chosen"] = ", ".join(labels.get(row.number, []))
        out.append(line)
    return out


def chosen_json(result: Any) -> dict[str, Any]:
    """The chosen configurations with their trial and tuning-seed scores, and the settings."""
    from metapg_gp.search.tuning.results import CHOICES

    out: dict[str, Any] = {"config": result.config.to_dict(), "trials": len(result.rows),
                           "finished": result.finished}
    for key, label, first, _ in CHOICES:
        row = result.chosen.get(key)
        out[key] = None if row is None else {
            "label": label, "selected_for": first, "trial": row.number,
            "params": row.params, "scores": row.scores}
    return out


def write_outputs(result: Any) -> list[Path]:
    """``trials.csv``, ``trials.md`` and ``chosen.json`` in the run directory."""
    from metapg_gp.reports.tables import write_table

    cfg = result.config
    title = f"{cfg.loss} tuned on {cfg.env}: {len(result.rows)} trials ({cfg.sampler})"
    paths = write_table(trial_lines(result), result.run_dir, "trials", title,
                        [*notes(result), f"command: {command_line()}"])
    (result.run_dir / "chosen.json").write_text(json.dumps(chosen_json(result), indent=1) + "\n")
    return [*paths, result.run_dir / "chosen.json"]


def notes(result: Any) -> list[str]:
    from metapg_gp.search.tuning.spaces import tuning_seeds

    cfg = result.config
    return [f"tuning seeds {list(tuning_seeds(cfg.seeds))}, budget {cfg.budget}, protocol "
            f"{cfg.protocol}, kappa {cfg.kappa:g}, sampler {cfg.sampler} (seed {cfg.seed}), "
            f"{cfg.batch} trials per batch",
            "HPT Perf / HPT Gen: the trials with the best f_perf_adj / f_gen_adj (App. E.3); "
            "'metapg reproduce' re-scores them on the meta-validation seeds",
            "failed trials are told Optuna the failure score -1 - kappa"]


def _describe(row: Any) -> str:
    params = " ".join(f"{k}={_param(k, v)}" for k, v in row.params.items())
    return (f"f_perf_adj {_score(row, 'f_perf_adj')}, f_gen_adj {_score(row, 'f_gen_adj')} "
            f"(trial {row.number}: {params})")


@app.command("tune")
@user_errors
def tune_cmd(
    loss: str = typer.Argument(..., help="A zoo name, a graph .json file, or a baseline: "
                                         "sb3-sac (SB3's SAC, learned alpha), sb3-ppo."),
    env: str = typer.Option(..., "--env", help="The env to tune on."),
    sampler: str = typer.Option("tpe", "--sampler", help="grid (the paper's full grid), tpe "
                                                         "or random."),
    trials: int = typer.Option(None, "--trials", help="Distinct configurations to evaluate "
                                                      "(default: the whole grid for grid, 24 "
                                                      "for tpe and random)."),
    seeds: int = typer.Option(3, "--seeds", help="Tuning seeds 3000, 3001, ..."),
    budget: str = typer.Option("paper", "--budget", help="Training budget of every trial."),
    protocol: str = typer.Option(None, "--protocol", help="Episode-length protocol of the env."),
    backend: str = typer.Option("process", "--backend", help="Where trials run: serial, "
                                                             "process (local pool) or ray."),
    workers: int = typer.Option(None, "--workers", help="Trials evaluated together (worker "
                                                        "processes or Ray CPUs; default: all "
                                                        "CPUs, 1 on serial)."),
    address: str = typer.Option(None, "--address", help="Ray cluster to join (--backend ray)."),
    run_dir: str = typer.Option(None, "--run-dir", help="Default runs/tune/LOSS-ENV; an "
                                                        "existing one resumes."),
    seed: int = typer.Option(0, "--seed", help="Seed of the sampler (same seed, same trials)."),
    quiet: bool = typer.Option(False, "--quiet", help="No per-trial progress."),
    evaluator: str = typer.Option(None, "--evaluator", hidden=True),
) -> None:
    """Tune LOSS's hyperparameters on ENV over the paper's grid (App. E.3) and name the HPT Perf
    and HPT Gen configurations; a killed tuning resumes when the command is repeated."""
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.tasks import DEFAULT_EVALUATOR, load_evaluator
    from metapg_gp.search.tuning import config as tc
    from metapg_gp.search.tuning.results import CHOICES, TrialRow
    from metapg_gp.search.tuning.study import Tuning
    from metapg_gp.zoo import ZOO

    at_least(trials, 1, "--trials")
    at_least(seeds, 1, "--seeds")
    at_least(workers, 1, "--workers")
    if loss not in ZOO and loss not in tc.BASELINE_LOSSES and not loss.endswith(".json"):
        raise fail(f"{loss!r} is not a zoo name ({', '.join(ZOO)}), a baseline "
                   f"({', '.join(tc.BASELINE_LOSSES)}) or a .json graph file")
    if loss.endswith(".json") and not Path(loss).is_file():
        raise fail(f"graph file {loss} does not exist")
    load_evaluator(evaluator or DEFAULT_EVALUATOR)
    config = tc.TuneConfig(loss=loss, env=env, sampler=sampler, trials=trials, seeds=seeds,
                           budget=budget, protocol=protocol, seed=seed,
                           batch=tc.default_batch(backend, workers),
                           evaluator=evaluator or DEFAULT_EVALUATOR)
    where = Path(run_dir or f"runs/tune/{tc.run_dir_name(loss, env)}")
    resuming = (where / "run.sqlite").exists()
    start = time.monotonic()

    def on_trial(row: TrialRow) -> None:
        if not quiet:
            state = row.status if row.status == "ok" else f"failed ({row.status}: {row.error})"
            typer.echo(f"  [{time.monotonic() - start:7.0f} s] trial {row.number}: {state}  "
                       f"{_describe(row)}", err=True)

    with make_backend(backend, workers=workers, address=address) as be, \
            Tuning(where, config, backend=be) as tuning:
        told = tuning.result().finished if resuming else 0
        cfg = tuning.config
        typer.echo(f"{'resuming' if resuming else 'tuning'} {cfg.loss} on {cfg.env} in {where}: "
                   f"{told} of {tuning.n_trials} trials done; sampler {cfg.sampler}, seeds "
                   f"{list(tuning.seeds)}, budget {cfg.budget}, protocol {cfg.protocol}, "
                   f"{cfg.batch} trials per batch, space "
                   f"{ {k: list(v) for k, v in tuning.space.items()} }", err=True)
        if resuming and workers is not None and workers != cfg.batch:
            typer.echo(f"  note: the run keeps its {cfg.batch} trials per batch (so its trials "
                       f"are those of an uninterrupted run); --workers {workers} sets the "
                       "backend's processes only", err=True)
        result = tuning.run(on_trial=on_trial, on_batch=write_outputs)
    paths = write_outputs(result)
    title = f"{result.config.loss} tuned on {result.config.env}"
    from metapg_gp.reports.tables import markdown

    typer.echo(markdown(trial_lines(result), title, notes(result)))
    typer.echo("")
    if not result.chosen:
        typer.echo("no trial succeeded: nothing to choose")
    for key, label, _, _ in CHOICES:
        if key in result.chosen:
            typer.echo(f"{label}: {_describe(result.chosen[key])}")
    for p in paths:
        typer.echo(f"wrote {p}", err=True)
    cfg = result.config
    if cfg.loss == "sb3-sac":
        typer.echo(f"re-score HPT Perf / Gen on the meta-validation seeds: metapg reproduce "
                   f"scores --env {cfg.env} --tuning {where}", err=True)
    if where.name == tc.run_dir_name(cfg.loss, cfg.env):
        typer.echo(f"the transfer table finds it: metapg reproduce transfer --env {cfg.env} "
                   f"--tuning-root {where.parent}", err=True)
