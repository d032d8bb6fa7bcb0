"""``metapg reproduce``: the paper's tables and figures measured by this code."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from metapg_gp.cli.argv import command_line
from metapg_gp.cli.base import at_least, reproduce_app, user_errors

_BACKEND_HELP = "Where cells run: serial, process (local pool) or ray."


def progress_printer(label: str):  # type: ignore[no-untyped-def]
    """An ``on_item`` callback that prints each finished cell of ``label`` to stderr."""
    start = time.monotonic()

    def on_item(outcome) -> None:  # type: ignore[no-untyped-def]
        rec = outcome.record
        typer.echo(f"  [{time.monotonic() - start:7.0f} s] {label}: {outcome.source} "
                   f"{rec.status.value} protocol {rec.protocol or '-'} "
                   f"{'' if rec.status.failed else rec.scores.get('f_perf_adj', '')}", err=True)

    return on_item


@reproduce_app.command("scores")
@user_errors
def scores_cmd(
    env: str = typer.Option(..., "--env", help="pendulum, cartpole, walker (ant, humanoid)."),
    seeds: int = typer.Option(10, "--seeds", help="Meta-validation seeds 1000, 1001, ..."),
    rows: str = typer.Option(None, "--rows", help="Comma-separated rows (default: all that "
                                                  "exist): sac, perf, gen, hpt-perf, hpt-gen."),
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
                                                "run directory)."),
) -> None:
    """The paper's comparison table for ENV: ours (mean, 95 % bootstrap interval over seeds)
    beside the paper's numbers, plus the perturbation and training figures."""
    from metapg_gp.errors import ConfigError
    from metapg_gp.reports import reproduce as rp
    from metapg_gp.reports.tables import markdown, write_table
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.cells import Reproduction, baseline_rows, default_rows, default_seeds

    at_least(seeds, 1, "--seeds")
    at_least(workers, 1, "--workers")
    tuned = {}
    for d in tuning or ():
        from metapg_gp.search.tuning.study import chosen_configs, load

        study = load(d).config
        if study.env != env:
            raise ConfigError(f"--tuning {d} tuned {study.loss} on {study.env}, not {env}")
        tuned[study.loss] = chosen_configs(d)
    all_rows = default_rows(env, tuned) + baseline_rows(
        [b.strip() for b in (baselines or "").split(",") if b.strip()])
    chosen = all_rows
    if rows:
        want = [r.strip() for r in rows.split(",") if r.strip()]
        known = {r.key: r for r in all_rows}
        missing = [w for w in want if w not in known]
        if missing:
            raise ConfigError(f"unknown or unavailable rows {missing} for {env}; available: "
                                 f"{', '.join(known)} (hpt-* need --tuning)")
        chosen = [known[w] for w in want]
    run = Path(run_dir or f"runs/reproduce-{env}")
    dest = Path(out) if out else run
    with make_backend(backend, workers=workers, address=address) as be, \
            Reproduction(run, env, default_seeds(seeds), budget=budget, protocol=protocol,
                         backend=be) as repro:
        typer.echo(f"{len(chosen)} rows on {env}, seeds {list(repro.seeds)}, budget {budget}, "
                   f"protocol {repro.protocol}; cells in {run}", err=True)
        outcomes = repro.run(chosen, on_item=progress_printer(env))
    table = rp.cells(chosen, outcomes, env, repro.kappa)
    lines = rp.table_rows(table)
    notes = [f"ours: mean [95 % bootstrap interval] over seeds {list(repro.seeds)}; budget "
             f"{budget}, protocol {repro.protocol}, kappa {repro.kappa:g}",
             *[f"{r.key}: {r.note}" for r in chosen if r.note]]
    notes.append(f"command: {command_line()}")
    paths = write_table(lines, dest, f"{env}-scores", f"{env}: ours against the paper", notes)
    (dest / f"{env}-cells.json").write_text(rp.summary_json(table) + "\n")
    paths += rp.figures(table, dest, env)
    typer.echo(markdown(lines, f"{env}: ours against the paper", notes))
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
    out: str = typer.Option(None, "--out", help="Where the table goes (default: run dir)."),
) -> None:
    """Warm-start SAC under each episode-length protocol against the paper's warm-start row,
    with a do-nothing policy's scores: which protocol reproduces the paper."""
    from metapg_gp.envs import get_env
    from metapg_gp.reports import reproduce as rp
    from metapg_gp.reports.paper import paper_row
    from metapg_gp.reports.tables import markdown, write_table
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.cells import WARM_START, Reproduction, default_seeds, protocol_study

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
    lines = rp.protocol_lines(env, study, repro.kappa)
    paper = paper_row(env, "Warm-start SAC")
    notes = [f"warm-start SAC, seeds {list(repro.seeds)}, budget {budget}, kappa "
             f"{repro.kappa:g}; ours as mean [95 % bootstrap interval]",
             f"paper (tab:comparison_{env}, Warm-start SAC): f_perf {paper.f_perf}, f_gen "
             f"{paper.f_gen}, f_perf_adj {paper.f_perf_adj}, f_gen_adj {paper.f_gen_adj}",
             "distance to paper: Euclidean distance of (f_perf, f_gen) to the paper's",
             "do-nothing: a policy that always acts 0, same seeds and episodes"]
    notes.append(f"command: {command_line()}")
    paths = write_table(lines, dest, f"{env}-protocol", f"{env}: which protocol reproduces "
                        "the paper's warm start", notes)
    table = rp.cells([WARM_START] * len(study), [c.outcome for c in study], env, repro.kappa)
    (dest / f"{env}-protocol-cells.json").write_text(rp.summary_json(table) + "\n")
    typer.echo(markdown(lines, f"{env}: which protocol reproduces the paper", notes))
    for p in paths:
        typer.echo(f"wrote {p}", err=True)
