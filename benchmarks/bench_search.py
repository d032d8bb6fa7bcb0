"""Search at scale: generational vs asynchronous NSGA-II, and NSGA-II against simpler searches.

Run: ``python benchmarks/bench_search.py`` or ``metapg bench search`` (``--part schedules``,
``ray`` or ``methods``; ``--out DIR`` writes the tables, JSON and plots there).

# what is measured
- ``schedules``: the quick Pendulum preset (real ``evaluate``) on the process backend with
  ``workers`` workers, the paper's generational Algorithm 1 against ``--schedule async``, each
  for the same wall time (``minutes``; a run stops at its first generation boundary after it,
  the async one then lets its offspring in flight finish): trained evaluations per wall-hour,
  worker utilization (CPU-seconds of the evaluations / (wall time x workers)), and the front's
  hypervolume (reference 0, 0) at the last logbook row within the common wall time.
- ``ray``: a Ray local cluster of ``ray_workers`` workers and a stand-in evaluator
  (``metapg_gp.scoring.surrogate:mixed_evaluate``) whose durations follow a measured mix of
  hurdle rejections and full evaluations (``mix``: rejection fraction, seconds of a
  rejection, seconds of a full evaluation; times scaled down so the part runs in minutes;
  utilization does not depend on the scale): utilization and evaluations per wall-hour of both
  schedules, after an untimed 20 s warm-up that starts Ray's worker processes. The driver
  (mutation, fingerprints, selection) needs a free core: on a loaded machine it, not the
  schedule, sets the rate.
- ``methods``: on the quick Pendulum preset, NSGA-II (generational, the paper's), NSGA-II
  with ``--remutate`` (an offspring whose fingerprint is already in the population is mutated
  again, up to ``remutate`` times), random search (independent App. B mutants of the padded
  SAC warm start, no selection) and regularized evolution (Real et al. 2019, the
  predecessor's method, Co-Reyes et al. 2021: aging population, tournament of
  ``tournament`` on the sum of the two objectives, oldest removed; batched by
  ``population`` children), ``repeats`` runs each of ``evaluations`` trained evaluations:
  the front's hypervolume against trained evaluations, mean and range over repeats.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.settings import command, parse_settings


@dataclasses.dataclass
class Args:
    """Benchmark settings."""

    part: str = ""
    """schedules, ray or methods (empty: all)"""
    minutes: float = 8.0
    """wall time per schedule (schedules part)"""
    workers: int = 2
    """process-backend workers (schedules and methods parts)"""
    population: int = 12
    """NSGA-II population (and regularized evolution's batch of children)"""
    seed: int = 0
    """run seed (repeat k of the methods part uses seed + k)"""
    ray_workers: int = 8
    """Ray workers (ray part)"""
    ray_minutes: float = 1.5
    """wall time per schedule (ray part)"""
    mix: str = "0.77,0.6,6.0"
    """rejection fraction, seconds per rejection, seconds per full evaluation (ray part)"""
    repeats: int = 3
    """runs per method (methods part)"""
    evaluations: int = 40
    """trained evaluations per run (methods part)"""
    tournament: int = 4
    """regularized evolution's tournament size (methods part)"""
    remutate: int = 3
    """re-mutation tries of the nsga2-remutate method (methods part)"""
    evaluator: str = ""
    """evaluator import path, schedules and methods parts (empty: the real evaluate)"""
    out: str = ""
    """folder for the tables, JSON and plots (empty: print only)"""


PARTS = ("schedules", "ray", "methods")


class _WallClock:
    """Stops a run at its first generation boundary after ``seconds``."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.start = time.monotonic()

    def on_start(self, evo: Any) -> None:
        self.start = time.monotonic()

    def on_record(self, evo: Any, outcome: Any) -> None:
        if time.monotonic() - self.start > self.seconds:
            evo.request_stop()

    def on_generation(self, evo: Any, record: dict[str, Any]) -> None:
        self.on_record(evo, None)

    def on_end(self, evo: Any) -> None:
        pass


def _open_ended(preset: Any, **overrides: Any) -> Any:
    """``preset``'s config with ``overrides`` and no generation limit: a run ends at its wall
    time or evaluation budget (``Preset.config`` ignores ``generations=None`` and would keep
    the preset's 5 generations)."""
    return preset.config(**overrides).with_(generations=None)


def _run(config: Any, backend: Any, seconds: float | None = None,
         kind: type | None = None) -> dict[str, Any]:
    from metapg_gp.search.schedule import loop_class
    from metapg_gp.search.store import RunStore

    with tempfile.TemporaryDirectory() as d:
        store = RunStore.create(Path(d) / "run", config.to_dict())
        callbacks = [] if seconds is None else [_WallClock(seconds)]
        loop = (kind or loop_class(config))(config, store=store, backend=backend,
                                            callbacks=callbacks)
        start = time.monotonic()
        loop.run()
        wall = time.monotonic() - start
        log = store.logbook()
        store.close()
    return {"wall_s": wall, "log": log, "workers": backend.workers_count}


def _summary(res: dict[str, Any], common_s: float | None = None) -> dict[str, float]:
    log = res["log"]
    evals = sum(r["evals"] for r in log)
    cpu = sum(r["cpu_s"] for r in log)
    wall = res["wall_s"]
    hv = log[-1]["hypervolume"] if log else 0.0
    if common_s is not None:
        elapsed, hv = 0.0, 0.0
        for r in log:
            elapsed += r["wall_s"]
            if elapsed <= common_s:
                hv = r["hypervolume"]
    return {"evaluations": evals, "wall_s": wall, "evals_per_wall_hour": evals / wall * 3600,
            "utilization": cpu / (wall * res["workers"]),
            "utilization_steady": _steady_utilization(log, res["workers"]), "hypervolume": hv}


def _steady_utilization(log: list[dict[str, Any]], workers: int) -> float:
    """Utilization over the logbook rows between the first (the initial population's batch)
    and the last (the drain after the stop, when in-flight evaluations finish on fewer
    workers): the steady state of a run; the whole-run figure over all rows if fewer than 3."""
    rows = log[1:-1] if len(log) >= 3 else log
    wall = sum(r["wall_s"] for r in rows)
    return sum(r["cpu_s"] for r in rows) / (wall * workers) if wall > 0 else 0.0


def bench_schedules(args: Args) -> dict[str, Any]:
    from metapg_gp.search.backends import ProcessBackend
    from metapg_gp.search.presets import get_preset

    out = {}
    for schedule in ("generational", "async"):
        cfg = _open_ended(get_preset("pendulum-quick"),
            seed=args.seed, population=args.population,
            max_evaluations=100_000, schedule=schedule, evaluator=args.evaluator or None)
        with ProcessBackend(args.workers) as backend:
            out[schedule] = _run(cfg, backend, args.minutes * 60)
    common = min(r["wall_s"] for r in out.values())
    return {k: {**_summary(v, common), "log": v["log"]} for k, v in out.items()}


def bench_ray(args: Args) -> dict[str, Any]:
    from metapg_gp.scoring.surrogate import MIX_VAR
    from metapg_gp.search.backends import RayBackend
    from metapg_gp.search.presets import get_preset

    os.environ[MIX_VAR] = args.mix  # read by the workers of the local cluster
    out = {}
    with RayBackend(args.ray_workers) as backend:
        # warm-up, not timed: Ray starts its worker processes (each imports torch) on first use
        warm = _open_ended(get_preset("pendulum-quick"),
            seed=args.seed + 1, population=args.population,
            max_evaluations=100_000, schedule="async",
            evaluator="metapg_gp.scoring.surrogate:mixed_evaluate")
        _run(warm, backend, 20.0)
        for schedule in ("generational", "async"):
            cfg = _open_ended(get_preset("pendulum-quick"),
                seed=args.seed, population=args.population,
                max_evaluations=100_000, schedule=schedule,
                evaluator="metapg_gp.scoring.surrogate:mixed_evaluate")
            out[schedule] = _run(cfg, backend, args.ray_minutes * 60)
    return {k: _summary(v) for k, v in out.items()}


# ---------------------------------------------------------------------------- methods
def _method_classes() -> dict[str, type]:
    from metapg_gp.genome.sampling import pad
    from metapg_gp.search.evolve import Evolution
    from metapg_gp.search.loop import as_individual
    from metapg_gp.zoo import get_loss

    class RandomSearch(Evolution):
        """Independent mutants of the padded warm start; no selection."""

        def step(self) -> None:
            self.generation += 1
            warm = get_loss(self.config.warm_start)
            self.offspring = [self._mutate(as_individual(self.Individual,
                                                         pad(warm, self.rng, self.config.max_size)))
                              for _ in range(self.config.population)]
            self.evaluate(self.offspring)
            self._end_generation()

    class RegularizedEvolution(Evolution):
        """Aging evolution: tournaments on the sum of the objectives; the oldest leave."""

        tournament = 4

        def _score(self, ind: Any) -> float:
            return sum(w * v for (_, w), v in zip(self.config.objectives, ind.fitness.values,
                                                  strict=True))

        def step(self) -> None:
            self.generation += 1
            ageing = self.population + self.offspring  # oldest first
            parents = [max(self.rng.sample(ageing, min(self.tournament, len(ageing))),
                           key=self._score) for _ in range(self.config.population)]
            children = [self._mutate(p) for p in parents]
            self.evaluate(children)
            self.population = ageing[len(children):]
            self.offspring = children
            self._end_generation()

    return {"nsga2": Evolution, "nsga2-remutate": Evolution, "random": RandomSearch,
            "regularized": RegularizedEvolution}


def bench_methods(args: Args) -> dict[str, Any]:
    from metapg_gp.search.backends import ProcessBackend
    from metapg_gp.search.presets import get_preset

    classes = _method_classes()
    classes["regularized"].tournament = args.tournament
    out: dict[str, list[dict[str, Any]]] = {m: [] for m in classes}
    for repeat in range(args.repeats):
        for name, cls in classes.items():
            cfg = _open_ended(get_preset("pendulum-quick"),
                seed=args.seed + repeat, population=args.population,
                max_evaluations=args.evaluations, evaluator=args.evaluator or None,
                remutate=args.remutate if name == "nsga2-remutate" else 0)
            random.seed(repeat)
            with ProcessBackend(args.workers) as backend:
                res = _run(cfg, backend, kind=cls)
            out[name].append({"log": res["log"], "wall_s": res["wall_s"]})
    return out


def _hv_at(log: list[dict[str, Any]], evals: float) -> float:
    total, hv = 0.0, 0.0
    for r in log:
        total += r["evals"]
        if total <= evals:
            hv = r["hypervolume"]
    return hv


def format_part(name: str, res: dict[str, Any], args: Args) -> str:
    if name in ("schedules", "ray"):
        g, a = res["generational"], res["async"]
        what = (f"process backend, {args.workers} workers, quick Pendulum preset, "
                f"{args.minutes:g} min each" if name == "schedules" else
                f"Ray local cluster, {args.ray_workers} workers, stand-in mix {args.mix}")
        lines = [what, f"{'schedule':<14}{'evals':>7}{'evals/wall-h':>14}{'utilization':>13}"
                       f"{'steady':>9}{'hypervolume':>13}"]
        for k, r in (("generational", g), ("async", a)):
            lines.append(f"{k:<14}{r['evaluations']:>7.0f}{r['evals_per_wall_hour']:>14.0f}"
                         f"{100 * r['utilization']:>12.1f}%"
                         f"{100 * r.get('utilization_steady', 0.0):>8.1f}%"
                         f"{r['hypervolume']:>13.4f}")
        lines.append("utilization: CPU-s of evaluations / (wall x workers) over the run; steady: "
                     "without the first logbook row (initial population) and the last (drain)")
        ratio = a["evals_per_wall_hour"] / max(g["evals_per_wall_hour"], 1e-9)
        lines.append(f"async / generational: {ratio:.2f}x evaluations per wall-hour")
        return "\n".join(lines)
    lines = [f"methods on the quick Pendulum preset, {args.repeats} repeats x "
             f"{args.evaluations} trained evaluations: front hypervolume (reference 0, 0), "
             "mean [min, max] over repeats"]
    marks = sorted({max(1, round(args.evaluations * f)) for f in (0.25, 0.5, 0.75, 1.0)})
    lines.append(f"{'method':<14}" + "".join(f"{'@' + str(m):>24}" for m in marks))
    for method, runs in res.items():
        cells = []
        for m in marks:
            hv = [_hv_at(r["log"], m) for r in runs]
            cells.append(f"{sum(hv) / len(hv):.4f} [{min(hv):.4f}, {max(hv):.4f}]")
        lines.append(f"{method:<14}" + "".join(f"{c:>24}" for c in cells))
    return "\n".join(lines)


def _plot_methods(res: dict[str, Any], path: Path, args: Args) -> Path:
    import numpy as np

    from metapg_gp.reports.plots import new_figure, save_figure

    fig = new_figure(1, width=6.0)
    ax = fig.add_subplot(1, 1, 1)
    grid = np.arange(0, args.evaluations + 1)
    for i, (method, runs) in enumerate(res.items()):
        curves = np.array([[_hv_at(r["log"], x) for x in grid] for r in runs])
        ax.plot(grid, curves.mean(axis=0), color=f"C{i}", lw=1.5,
                label=f"{method} (mean of {len(runs)})")
        ax.fill_between(grid, curves.min(axis=0), curves.max(axis=0), color=f"C{i}", alpha=0.15)
    ax.set_xlabel("trained evaluations")
    ax.set_ylabel("front hypervolume (reference 0, 0)")
    ax.set_title("quick Pendulum preset: band = min..max over repeats", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    args = parse_settings(Args, argv, __doc__)
    if args.part and args.part not in PARTS:
        raise SystemExit(f"--part must be one of {', '.join(PARTS)}, got {args.part!r}")
    fns = {"schedules": bench_schedules, "ray": bench_ray, "methods": bench_methods}
    results: dict[str, Any] = {}
    for name in PARTS:
        if not args.part or args.part == name:
            results[name] = fns[name](args)
            print(format_part(name, results[name], args), flush=True)
    rerun = command("bench_search", args)
    print(f"command: {rerun}")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for name, res in results.items():
            (out / f"search-{name}.json").write_text(json.dumps(res, indent=1) + "\n")
            (out / f"search-{name}.txt").write_text(format_part(name, res, args) +
                                                     f"\ncommand: {rerun}\n")
        if "methods" in results:
            print(f"wrote {_plot_methods(results['methods'], out / 'search-methods.png', args)}")
        if "schedules" in results:
            from metapg_gp.reports.plots import plot_hypervolume

            plot_hypervolume({k: v["log"] for k, v in results["schedules"].items()},
                             out / "search-schedules.png",
                             title=f"quick Pendulum preset, {args.workers} workers")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
