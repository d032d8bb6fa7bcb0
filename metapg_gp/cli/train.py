"""``metapg train``: train one loss on several seeds and print its scores. Registered on the
app by :mod:`metapg_gp.cli`."""

from __future__ import annotations

import math

import typer

from metapg_gp.cli.base import THREADS_HELP, at_least, fail, user_errors


@user_errors
def train_cmd(
    loss: str = typer.Option("sac", "--loss", help="Zoo name or graph .json file."),
    env: str = typer.Option("pendulum", "--env", help="See 'metapg envs'."),
    seeds: int = typer.Option(2, "--seeds", help="Number of seeds (0 .. N-1)."),
    budget: str = typer.Option("quick", "--budget", help="quick or paper."),
    protocol: str = typer.Option(None, "--protocol", help="Episode-length protocol of the env."),
    engine: str = typer.Option("lockstep", "--engine", help="lockstep or sb3."),
    algorithm: str = typer.Option("graph", "--algorithm",
                                  help="graph (the loss), sb3-sac or sb3-ppo (baselines)."),
    kappa: float = typer.Option(1.0, "--kappa", help="Stability penalty of Eq. 3."),
    hurdle: bool = typer.Option(False, "--hurdle/--no-hurdle", help="Run the hurdle first."),
    threads: int = typer.Option(1, "--threads", help=THREADS_HELP),
    plot: str | None = typer.Option(None, "--plot", help="Write the perturbation plot here."),
    as_json: bool = typer.Option(False, "--json",
                                 help="Print the evaluation record as JSON (its stamp: "
                                      "version, commit, numerics fingerprint) instead."),
) -> None:
    """Train one loss on several seeds and print its scores (paper Eq. 1-3)."""
    from metapg_gp.scoring.budgets import get_budget
    from metapg_gp.scoring.evaluate import ENGINES, evaluate
    from metapg_gp.zoo import get_loss

    at_least(seeds, 1, "--seeds")
    at_least(threads, 1, "--threads")
    if not (math.isfinite(kappa) and kappa >= 0):
        raise fail(f"--kappa must be a finite number >= 0, got {kappa}")
    if engine not in ENGINES:
        raise fail(f"unknown engine {engine!r}; expected one of: {', '.join(ENGINES)}")
    from metapg_gp.train.baselines import BASELINES

    if algorithm != "graph" and algorithm not in BASELINES:
        raise fail(f"unknown algorithm {algorithm!r}; expected graph or one of: "
                   f"{', '.join(BASELINES)}")
    plan = get_budget(budget)
    spec = plan.spec(env, protocol=protocol)
    graph = get_loss(loss) if algorithm == "graph" else loss
    what = loss if algorithm == "graph" else algorithm
    if not as_json:
        typer.echo(f"{what} on {env}, {seeds} seeds, engine {engine}; {plan.describe(spec)}")
    result = evaluate(graph, env, range(seeds), plan, kappa=kappa, hurdle=hurdle, engine=engine,
                      protocol=spec.protocol, threads=threads, algorithm=algorithm)
    if as_json:
        import json

        typer.echo(json.dumps(result.to_dict()))
        if result.status.failed:
            raise typer.Exit(1)
        return
    if result.status.failed:
        typer.echo(f"status {result.status.value}: {(result.error or '').splitlines()[0]}",
                   err=True)
        raise typer.Exit(1)
    typer.echo(f"{'seed':>6} {'f_perf':>8} {'f_gen':>8}")
    for s, p, g in zip(result.seeds, result.per_seed["f_perf"], result.per_seed["f_gen"]):
        typer.echo(f"{s:>6} {p:>8.3f} {g:>8.3f}")
    sc = result.scores
    typer.echo(f"{'mean':>6} {sc['f_perf']:>8.3f} {sc['f_gen']:>8.3f}")
    typer.echo(f"{'std':>6} {sc['f_perf_std']:>8.3f} {sc['f_gen_std']:>8.3f}")
    typer.echo(f"{'adj.':>6} {sc['f_perf_adj']:>8.3f} {sc['f_gen_adj']:>8.3f}"
               f"   (mean - {kappa:g} std; {result.wall_time:.1f} s, budget {result.budget}, "
               f"protocol {result.protocol})")
    if plot:
        from metapg_gp.reports.plots import plot_perturbations, title_of

        path = plot_perturbations({what: result.extra["per_config"]}, plot,
                                  train_config=spec.train_config, n_seeds=seeds, env=env,
                                  title=title_of(env, seeds, result.budget, result.protocol))
        typer.echo(f"wrote {path}")
