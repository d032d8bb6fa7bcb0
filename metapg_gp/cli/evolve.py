"""The evolution commands of ``metapg`` (paper Sec. 4): meta-train (``evolve``, ``resume``),
meta-validate, meta-test, merge repeats and upgrade a store, each on a run directory.
Registered on the app by :mod:`metapg_gp.cli`."""

from __future__ import annotations

from typing import Any

import typer

from metapg_gp.cli.base import (
    ADDRESS_HELP,
    BACKEND_HELP,
    THREADS_HELP,
    WORKERS_HELP,
    at_least,
    fail,
    positive,
    user_errors,
)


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
    from metapg_gp.scoring.fitness import SCORE_NAMES

    out = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        weight = -1.0 if part.startswith("-") else 1.0
        out.append((part.lstrip("+-"), weight))
    if not out:
        raise fail("--objectives needs at least one score name, e.g. f_perf_adj,f_gen_adj")
    unknown = [name for name, _ in out if name not in SCORE_NAMES]
    if unknown:
        raise fail(f"--objectives: unknown score {unknown[0]!r}; expected names from: "
                   f"{', '.join(SCORE_NAMES)} ('-' before a name minimizes it)")
    return tuple(out)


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
    threads: int = typer.Option(None, "--threads", help=THREADS_HELP),
    schedule: str = typer.Option(None, "--schedule",
                                 help="generational (the paper's Algorithm 1), async, or the "
                                      "baselines random and regularized."),
    remutate: int = typer.Option(None, "--remutate",
                                 help="Re-mutate offspring already in the population up to N "
                                      "times."),
    mutation: str = typer.Option(None, "--mutation",
                                 help="paper (App. B) or active (until the active part "
                                      "changes)."),
    selection: str = typer.Option(None, "--selection",
                                  help="paper (selNSGA2 on P+Q) or distinct (one per "
                                       "fingerprint, offspring first)."),
    tournament: int = typer.Option(None, "--tournament",
                                   help="Entrants per parent tournament (paper: 2)."),
    sample: int = typer.Option(None, "--sample",
                               help="Entrants per tournament of --schedule regularized "
                                    "(default 4)."),
    crossover: float = typer.Option(None, "--crossover",
                                    help="Share of offspring made by cone crossover (paper: "
                                         "0, mutation only)."),
    hurdle_env: str = typer.Option(None, "--hurdle-env", help="Env of the hurdle."),
    group: int = typer.Option(None, "--group",
                              help="Candidates of one rung a worker trains together as one "
                                   "lockstep (records as one by one; default 1)."),
    fidelity: str = typer.Option(None, "--fidelity",
                                 help="A fidelity ladder (successive halving: pendulum, "
                                      "cartpole); implies --schedule async."),
    backend: str = typer.Option("process", "--backend", help=BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help=WORKERS_HELP),
    address: str = typer.Option(None, "--address", help=ADDRESS_HELP),
    generations: int = typer.Option(None, "--generations", help="Override the preset."),
    population: int = typer.Option(None, "--population", help="Override the preset."),
    max_evaluations: int = typer.Option(None, "--max-evaluations", help="Evaluation budget."),
    max_cpu_hours: float = typer.Option(None, "--max-cpu-hours",
                                        help="CPU budget: stop after the generation in which "
                                             "the trainings reach this many CPU-hours."),
    seeds: int = typer.Option(None, "--seeds", help="Seeds per phase (train/valid/test)."),
    cache_from: list[str] = typer.Option(  # noqa: B008
        None, "--cache-from", help="Reuse evaluations of another run directory."),
    evaluator: str = typer.Option(None, "--evaluator", hidden=True),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar and no summary."),
) -> None:
    """Meta-train: evolve losses from SAC with NSGA-II (paper Algorithm 1)."""
    from metapg_gp.reports.exports import Exports
    from metapg_gp.reports.progress import ProgressBar
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.presets import resolve_config
    from metapg_gp.search.schedule import loop_class
    from metapg_gp.search.store import RunStore

    at_least(seeds, 1, "--seeds")
    at_least(workers, 1, "--workers")
    at_least(population, 1, "--population")
    at_least(generations, 0, "--generations")
    at_least(max_evaluations, 1, "--max-evaluations")
    positive(max_cpu_hours, "--max-cpu-hours")
    at_least(threads, 1, "--threads")
    at_least(remutate, 0, "--remutate")
    at_least(tournament, 1, "--tournament")
    at_least(sample, 1, "--sample")
    at_least(group, 1, "--group")
    config = resolve_config(preset, seeds=seeds, toml=config_file, overrides={
        "seed": seed, "env": env, "budget": budget, "protocol": protocol, "kappa": kappa,
        "objectives": _objectives(objectives), "device": device, "threads": threads,
        "schedule": schedule or ("async" if fidelity else None), "fidelity": fidelity,
        "remutate": remutate, "mutation": mutation,
        "selection": selection, "tournament": tournament, "sample": sample,
        "crossover": crossover, "group": group,
        "hurdle_env": hurdle_env,
        "generations": generations, "population": population,
        "max_evaluations": max_evaluations, "max_cpu_hours": max_cpu_hours,
        "evaluator": evaluator,
        "cache_from": tuple(cache_from) if cache_from else None})
    be = make_backend(backend, workers=workers, address=address)
    name = config.preset or "custom"
    store = RunStore.create(run_dir or f"runs/{name}-seed{config.seed}", config.to_dict())
    callbacks = [Exports()] + ([] if quiet else [ProgressBar()])
    with store, be:
        loop = loop_class(config)(config, store=store, backend=be, callbacks=callbacks)
        _run_evolution(loop, store, quiet)


