"""The reading commands of ``metapg``: the zoo, one loss or a run's front, the envs, the
presets and a run's plots. Registered on the app by :mod:`metapg_gp.cli`."""

from __future__ import annotations

from pathlib import Path

import typer

from metapg_gp.cli.base import fail, user_errors


@user_errors
def zoo_cmd() -> None:
    """List the zoo of published losses."""
    from metapg_gp.zoo import DESCRIPTIONS, ZOO

    width = max(map(len, ZOO))
    for name in ZOO:
        graph = ZOO[name]()
        typer.echo(f"{name:<{width}}  {len(graph.active()):>2} active nodes  {DESCRIPTIONS[name]}")


@user_errors
def show_cmd(
    target: str = typer.Argument(..., help="A zoo name, a graph .json file, or a run directory."),
    latex: bool = typer.Option(False, "--latex", help="Print the losses as LaTeX."),
    diff: bool = typer.Option(False, "--diff", help="Show terms added/removed against SAC."),
    as_json: bool = typer.Option(False, "--json", help="Print the graph JSON."),
) -> None:
    """Print both losses of a graph, simplified (or a run directory's Pareto front)."""
    from metapg_gp import formulas as fm
    from metapg_gp.zoo import ZOO, get_loss

    path = Path(target)
    if path.is_dir():
        if latex or diff or as_json:
            raise fail("--latex, --diff and --json apply to one loss (a zoo name or a .json "
                       "file), not to a run directory; 'metapg show DIR' prints its front")
        from metapg_gp.reports.tables import show_run

        typer.echo(show_run(path))
        return
    if target not in ZOO and not target.endswith(".json"):
        raise fail(f"{target!r} is not a zoo name ({', '.join(ZOO)}), a .json graph file or an "
                   "existing run directory")
    graph = get_loss(target)
    if as_json:
        typer.echo(graph.to_json(indent=2))
        return
    for line in fm.formulas(graph, latex=latex).values():
        typer.echo(line)
    if diff:
        if fm.too_large(graph):
            raise fail("the loss is too large to write out term by term; no --diff")
        typer.echo(fm.format_diff(fm.diff(graph)))


@user_errors
def envs_cmd() -> None:
    """List the registered envs with their grids, protocols and training budgets."""
    from metapg_gp.envs import ENV_SPECS

    for spec in ENV_SPECS.values():
        grids = ", ".join([f"{p} ({len(v)} values)" for p, v in spec.grids.items()] +
                          [f"{n} = {' x '.join(ps)} combined" for n, ps in spec.combined.items()])
        typer.echo(f"{spec.name}: {spec.description}")
        typer.echo(f"    grid {grids}; {spec.train_episodes} training episodes; tasks "
                   f"{', '.join(spec.tasks)} (default {spec.task})")
        for p in spec.protocols:
            mark = " (paper)" if p.name == spec.paper_protocol else ""
            typer.echo(f"    protocol {p.name}{mark}: {p.description}")


@user_errors
def plot_cmd(
    run_dir: str = typer.Argument(..., help="Run directory."),
    compare: list[str] = typer.Option(  # noqa: B008
        None, "--compare", help="Another run (repeatable) whose hypervolume curve is drawn "
                                "beside this run's, e.g. another arm of the experiment."),
) -> None:
    """Write population.png (scores, front, SAC), perturbation.png and hypervolume.png into
    the run directory."""
    from metapg_gp.reports.plots import plot_run

    for line in plot_run(run_dir, compare or ()):
        typer.echo(line)


@user_errors
def presets_cmd() -> None:
    """List the run presets with their sizes and budgets, and the fidelity ladders."""
    from metapg_gp.search.ladder import describe_ladders
    from metapg_gp.search.presets import describe_presets

    typer.echo(describe_presets())
    typer.echo("\nfidelity ladders (--fidelity NAME; rung 0 the hurdle, rung 1 the run's budget):")
    typer.echo(describe_ladders())
