"""The cells of a paper reproduction (``metapg reproduce``) and their driver.

A **cell** is one evaluation record: (loss or baseline, env, protocol, budget,
hyperparameters, seed set). Cells live in a run store like any evaluation (phase
``reproduce``), so a table is a view over records (:mod:`metapg_gp.reports.reproduce`) and an
interrupted reproduction resumes without re-running a finished cell.

Rows (paper App. D tables, ``reports/data/reported_scores.csv``):

- ``sac``: warm-start SAC (the zoo's ``sac`` graph, alpha = 1);
- ``perf`` / ``gen``: the env's zoo best performer / best generalizer (``{env}_perf``,
  ``{env}_gen``) for Pendulum, Cartpole and Walker;
- ``hpt-perf`` / ``hpt-gen``: SB3's own SAC (learned alpha; the stand-in for ACME SAC) with
  the configuration of a ``metapg tune sb3-sac`` study that has the best adjusted performance /
  generalizability ("ACME SAC HPT Perf / Gen");
- for Ant and Humanoid: ``ant_perf``, ``humanoid_perf`` and ``sac``, and our readings
  ``ant_perf_at`` / ``humanoid_perf_at`` (no paper row).

The protocol study (:func:`protocol_study`) scores warm-start SAC under each episode-length
protocol of an env, beside a do-nothing policy's scores under the same protocol.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

from metapg_gp.errors import ConfigError
from metapg_gp.search.backends import Backend, SerialBackend
from metapg_gp.search.cache import CachedEvaluation, Outcome
from metapg_gp.search.config import VALIDATION_SEED_BASE
from metapg_gp.search.store import FILENAME, RunStore
from metapg_gp.search.tasks import DEFAULT_EVALUATOR, EvalSpec

PHASE = "reproduce"
FORMAT = "metapg-reproduce/1"


@dataclass(frozen=True)
class Row:
    """A row we can reproduce.

    Args:
        key: Row name on the command line (``sac``, ``perf``, ``gen``, ``hpt-perf``, ...).
        paper: The paper's algorithm label (a suffix is enough: ``Best performer``).
        loss: Zoo name of the graph (baselines: ``sac``, the loss SB3's SAC implements).
        algorithm: ``graph`` or a baseline (``sb3-sac``, ``sb3-ppo``).
        hyperparams: Hyperparameter overrides (a tuned configuration).
        selected_for: The score the paper selected the row for (its direction is checked
            against warm-start SAC on it), or None.
        note: Where the row comes from (shown under the table).
    """

    key: str
    paper: str
    loss: str
    algorithm: str = "graph"
    hyperparams: tuple[tuple[str, Any], ...] = ()
    selected_for: str | None = None
    note: str = ""


WARM_START = Row("sac", "Warm-start SAC", "sac")
BASELINE_ROWS = {"sb3-sac": "SB3 SAC (learned alpha) with the env's hyperparameters, untuned",
                 "sb3-ppo": "SB3 PPO with the env's hyperparameters that apply, untuned"}


def baseline_rows(names: Sequence[str]) -> list[Row]:
    """Untuned baseline rows (no paper value: the paper shows only tuned baselines)."""
    unknown = [n for n in names if n not in BASELINE_ROWS]
    if unknown:
        raise ConfigError(f"unknown baselines {unknown}; expected: {', '.join(BASELINE_ROWS)}")
    return [Row(n, f"{n} untuned", "sac", algorithm=n, note=BASELINE_ROWS[n]) for n in names]


def select_rows(paper_rows: Sequence[Row], baselines: Sequence[Row], wanted: Sequence[str],
                env: str) -> list[Row]:
    """The rows a reproduction trains: ``wanted`` among ``paper_rows`` (all when empty),
    then every baseline asked for, even when ``wanted`` leaves it out (``--rows sac
    --baselines sb3-ppo`` trains SAC and PPO: a baseline named on the command line is never
    dropped). A baseline named in ``wanted`` too keeps its place there.

    Raises:
        ConfigError: For a wanted row that is neither a paper row of ``env`` nor a baseline.
    """
    known = {r.key: r for r in [*paper_rows, *baselines]}
    missing = [w for w in wanted if w not in known]
    if missing:
        raise ConfigError(f"unknown or unavailable rows {missing} for {env}; available: "
                          f"{', '.join(known)} (hpt-* need --tuning)")
    chosen = [known[w] for w in wanted] if wanted else list(paper_rows)
    return chosen + [b for b in baselines if b not in chosen]


def default_rows(env: str, tuning: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None
                 ) -> list[Row]:
    """The paper rows that exist here for ``env``, and a pair of tuned rows per tuning.

    Args:
        env: ``pendulum``, ``cartpole``, ``walker``, ``ant`` or ``humanoid``.
        tuning: Tuned loss -> ``{"hpt-perf": {hyperparams}, "hpt-gen": {...}}`` of a
            ``metapg tune LOSS --env ENV`` study. ``sb3-sac``'s rows are the paper's "ACME
            SAC HPT Perf / Gen" (keys ``hpt-perf``, ``hpt-gen``); any other tuned loss gives
            rows ``LOSS-hpt-perf`` / ``LOSS-hpt-gen`` (the paper tunes only its baselines for
            these tables, so they have no paper value: do the evolved losses beat a tuned SAC?).
    """
    if env in ("ant", "humanoid"):
        rows = [Row("sac", "Warm-start SAC (HP tuned)", "sac",
                    note="warm-start SAC at the paper's Brax hyperparameters (not tuned)"),
                Row("ant_perf", "Ant performer", "ant_perf",
                    selected_for="f_perf_adj" if env == "ant" else None),
                Row("humanoid_perf", "Humanoid performer", "humanoid_perf",
                    selected_for="f_perf_adj" if env == "humanoid" else None),
                *(Row(f"{robot}_perf_at", f"{robot.title()} performer, policy term at ã_t",
                      f"{robot}_perf_at", note="our reading, not the printed equation: "
                      "min_i Q_i(s_t, ã_t) in the policy loss (no paper row)")
                  for robot in ("ant", "humanoid"))]
    else:
        rows = [WARM_START,
                Row("perf", "Best performer", f"{env}_perf", selected_for="f_perf_adj"),
                Row("gen", "Best generalizer", f"{env}_gen", selected_for="f_gen_adj")]
        if env == "walker":
            rows.append(Row("walker_gen_targ", "Best generalizer, target-critic bootstrap",
                            "walker_gen_targ", note="our reading, not the printed equation: "
                            "the critic bootstraps from Q_targ_i(s_{t+1}, ã_{t+1}) (no paper row)"))
    for loss, chosen in (tuning or {}).items():
        for key, label in (("hpt-perf", "ACME SAC HPT Perf"), ("hpt-gen", "ACME SAC HPT Gen")):
            if key not in chosen:
                continue
            hp = tuple(sorted(chosen[key].items()))
            if loss == "sb3-sac":
                rows.append(Row(key, label, "sac", algorithm="sb3-sac", hyperparams=hp,
                                note="SB3 SAC (learned alpha), configuration from metapg tune"))
            else:
                algorithm = loss if loss == "sb3-ppo" else "graph"
                rows.append(Row(f"{loss}-{key}", f"{loss} {key}",
                                "sac" if algorithm != "graph" else loss, algorithm=algorithm,
                                hyperparams=hp,
                                note=f"{loss} with its {key.upper()} configuration from "
                                     "metapg tune (no paper row)"))
    return rows


def default_seeds(n: int) -> tuple[int, ...]:
    """The meta-validation seeds 1000 .. 1000 + n - 1 (paper Sec. 4)."""
    if n < 1:
        raise ConfigError(f"--seeds must be at least 1, got {n}")
    return tuple(range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + n))


class Reproduction:
    """The cells of one env's reproduction, in a run store (created on first use).

    Args:
        run_dir: Run directory of the cells.
        env: The env.
        seeds: The seed set (the meta-validation seeds 1000, 1001, ... by default).
        budget: Budget name.
        protocol: Episode-length protocol (None: the env's paper protocol).
        kappa: Stability penalty of Eq. 3.
        backend: Where cells are evaluated.
        task: Task variant of the env (None: its default).
        seed_groups: Train the seeds of a row that the store does not hold yet as this many
            lockstep groups of consecutive seeds, each its own evaluation, run in parallel and
            kept as it finishes, the row's record merged from its groups
            (:mod:`metapg_gp.scoring.groups`; stored groups of any size are reused, so a row
            begun with one group count can be finished with another); 1 (default): all seeds
            in one process.
    """

    def __init__(self, run_dir: str | Path, env: str, seeds: Sequence[int], *,
                 budget: str = "paper", protocol: str | None = None, kappa: float = 1.0,
                 backend: Backend | None = None, task: str | None = None,
                 seed_groups: int = 1) -> None:
        from metapg_gp.scoring.budgets import get_budget
        from metapg_gp.scoring.groups import split_seeds

        split_seeds(seeds, seed_groups)  # one clear error for a bad count, before any store
        self.seed_groups = seed_groups

        spec = get_budget(budget).spec(env, task=task, protocol=protocol)
        self.env, self.seeds, self.budget, self.kappa = env, tuple(seeds), budget, kappa
        self.protocol, self.task = spec.protocol, task
        self.run_dir = Path(run_dir)
        self.backend = backend if backend is not None else SerialBackend()
        if (self.run_dir / FILENAME).exists():
            self.store = RunStore.open(self.run_dir)
        else:
            self.store = RunStore.create(self.run_dir, {"format": FORMAT, "env": env})

    def close(self) -> None:
        self.store.close()

    def __enter__(self) -> Reproduction:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def spec(self, row: Row, *, env: str | None = None, protocol: str | None = None) -> EvalSpec:
        """The evaluation of ``row``: no hurdle, one thread, the reproduction's settings."""
        options: dict[str, Any] = {"kappa": self.kappa, "hurdle": False, "threads": 1,
                                   "protocol": protocol or self.protocol}
        if self.task is not None:
            options["task"] = self.task
        if row.algorithm != "graph":
            options["algorithm"] = row.algorithm
        if row.hyperparams:
            options["hyperparams"] = dict(row.hyperparams)
        return EvalSpec(env=env or self.env, seeds=self.seeds, budget=self.budget,
                        evaluator=DEFAULT_EVALUATOR, phase=PHASE, options=options)

    def run(self, rows: Sequence[Row], on_item: Callable[[Outcome], None] | None = None,
            specs: Sequence[EvalSpec] | None = None,
            on_group: Callable[[Outcome], None] | None = None) -> list[Outcome]:
        """Evaluate the rows' cells not in the store yet (all in one batch, so the process
        and Ray backends run them in parallel); returns every row's outcome.

        Args:
            rows: The rows (none: nothing to do).
            on_item: Called with each outcome as it is known.
            specs: One evaluation per row (default: :meth:`spec` of each row).
            on_group: With seed groups, called with each group's outcome as it is known.
        """
        from metapg_gp.zoo import get_loss

        if not rows:
            return []
        specs = list(specs) if specs is not None else [self.spec(r) for r in rows]
        engine = CachedEvaluation(specs[0], store=self.store, map=self.backend.map)
        return self._run_grouped(engine, [get_loss(r.loss) for r in rows], specs, on_item,
                                 on_group)

    def _run_grouped(self, engine: CachedEvaluation, graphs: Sequence[Any],
                     specs: Sequence[EvalSpec], on_item: Callable[[Outcome], None] | None,
                     on_group: Callable[[Outcome], None] | None) -> list[Outcome]:
        """:meth:`run` with seed groups: each row's groups are planned over what the store
        holds (:func:`~metapg_gp.scoring.groups.plan_groups`: a row stored whole is read as
        it is, stored groups of any size are reused), the groups still to train go to the
        backend in one batch, and each row's record is merged from its groups in seed order."""
        from metapg_gp.scoring.groups import merge_seed_groups, plan_groups

        found: dict[tuple[int, tuple[int, ...]], Outcome | None] = {}

        def lookup(i: int, seeds: tuple[int, ...]) -> Outcome | None:
            if (i, seeds) not in found:  # each stored group is read once
                known = engine.prepare(graphs[i], generation=0,
                                       spec=replace(specs[i], seeds=seeds))
                found[(i, seeds)] = known if isinstance(known, Outcome) else None
            return found[(i, seeds)]

        def is_stored(i: int, seeds: tuple[int, ...]) -> bool:
            return lookup(i, seeds) is not None

        plans = [plan_groups(s.seeds, self.seed_groups, partial(is_stored, i))
                 for i, s in enumerate(specs)]
        flat = [(i, g) for i, plan in enumerate(plans) for g, stored in plan if not stored]
        grouped = any(len(plan) > 1 for plan in plans)  # else every row trains whole
        done = engine([graphs[i] for i, _ in flat],
                      specs=[replace(specs[i], seeds=g) for i, g in flat],
                      on_item=on_group if grouped else None)
        trained = {(i, g): o for (i, g), o in zip(flat, done, strict=True)}
        out = []
        for i, plan in enumerate(plans):
            mine = [trained[(i, g)] if (i, g) in trained else lookup(i, g) for g, _ in plan]
            parts = [o for o in mine if o is not None]
            if len(parts) == 1 and parts[0].record.seeds == list(specs[i].seeds):
                outcome = parts[0]  # stored or trained whole: the plain evaluation
            else:
                record = merge_seed_groups([o.record for o in parts], specs[i].kappa)
                source = "evaluated" if any(o.source == "evaluated" for o in parts) else "cache"
                outcome = Outcome(" + ".join(o.key for o in parts), record, source)
            if on_item is not None:
                on_item(outcome)
            out.append(outcome)
        return out


@dataclass(frozen=True)
class ProtocolCell:
    """Warm-start SAC under one episode-length protocol.

    Args:
        protocol: The protocol.
        outcome: Warm-start SAC's evaluation under it.
        do_nothing: f_perf and f_gen of a policy that always acts 0, under it.
    """

    protocol: str
    outcome: Outcome
    do_nothing: dict[str, float]


def protocol_study(repro: Reproduction, protocols: Sequence[str],
                   on_item: Callable[[Outcome], None] | None = None) -> list[ProtocolCell]:
    """Warm-start SAC under each protocol (one batch through the reproduction's backend;
    finished cells come from its store) and the do-nothing policy's scores under each, on the
    reproduction's seeds and its budget's evaluation episodes.

    Args:
        repro: The reproduction (env, seeds, budget, store, backend).
        protocols: Protocol names of the env.
        on_item: Called with each outcome as it is known.
    """
    from metapg_gp.scoring.budgets import get_budget
    from metapg_gp.scoring.do_nothing import do_nothing_scores

    specs = [repro.spec(WARM_START, protocol=p) for p in protocols]
    outcomes = repro.run([WARM_START] * len(protocols), on_item=on_item, specs=specs)
    episodes = get_budget(repro.budget).eval_episodes
    return [ProtocolCell(p, o, do_nothing_scores(repro.env, p, repro.seeds, episodes))
            for p, o in zip(protocols, outcomes, strict=True)]