@user_errors
def resume_cmd(
    run_dir: str = typer.Argument(..., help="Run directory of an interrupted run."),
    backend: str = typer.Option("process", "--backend", help=BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help=WORKERS_HELP),
    address: str = typer.Option(None, "--address", help=ADDRESS_HELP),
    generations: int = typer.Option(None, "--generations", help="New total of generations."),
    max_evaluations: int = typer.Option(None, "--max-evaluations", help="New evaluation budget."),
    max_cpu_hours: float = typer.Option(None, "--max-cpu-hours",
                                        help="New CPU budget of the whole run, in CPU-hours of "
                                             "training (resumes included)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar and no summary."),
) -> None:
    """Continue a run after its last finished generation (finished evaluations are reused)."""
    from metapg_gp.reports.exports import Exports
    from metapg_gp.reports.progress import ProgressBar
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.schedule import resume_run
    from metapg_gp.search.store import RunStore
    from metapg_gp.search.tasks import load_evaluator

    at_least(workers, 1, "--workers")
    at_least(generations, 0, "--generations")
    at_least(max_evaluations, 1, "--max-evaluations")
    positive(max_cpu_hours, "--max-cpu-hours")
    changes = {k: v for k, v in (("generations", generations),
                                 ("max_evaluations", max_evaluations),
                                 ("max_cpu_hours", max_cpu_hours)) if v is not None}
    be = make_backend(backend, workers=workers, address=address)
    store = RunStore.open(run_dir)
    with store, be:
        evo = resume_run(store, backend=be, callbacks=[Exports()] +
                         ([] if quiet else [ProgressBar()]), **changes)
        load_evaluator(evo.config.evaluator)
        _run_evolution(evo, store, quiet)


@user_errors
def validate_cmd(
    run_dir: str = typer.Argument(..., help="Run directory."),
    seeds: int = typer.Option(None, "--seeds", help="Number of validation seeds (1000, ...)."),
    top: int = typer.Option(None, "--top", help="Validate the K best distinct candidates, "
                            "the warm start last (a ladder: rung by rung)."),
    everyone: bool = typer.Option(False, "--all", help="Validate the final population and front."),
    at: int = typer.Option(None, "--at", help="Validate the front of the first N trainings "
                           "(compare runs at one budget)."),
    backend: str = typer.Option("process", "--backend", help=BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help=WORKERS_HELP),
    address: str = typer.Option(None, "--address", help=ADDRESS_HELP),
) -> None:
    """Meta-validate: re-evaluate front members with new seeds (paper Sec. 4)."""
    from metapg_gp.reports.exports import export_run
    from metapg_gp.reports.tables import show_run
    from metapg_gp.search.backends import make_backend
    from metapg_gp.search.phases import validate

    at_least(seeds, 1, "--seeds")
    at_least(top, 1, "--top")
    at_least(workers, 1, "--workers")
    at_least(at, 1, "--at")
    with make_backend(backend, workers=workers, address=address) as be:
        entry = validate(run_dir, seeds=seeds, top=top, everyone=everyone, at=at, backend=be)
    export_run(run_dir)
    typer.echo(f"validated {len(entry['members'])} members ({entry['selection']}) "
               f"with seeds {entry['seeds']}")
    typer.echo(show_run(run_dir))


@user_errors
def meta_test_cmd(
    run_dir: str = typer.Argument(..., help="Run directory."),
    env: str = typer.Option(..., "--env", help="Env to meta-test on."),
    member: str = typer.Option("best-generalizer", "--member",
                               help="best-performer, best-generalizer or a front index."),
    seeds: int = typer.Option(None, "--seeds", help="Number of test seeds (2000, 2001, ...)."),
    backend: str = typer.Option("process", "--backend", help=BACKEND_HELP),
    workers: int = typer.Option(None, "--workers", help=WORKERS_HELP),
    address: str = typer.Option(None, "--address", help=ADDRESS_HELP),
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


@user_errors
def upgrade_cmd(run_dir: str = typer.Argument(..., help="Run directory.")) -> None:
    """Rewrite a run store written before format metapg-run/2 with packed (compressed) graphs,
    records and RNG states; the run reads the same, in a smaller file. Code older than /2
    cannot open it afterwards, so do not upgrade a store such code still resumes."""
    from metapg_gp.search.store import FILENAME, RunStore

    with RunStore.open(run_dir) as store:
        path = store.run_dir / FILENAME
        before = path.stat().st_size
        if not store.upgrade():
            typer.echo(f"{run_dir} is already in the current store format")
            return
    typer.echo(f"upgraded {run_dir}: {FILENAME} {before / 1024:.0f} KiB -> "
               f"{path.stat().st_size / 1024:.0f} KiB")
