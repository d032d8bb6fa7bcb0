"""``metapg reproduce``: the paper's tables and figures measured by this code."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from metapg_gp.cli.argv import command_line
from metapg_gp.cli.base import at_least, reproduce_app, user_errors

if TYPE_CHECKING:
    from metapg_gp.reports.reproduce import Cell
    from metapg_gp.scoring.records import EvalResult
    from metapg_gp.search.cells import ProtocolCell

_BACKEND_HELP = "Where cells run: serial, process (local pool) or ray."
_FROM_CELLS_HELP = ("A cells file (*-cells.json) written earlier: rebuild its table from it, "
                    "training nothing (figures are not redrawn).")


def progress_printer(label: str):  # type: ignore[no-untyped-def]
    """An ``on_item`` callback that prints each finished cell of ``label`` to stderr."""
    start = time.monotonic()

    def on_item(outcome) -> None:  # type: ignore[no-untyped-def]
        rec = outcome.record
        seeds = f"seed {rec.seeds[0]}" if len(rec.seeds) == 1 else \
            f"seeds {rec.seeds[0]}-{rec.seeds[-1]}" if rec.seeds else ""
        typer.echo(f"  [{time.monotonic() - start:7.0f} s] {label}: {outcome.source} "
                   f"{rec.status.value} protocol {rec.protocol or '-'} {seeds} "
                   f"{'' if rec.status.failed else rec.scores.get('f_perf_adj', '')}", err=True)

    return on_item


@reproduce_app.command("scores")
@user_errors
def scores_cmd(
    env: str = typer.Option(None, "--env", help="pendulum, cartpole, walker (ant, humanoid)."),
    seeds: int = typer.Option(10, "--seeds", help="Meta-validation seeds 1000, 1001, ..."),
    rows: str = typer.Option(None, "--rows", help="Comma-separated rows (default: all that "
                                                  "exist): sac, perf, gen, hpt-perf, hpt-gen; "
                                                  "--baselines rows are always added."),
    budget: str = typer.Option("paper", "--budget", help="Training budget."),
    protocol: str = typer.Option(None, "--protocol", help="Episode-length protocol."),
    baselines: str = typer.Option(None, "--baselines", help="Untuned baseline rows too: "
                                                            "sb3-sac, sb3-ppo (comma-separated)."),
    tuning: list[str] = typer.Option(  # noqa: B008
        None, "--tuning", help="A 'metapg tune' run directory on ENV (repeatable): sb3-sac's "
                               "give the ACME SAC HPT rows, others LOSS-hpt-perf/-gen rows."),
    backend: str = typer.Option("process", "--backend", help=_BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help="Worker processes or Ray CPUs."),
    address: str = typer.Option(None, "--address", help="Ray cluster to join."),
    run_dir: str = typer.Option(None, "--run-dir", help="Store of the cells (default "
                                                        "runs/reproduce-ENV)."),
    out: str = typer.Option(None, "--out", help="Where tables and figures go (default: the "
                                                "run directory, or the cells file's folder)."),
    from_cells: str = typer.Option(None, "--from-cells", help=_FROM_CELLS_HELP),
    seed_groups: int = typer.Option(
        1, "--seed-groups", help="Train each row not yet stored as this many lockstep groups "
                                 "of seeds, each kept when it finishes and run in parallel "
                                 "on the workers (default 1: all seeds in one process)."),
) -> None:
    """The paper's comparison table for ENV: ours (mean with its 95 % t-interval over seeds,
    std, adjusted score) beside the paper's numbers, each row against warm-start SAC paired by
    seed with a verdict on the paper's direction; plus the perturbation and training figures."""
    from metapg_gp.errors import ConfigError
    from metapg_gp.reports import reproduce as rp
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.cells import (
        Reproduction,
        baseline_rows,
        default_rows,
        default_seeds,
        select_rows,
    )

    if from_cells:
        training = {"--rows": rows, "--protocol": protocol, "--baselines": baselines,
                    "--tuning": tuning, "--workers": workers, "--address": address,
                    "--run-dir": run_dir}
        ignored = [name for name, value in training.items() if value]
        if ignored:
            raise ConfigError(f"{', '.join(ignored)} choose what to train; --from-cells trains "
                              "nothing and rebuilds the whole table of its file")
        cells_env, cell_rows, records = rp.load_cells(from_cells)
        if env is not None and env != cells_env:
            raise ConfigError(f"--env {env}, but {from_cells} holds cells of {cells_env}")
        first = records[0]
        table = rp.cells(cell_rows, records, cells_env, first.kappa)
        _write_scores(table, cells_env, first, Path(out) if out else Path(from_cells).parent,
                      [f"cells: {from_cells}, read back (nothing trained)"])
        return
    if env is None:
        raise ConfigError("--env is required (or --from-cells)")
    at_least(seeds, 1, "--seeds")
    at_least(workers, 1, "--workers")
    tuned = {}
    for d in tuning or ():
        from metapg_gp.search.tuning.study import chosen_configs, load

        study = load(d).config
        if study.env != env:
            raise ConfigError(f"--tuning {d} tuned {study.loss} on {study.env}, not {env}")
        tuned[study.loss] = chosen_configs(d)
    chosen = select_rows(
        default_rows(env, tuned),
        baseline_rows([b.strip() for b in (baselines or "").split(",") if b.strip()]),
        [r.strip() for r in (rows or "").split(",") if r.strip()], env)
    run = Path(run_dir or f"runs/reproduce-{env}")
    dest = Path(out) if out else run
    with make_backend(backend, workers=workers, address=address) as be, \
            Reproduction(run, env, default_seeds(seeds), budget=budget, protocol=protocol,
                         backend=be, seed_groups=seed_groups) as repro:
        typer.echo(f"{len(chosen)} rows on {env}, seeds {list(repro.seeds)}, budget {budget}, "
                   f"protocol {repro.protocol}; cells in {run}", err=True)
        outcomes = repro.run(chosen, on_item=progress_printer(env),
                             on_group=progress_printer(f"{env} seed group"))
    table = rp.cells(chosen, outcomes, env, repro.kappa)
    dest.mkdir(parents=True, exist_ok=True)
    (dest / f"{env}-cells.json").write_text(rp.summary_json(table) + "\n")
    figures = rp.figures(table, dest, env)
    _write_scores(table, env, outcomes[0].record, dest, [], figures)


