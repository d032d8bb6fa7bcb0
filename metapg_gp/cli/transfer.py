"""``metapg reproduce transfer``: the paper's transfer tables (App. E.4) measured by this code."""

from __future__ import annotations

from pathlib import Path

import typer

from metapg_gp.cli.argv import command_line
from metapg_gp.cli.base import at_least, reproduce_app, user_errors


@reproduce_app.command("transfer")
@user_errors
def transfer_cmd(
    env: str = typer.Option(..., "--env", help="cartpole, walker or pendulum."),
    seeds: int = typer.Option(10, "--seeds", help="Meta-validation seeds 1000, 1001, ..."),
    tuning_root: str = typer.Option("runs/tune", "--tuning-root",
                                    help="Where the tunings are: ROOT/<loss>-<env> (as "
                                         "'metapg tune' names them)."),
    budget: str = typer.Option("paper", "--budget", help="Training budget of the cells."),
    protocol: str = typer.Option(None, "--protocol", help="Episode-length protocol."),
    backend: str = typer.Option("process", "--backend", help="Where cells run: serial, "
                                                             "process (local pool) or ray."),
    workers: int = typer.Option(None, "--workers", help="Worker processes or Ray CPUs."),
    address: str = typer.Option(None, "--address", help="Ray cluster to join."),
    run_dir: str = typer.Option(None, "--run-dir", help="Store of the cells (default "
                                                        "runs/transfer-ENV)."),
    out: str = typer.Option(None, "--out", help="Where the table goes (default: the run "
                                                "directory)."),
) -> None:
    """The transfer table for ENV: the best performer and best generalizer evolved on each
    other env and SB3 SAC, each tuned on ENV, re-scored on the meta-validation seeds under its
    HPT Perf and HPT Gen configurations, beside the paper's numbers."""
    from metapg_gp.cli.reproduce import progress_printer
    from metapg_gp.reports import reproduce as rp
    from metapg_gp.reports import transfer as tr
    from metapg_gp.reports.tables import markdown, write_table
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.cells import Reproduction, default_seeds

    at_least(seeds, 1, "--seeds")
    at_least(workers, 1, "--workers")
    planned = tr.plan(env, tuning_root)
    ready = sum(p.missing is None for p in planned)
    run = Path(run_dir or f"runs/transfer-{env}")
    dest = Path(out) if out else run
    with make_backend(backend, workers=workers, address=address) as be, \
            Reproduction(run, env, default_seeds(seeds), budget=budget, protocol=protocol,
                         backend=be) as repro:
        typer.echo(f"transfer to {env}: {ready} of {len(planned)} lines tuned (tunings under "
                   f"{tuning_root}), seeds {list(repro.seeds)}, budget {budget}, protocol "
                   f"{repro.protocol}; cells in {run}", err=True)
        for p in planned:
            if p.missing is not None and p.choice == "hpt-perf":
                typer.echo(f"  {p.candidate.loss}: {p.missing}; {tr.tune_command(p, env)}",
                           err=True)
        outcomes = repro.run(tr.ready_rows(planned), on_item=progress_printer(env))
        table = tr.transfer_cells(planned, outcomes, repro)
        notes = tr.transfer_notes(env, planned, repro)
    lines = tr.transfer_lines(planned, table)
    title = f"{env}: transfer, ours against the paper (tab:benchmark_{env})"
    paths = write_table(lines, dest, f"{env}-transfer", title,
                        [*notes, f"command: {command_line()}"])
    (dest / f"{env}-transfer-cells.json").write_text(rp.summary_json(table) + "\n")
    typer.echo(markdown(lines, title, notes))
    for path in [*paths, dest / f"{env}-transfer-cells.json"]:
        typer.echo(f"wrote {path}", err=True)
