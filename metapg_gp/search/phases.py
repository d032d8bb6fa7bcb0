"""Meta-validation, meta-testing and merging of repeats (paper Sec. 4, Fig. "train/valid/test").

Each phase uses its own seed set, disjoint from the others and stored in the run config:
S_train (meta-training), S_valid (meta-validation: re-evaluate the population to avoid
members that overfit S_train) and S_test (meta-testing on other envs). Repeats of a run are
merged into one population and one front before validation, as the paper does.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from deap import tools

from metapg_gp.errors import ConfigError
from metapg_gp.search.backends import Backend, SerialBackend
from metapg_gp.search.cache import CachedEvaluation
from metapg_gp.search.config import TEST_SEED_BASE, VALIDATION_SEED_BASE, EvolutionConfig
from metapg_gp.search.schedule import open_run
from metapg_gp.search.store import Member, RunStore
from metapg_gp.search.tasks import EvalSpec


def _seeds(configured: Sequence[int], n: int | None, base: int) -> tuple[int, ...]:
    if n is None:
        return tuple(configured)
    if n < 1:
        raise ConfigError(f"--seeds must be at least 1, got {n}")
    return tuple(configured[:n]) if n <= len(configured) else tuple(range(base, base + n))


def _evaluate(store: RunStore, spec: EvalSpec, graphs: Sequence[Any],
              backend: Backend | None) -> list[Any]:
    runner: Backend = backend if backend is not None else SerialBackend()
    engine = CachedEvaluation(spec, store=store, map=runner.map)
    return engine(graphs, generation=0)


def _warm_start(config: EvolutionConfig) -> Any:
    from metapg_gp.zoo import get_loss

    return get_loss(config.warm_start)


def validate(run_dir: str | Path, *, seeds: int | None = None, top: int | None = None,
             everyone: bool = False, at: int | None = None,
             backend: Backend | None = None) -> dict[str, Any]:
    """Meta-validation (Sec. 4): re-evaluate front members with S_valid.

    Args:
        run_dir: The run directory.
        seeds: Number of validation seeds (default: the configured S_valid).
        top: Re-evaluate the ``top`` best distinct candidates instead
            (:meth:`~metapg_gp.search.evolve.Evolution.best`: of the final population, or of
            a ladder's records rung by rung).
        everyone: Re-evaluate the whole final population and the front (the paper's way).
        at: Re-evaluate the front of the run's first ``at`` trainings instead
            (:meth:`~metapg_gp.search.evolve.Evolution.front_at`: runs compared at one
            budget).
        backend: Where evaluations run (default: serial).

    Returns:
        The ``validation`` entry stored in the run (seeds, members, selection).
    """
    with RunStore.open(run_dir) as store:
        evo = open_run(store)
        if evo.generation < 0:
            raise ConfigError(f"{run_dir} has no finished generation to validate yet")
        config = evo.config
        val_seeds = _seeds(config.validation_seeds, seeds, VALIDATION_SEED_BASE)
        if set(val_seeds) & set(config.train_seeds):
            raise ConfigError("validation seeds overlap the meta-training seeds")
        final = evo.final_population
        if sum((everyone, top is not None, at is not None)) > 1:
            raise ConfigError("choose one of --all, --top and --at")
        if at is not None:
            chosen, selection = evo.front_at(at), f"front at {at} trainings"
        elif everyone:
            chosen, selection = list(evo.front) + final, "all"
        elif top is not None:
            if top < 1:
                raise ConfigError(f"--top must be at least 1, got {top}")
            chosen = evo.best(top)
            selection = f"top {top}"
        else:
            chosen, selection = list(evo.front), "front"
        keys = list(dict.fromkeys(ind.key for ind in chosen if not ind.key.startswith("invalid")))
        graphs = {ind.key: ind for ind in chosen}
        spec = config.eval_spec(phase="validate", seeds=val_seeds)
        _evaluate(store, spec, [graphs[k] for k in keys] + [_warm_start(config)], backend)
        entry = {"seeds": list(val_seeds), "members": keys, "selection": selection}
        store.set_meta("validation", entry)
    return entry


def meta_test(run_dir: str | Path, env: str, *, member: str = "best-generalizer",
              seeds: int | None = None, backend: Backend | None = None) -> dict[str, Any]:
    """Meta-testing (Sec. 4): train a chosen member and SAC on ``env`` with S_test.

    Args:
        run_dir: The run directory.
        env: Env to meta-test on (any registered env, usually not the training one).
        member: ``best-performer``, ``best-generalizer`` or an index into the front.
        seeds: Number of test seeds (default: the configured S_test).
        backend: Where evaluations run.

    Returns:
        ``{"member", "env", "seeds", "record", "reference"}`` with the two records.
    """
    from metapg_gp.envs import get_env
    from metapg_gp.search.results import RunView

    get_env(env)
    with RunStore.open(run_dir) as store:
        view = RunView(store)
        chosen = view.member(member)
        config = view.config
        test_seeds = _seeds(config.test_seeds, seeds, TEST_SEED_BASE)
        spec = config.eval_spec(phase="test", env=env, seeds=test_seeds)
        outcomes = _evaluate(store, spec, [chosen.graph, _warm_start(config)], backend)
        tests = [t for t in store.get_meta("tests", [])
                 if not (t["key"] == chosen.key and t["env"] == env)]
        tests.append({"env": env, "seeds": list(test_seeds), "key": chosen.key,
                      "member": member, "reference": outcomes[1].key})
        store.set_meta("tests", tests)
    return {"member": chosen.index, "env": env, "seeds": list(test_seeds),
            "record": outcomes[0].record, "reference": outcomes[1].record}


_SAME = ("env", "objectives", "train_seeds", "budget", "evaluator", "kappa", "hurdle",
         "fidelity")


def merge(run_dirs: Sequence[str | Path], out: str | Path) -> Path:
    """Merge repeats into one run: all evaluations, the final populations, one front.

    Args:
        run_dirs: Run directories of repeats (same env, objectives, seeds, budget, evaluator).
        out: New run directory.

    Raises:
        ValueError: when the runs differ in a setting that makes scores incomparable.
    """
    if len(run_dirs) < 1:
        raise ConfigError("merge needs at least one run directory")
    stores = [RunStore.open(d) for d in run_dirs]
    try:
        evos = [open_run(s) for s in stores]
        if any(evo.config.fidelity is not None for evo in evos):
            raise ConfigError("cannot merge runs with a fidelity ladder: their fronts may "
                              "stand on different rungs")
        first = evos[0].config.to_dict()
        for d, evo in zip(run_dirs[1:], evos[1:]):
            cfg = evo.config.to_dict()
            for k in _SAME:
                if cfg[k] != first[k]:
                    raise ConfigError(f"cannot merge {d}: its {k} {cfg[k]!r} differs from "
                                     f"{first[k]!r} in {run_dirs[0]}")
        population = [ind for evo in evos for ind in evo.final_population]
        front = tools.ParetoFront(similar=lambda a, b: a.key == b.key)
        for evo in evos:
            front.update(list(evo.front))
        config = evos[0].config.with_(population=max(1, len(population)), generations=0,
                                      max_evaluations=None)
        merged = RunStore.create(out, config.to_dict())
        with merged:
            merged.set_meta("merged_from", [str(d) for d in run_dirs])
            for s in stores:
                merged.import_evaluations(s)
            log = {k: sum(r.get(k, 0) for evo in evos for r in evo.store.logbook())
                   for k in ("evals", "cache_hits", "invalid", "hurdle", "failed", "cpu_s")}
            log.update(gen=0, total_evals=log["evals"], front=len(front), runs=len(evos))

            def members(inds: Sequence[Any]) -> list[Member]:
                return [Member(graph_json=i.to_json(), key=i.key) for i in inds]

            merged.save_generation(0, {"population": members(population), "offspring": [],
                                       "front": members(front)}, None, log)
    finally:
        for s in stores:
            s.close()
    return Path(out)