def _write_scores(table: Sequence[Cell], env: str, first: EvalResult, dest: Path,
                  extra_notes: list[str], written: list[Path] | None = None) -> None:
    """The scores table of ``table`` (its cells) as CSV and Markdown in ``dest``, echoed."""
    from metapg_gp.reports import reproduce as rp
    from metapg_gp.reports.tables import markdown, write_table

    lines = rp.table_rows(table)
    notes = [*rp.table_notes(first.seeds, first.kappa),
             f"budget {first.budget}, protocol {first.protocol}",
             *[f"{c.row.key}: {c.row.note}" for c in table if c.row.note],
             *[f"{c.row.key}: trained as {len(g)} lockstep groups of seeds {g}, each in its "
               "own process, scores over all seeds (every other row: all seeds in one process)"
               for c in table if (g := c.record.extra.get("seed_groups"))], *extra_notes,
             f"command: {command_line()}"]
    title = f"{env}: ours against the paper"
    paths = write_table(lines, dest, f"{env}-scores", title, notes) + (written or [])
    typer.echo(markdown(lines, title, notes))
    for p in paths:
        typer.echo(f"wrote {p}", err=True)


@reproduce_app.command("protocol")
@user_errors
def protocol_cmd(
    env: str = typer.Option("pendulum", "--env", help="An env with several protocols."),
    seeds: int = typer.Option(10, "--seeds", help="Meta-validation seeds 1000, 1001, ..."),
    budget: str = typer.Option("paper", "--budget", help="Training budget."),
    protocols: str = typer.Option(None, "--protocols", help="Comma-separated (default: all)."),
    backend: str = typer.Option("process", "--backend", help=_BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help="Worker processes or Ray CPUs."),
    run_dir: str = typer.Option(None, "--run-dir", help="Default runs/protocol-ENV."),
    out: str = typer.Option(None, "--out", help="Where the table goes (default: run dir, or "
                                                "the cells file's folder)."),
    from_cells: str = typer.Option(None, "--from-cells", help=_FROM_CELLS_HELP + " The "
                                   "do-nothing scores are recomputed (no training)."),
) -> None:
    """Warm-start SAC under each episode-length protocol against the paper's warm-start row,
    with a do-nothing policy's scores: which protocol reproduces the paper."""
    from metapg_gp.envs import get_env
    from metapg_gp.errors import ConfigError
    from metapg_gp.reports import reproduce as rp
    from metapg_gp.scoring.budgets import get_budget
    from metapg_gp.scoring.do_nothing import do_nothing_scores
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.cache import Outcome
    from metapg_gp.search.cells import (
        WARM_START,
        ProtocolCell,
        Reproduction,
        default_seeds,
        protocol_study,
    )

    if from_cells:
        env, cell_rows, records = rp.load_cells(from_cells)
        if any(r.key != WARM_START.key for r in cell_rows):
            raise ConfigError(f"{from_cells} is not a protocol study (rows other than sac)")
        study = [ProtocolCell(r.protocol, Outcome("", r, "cache"),
                              do_nothing_scores(env, r.protocol, r.seeds,
                                                get_budget(r.budget).eval_episodes))
                 for r in records]
        first = records[0]
        _write_protocol(study, env, first, Path(out) if out else Path(from_cells).parent,
                        [f"cells: {from_cells}, read back (nothing trained)"])
        return
    at_least(seeds, 1, "--seeds")
    at_least(workers, 1, "--workers")
    spec = get_env(env)
    names = [p.strip() for p in protocols.split(",")] if protocols else \
        [p.name for p in spec.protocols]
    for n in names:
        get_env(env, protocol=n)
    run = Path(run_dir or f"runs/protocol-{env}")
    dest = Path(out) if out else run
    with make_backend(backend, workers=workers) as be, \
            Reproduction(run, env, default_seeds(seeds), budget=budget, backend=be) as repro:
        study = protocol_study(repro, names, on_item=progress_printer("sac"))
    table = rp.cells([WARM_START] * len(study), [c.outcome for c in study], env, repro.kappa)
    dest.mkdir(parents=True, exist_ok=True)
    (dest / f"{env}-protocol-cells.json").write_text(rp.summary_json(table) + "\n")
    _write_protocol(study, env, study[0].outcome.record, dest, [])


