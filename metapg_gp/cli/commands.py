"""The commands of ``metapg``: reading losses, running and inspecting evolutions, training one
loss, listing envs and presets, and the benchmark scripts."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import typer

from metapg_gp.cli import app, at_least, bench_app, fail, user_errors

_BACKEND_HELP = "Where evaluations run: serial, process (local pool) or ray."
_WORKERS_HELP = "Worker processes (process) or local Ray CPUs (default: all CPUs)."
_ADDRESS_HELP = "Address of a Ray cluster to join (with --backend ray)."
_THREADS_HELP = ("Torch threads per evaluation (default 1: more threads spin-wait and collapse "
                 "on a busy machine; parallelism comes from --workers).")


@app.command("zoo")
@user_errors
def zoo_cmd() -> None:
    """List the zoo of published losses."""
    from metapg_gp.zoo import DESCRIPTIONS, ZOO

    width = max(map(len, ZOO))
    for name in ZOO:
        graph = ZOO[name]()
        typer.echo(f"{name:<{width}}  {len(graph.active()):>2} active nodes  {DESCRIPTIONS[name]}")


@app.command("show")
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


@app.command("envs")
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


# ---------------------------------------------------------------------------- evolution
def _run_evolution(evo: Any, store: Any, quiet: bool) -> None:
    from metapg_gp.reports.tables import show_run

    try:
        evo.run()
    except KeyboardInterrupt:
        typer.echo(f"interrupted; continue with: metapg resume {store.run_dir}", err=True)
        raise typer.Exit(130) from None
    if not quiet:
        typer.echo(show_run(store.run_dir))
        typer.echo(f"(run directory {store.run_dir}: 'metapg show' prints this again, "
                   "'metapg plot' draws it, 'metapg validate' re-scores it on new seeds)")


def _objectives(text: str | None) -> tuple[tuple[str, float], ...] | None:
    """``"f_perf_adj,f_gen_adj,-instability_gen"`` -> ((name, +-1.0), ...)."""
    if text is None:
        return None
    out = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        weight = -1.0 if part.startswith("-") else 1.0
        out.append((part.lstrip("+-"), weight))
    if not out:
        raise fail("--objectives needs at least one score name, e.g. f_perf_adj,f_gen_adj")
    return tuple(out)


@app.command("evolve")
@user_errors
def evolve_cmd(
    preset: str = typer.Option(None, "--preset", help="See 'metapg presets' (default "
                                                      "pendulum-quick)."),
    config_file: str = typer.Option(None, "--config",
                                    help="A TOML file of run settings (over the preset)."),
    run_dir: str = typer.Option(None, "--run-dir", help="Default: runs/PRESET-seedN."),
    seed: int = typer.Option(None, "--seed", help="Seed of the evolution (same seed, same run)."),
    env: str = typer.Option(None, "--env", help="Training env (see 'metapg envs')."),
    budget: str = typer.Option(None, "--budget", help="Training budget: quick or paper."),
    protocol: str = typer.Option(None, "--protocol", help="Episode-length protocol of the env."),
    kappa: float = typer.Option(None, "--kappa", help="Stability penalty of Eq. 3."),
    objectives: str = typer.Option(None, "--objectives",
                                   help="Comma-separated scores, '-' to minimize."),
    device: str = typer.Option(None, "--device", help="Torch device for training."),
    threads: int = typer.Option(None, "--threads", help=_THREADS_HELP),
    schedule: str = typer.Option(None, "--schedule",
                                 help="generational (the paper's Algorithm 1) or async."),
    remutate: int = typer.Option(None, "--remutate",
                                 help="Re-mutate offspring already in the population up to N "
                                      "times."),
    hurdle_env: str = typer.Option(None, "--hurdle-env", help="Env of the hurdle."),
    backend: str = typer.Option("process", "--backend", help=_BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help=_WORKERS_HELP),
    address: str = typer.Option(None, "--address", help=_ADDRESS_HELP),
    generations: int = typer.Option(None, "--generations", help="Override the preset."),
    population: int = typer.Option(None, "--population", help="Override the preset."),
    max_evaluations: int = typer.Option(None, "--max-evaluations", help="Evaluation budget."),
    seeds: int = typer.Option(None, "--seeds", help="Seeds per phase (train/valid/test)."),
    cache_from: list[str] = typer.Option(  # noqa: B008
        None, "--cache-from", help="Reuse evaluations of another run directory."),
    evaluator: str = typer.Option(None, "--evaluator", hidden=True),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar and no summary."),
) -> None:
    """Meta-train: evolve losses from SAC with NSGA-II (paper Algorithm 1)."""
    from metapg_gp.envs import get_env_spec
    from metapg_gp.reports.exports import Exports
    from metapg_gp.reports.progress import ProgressBar
    from metapg_gp.scoring.budgets import get_budget
    from metapg_gp.search.backends import load_evaluator, make_backend
    from metapg_gp.search.config import EvolutionConfig
    from metapg_gp.search.evolve import schedule_class
    from metapg_gp.search.presets import DEFAULT_PRESET, get_preset
    from metapg_gp.search.store import RunStore

    at_least(seeds, 1, "--seeds")
    at_least(workers, 1, "--workers")
    at_least(population, 1, "--population")
    at_least(generations, 0, "--generations")
    at_least(max_evaluations, 1, "--max-evaluations")
    at_least(threads, 1, "--threads")
    at_least(remutate, 0, "--remutate")
    chosen = get_preset(preset or DEFAULT_PRESET)
    config = chosen.config(seeds=seeds)
    if config_file is not None:
        config = EvolutionConfig.from_toml(config_file, **config.to_dict())
    overrides = {"seed": seed, "env": env, "budget": budget, "protocol": protocol,
                 "kappa": kappa, "objectives": _objectives(objectives), "device": device,
                 "threads": threads, "schedule": schedule, "remutate": remutate,
                 "hurdle_env": hurdle_env, "generations": generations,
                 "population": population, "max_evaluations": max_evaluations,
                 "evaluator": evaluator,
                 "cache_from": tuple(cache_from) if cache_from else None}
    config = config.with_(**{k: v for k, v in overrides.items() if v is not None})
    spec = get_budget(config.budget).spec(config.env, protocol=config.protocol)
    config = config.with_(protocol=spec.protocol)  # recorded by name: the cache keys hold it
    if config.hurdle_env is not None:
        get_env_spec(config.hurdle_env)
    load_evaluator(config.evaluator)
    for d in config.cache_from:
        RunStore.open(d, readonly=True).close()
    be = make_backend(backend, workers=workers, address=address)
    name = config.preset or "custom"
    store = RunStore.create(run_dir or f"runs/{name}-seed{config.seed}", config.to_dict())
    callbacks = [Exports()] + ([] if quiet else [ProgressBar()])
    with store, be:
        loop = schedule_class(config)(config, store=store, backend=be, callbacks=callbacks)
        _run_evolution(loop, store, quiet)


@app.command("resume")
@user_errors
def resume_cmd(
    run_dir: str = typer.Argument(..., help="Run directory of an interrupted run."),
    backend: str = typer.Option("process", "--backend", help=_BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help=_WORKERS_HELP),
    address: str = typer.Option(None, "--address", help=_ADDRESS_HELP),
    generations: int = typer.Option(None, "--generations", help="New total of generations."),
    max_evaluations: int = typer.Option(None, "--max-evaluations", help="New evaluation budget."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar and no summary."),
) -> None:
    """Continue a run after its last finished generation (finished evaluations are reused)."""
    from metapg_gp.reports.exports import Exports
    from metapg_gp.reports.progress import ProgressBar
    from metapg_gp.search.backends import load_evaluator, make_backend
    from metapg_gp.search.evolve import Evolution
    from metapg_gp.search.store import RunStore

    at_least(workers, 1, "--workers")
    at_least(generations, 0, "--generations")
    at_least(max_evaluations, 1, "--max-evaluations")
    changes = {k: v for k, v in (("generations", generations),
                                 ("max_evaluations", max_evaluations)) if v is not None}
    be = make_backend(backend, workers=workers, address=address)
    store = RunStore.open(run_dir)
    with store, be:
        evo = Evolution.resume(store, backend=be, callbacks=[Exports()] +
                               ([] if quiet else [ProgressBar()]), **changes)
        load_evaluator(evo.config.evaluator)
        _run_evolution(evo, store, quiet)


@app.command("validate")
@user_errors
def validate_cmd(
    run_dir: str = typer.Argument(..., help="Run directory."),
    seeds: int = typer.Option(None, "--seeds", help="Number of validation seeds (1000, ...)."),
    top: int = typer.Option(None, "--top", help="Validate the K best of the final population."),
    everyone: bool = typer.Option(False, "--all", help="Validate the final population and front."),
    backend: str = typer.Option("process", "--backend", help=_BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help=_WORKERS_HELP),
    address: str = typer.Option(None, "--address", help=_ADDRESS_HELP),
) -> None:
    """Meta-validate: re-evaluate front members with new seeds (paper Sec. 4)."""
    from metapg_gp.reports.exports import export_run
    from metapg_gp.reports.tables import show_run
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.phases import validate

    at_least(seeds, 1, "--seeds")
    at_least(top, 1, "--top")
    at_least(workers, 1, "--workers")
    with make_backend(backend, workers=workers, address=address) as be:
        entry = validate(run_dir, seeds=seeds, top=top, everyone=everyone, backend=be)
    export_run(run_dir)
    typer.echo(f"validated {len(entry['members'])} members ({entry['selection']}) "
               f"with seeds {entry['seeds']}")
    typer.echo(show_run(run_dir))


@app.command("test")
@user_errors
def meta_test_cmd(
    run_dir: str = typer.Argument(..., help="Run directory."),
    env: str = typer.Option(..., "--env", help="Env to meta-test on."),
    member: str = typer.Option("best-generalizer", "--member",
                               help="best-performer, best-generalizer or a front index."),
    seeds: int = typer.Option(None, "--seeds", help="Number of test seeds (2000, 2001, ...)."),
    backend: str = typer.Option("process", "--backend", help=_BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help=_WORKERS_HELP),
    address: str = typer.Option(None, "--address", help=_ADDRESS_HELP),
) -> None:
    """Meta-test a front member and SAC on another env with a third seed set (Sec. 4)."""
    from metapg_gp.reports.exports import export_run
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.phases import meta_test

    at_least(seeds, 1, "--seeds")
    at_least(workers, 1, "--workers")
    with make_backend(backend, workers=workers, address=address) as be:
        out = meta_test(run_dir, env, member=member, seeds=seeds, backend=be)
    export_run(run_dir)
    for label, rec in ((f"member {out['member']} ({member})", out["record"]),
                       ("warm start", out["reference"])):
        scores = "  ".join(f"{k} {v:.3f}" for k, v in sorted(rec.scores.items())
                           if isinstance(v, float))
        typer.echo(f"{label} on {env}, seeds {out['seeds']}: {rec.status.value}  {scores}"
                   + (f"  ({rec.error.splitlines()[0]})" if rec.error else ""))


@app.command("merge")
@user_errors
def merge_cmd(
    run_dirs: list[str] = typer.Argument(..., help="Run directories of repeats."),  # noqa: B008
    out: str = typer.Option(..., "--out", help="New run directory for the merged run."),
) -> None:
    """Merge repeats into one population and one front (paper Sec. 4)."""
    from metapg_gp.reports.exports import export_run
    from metapg_gp.search.phases import merge

    path = merge(run_dirs, out)
    export_run(path)
    typer.echo(f"merged {len(run_dirs)} runs into {path}")


@app.command("plot")
@user_errors
def plot_cmd(run_dir: str = typer.Argument(..., help="Run directory.")) -> None:
    """Write population.png (scores, front, SAC) and perturbation.png into the run directory."""
    from metapg_gp.reports.plots import plot_run

    for line in plot_run(run_dir):
        typer.echo(line)


@app.command("presets")
@user_errors
def presets_cmd() -> None:
    """List the run presets with their sizes and budgets."""
    from metapg_gp.search.presets import describe_presets

    typer.echo(describe_presets())


@app.command("train")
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
    threads: int = typer.Option(1, "--threads", help=_THREADS_HELP),
    plot: str | None = typer.Option(None, "--plot", help="Write the perturbation plot here."),
) -> None:
    """Train one loss on several seeds and print its scores (paper Eq. 1-3)."""
    from metapg_gp.scoring.budgets import get_budget
    from metapg_gp.scoring.evaluate import ENGINES, evaluate
    from metapg_gp.zoo import get_loss

    at_least(seeds, 1, "--seeds")
    at_least(threads, 1, "--threads")
    if engine not in ENGINES:
        raise fail(f"unknown engine {engine!r}; expected one of: {', '.join(ENGINES)}")
    plan = get_budget(budget)
    spec = plan.spec(env, protocol=protocol)
    graph = get_loss(loss) if algorithm == "graph" else loss
    what = loss if algorithm == "graph" else algorithm
    typer.echo(f"{what} on {env}, {seeds} seeds, engine {engine}; {plan.describe(spec)}")
    result = evaluate(graph, env, range(seeds), plan, kappa=kappa, hurdle=hurdle, engine=engine,
                      protocol=spec.protocol, threads=threads, algorithm=algorithm)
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


# ---------------------------------------------------------------------------- benchmarks
def _run_benchmark_script(name: str, args: list[str]) -> None:
    """Run ``benchmarks/<name>.py`` of this checkout with ``args``."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "benchmarks" / f"{name}.py"
    if not path.exists():
        raise fail(f"benchmark script {path} not found (benchmarks ship with the source "
                   "checkout, not the wheel)")
    spec = importlib.util.spec_from_file_location(f"metapg_bench_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve string annotations through it
    spec.loader.exec_module(module)
    module.main(args)


_PASS_ARGS = {"allow_extra_args": True, "ignore_unknown_options": True}


def _bench(name: str, script: str, doc: str) -> None:
    def command(ctx: typer.Context) -> None:
        _run_benchmark_script(script, list(ctx.args))

    command.__doc__ = doc
    bench_app.command(name, context_settings=_PASS_ARGS)(user_errors(command))


for _name, _script, _doc in (
        ("trainer", "bench_trainer",
         "Updates/s of SB3 SAC, EvolvedSAC and the lockstep trainer (args go to the script)."),
        ("alternatives", "bench_alternatives",
         "The lockstep trainer against its alternatives (args go to the script)."),
        ("evaluate", "bench_evaluate",
         "One paper-budget Pendulum evaluation, lockstep vs SB3 (args go to the script)."),
        ("proxy", "bench_proxy",
         "Spearman correlation of quick- and paper-budget scores (args go to the script)."),
        ("search", "bench_search",
         "Generational vs async NSGA-II, and NSGA-II vs random search and regularized "
         "evolution (args go to the script)."),
        ("gp", "bench_gp",
         "Symbolic regression: MetaPG's DAG search vs DEAP's tree GP (args go to the script)."),
):
    _bench(_name, _script, _doc)