def _write_protocol(study: Sequence[ProtocolCell], env: str, first: EvalResult, dest: Path,
                    extra_notes: list[str]) -> None:
    """The protocol table of ``study`` as CSV and Markdown in ``dest``, echoed."""
    from metapg_gp.reports import reproduce as rp
    from metapg_gp.reports.paper import paper_row
    from metapg_gp.reports.tables import markdown, write_table

    lines = rp.protocol_lines(env, study, first.kappa)
    paper = paper_row(env, "Warm-start SAC")
    notes = [f"warm-start SAC, budget {first.budget}; "
             + rp.table_notes(first.seeds, first.kappa)[0],
             f"paper (tab:comparison_{env}, Warm-start SAC): f_perf {paper.f_perf}, f_gen "
             f"{paper.f_gen}, f_perf_adj {paper.f_perf_adj}, f_gen_adj {paper.f_gen_adj}",
             "distance to paper: Euclidean distance of our mean (f_perf, f_gen) to the paper's",
             "do-nothing: a policy that always acts 0, same seeds and episodes",
             *extra_notes, f"command: {command_line()}"]
    title = f"{env}: which protocol reproduces the paper's warm start"
    paths = write_table(lines, dest, f"{env}-protocol", title, notes)
    typer.echo(markdown(lines, title, notes))
    for p in paths:
        typer.echo(f"wrote {p}", err=True)
