"""Reproducing the paper's tables and figures with this code (DESIGN.md "Milestone 2").

A **cell** is one evaluation record: (loss or baseline, env, protocol, budget,
hyperparameters, seed set). Cells live in a run store like any evaluation (phase
``reproduce``), so a table is a view over records and an interrupted reproduction resumes
without re-running a finished cell. A row of a table compares our mean over seeds, with a 95 %
percentile-bootstrap interval, to the paper's value, and says whether the paper's direction
holds: an evolved loss above warm-start SAC on the score it was selected for.

Rows (paper App. D tables, ``reports/data/reported_scores.csv``):

- ``sac``: warm-start SAC (the zoo's ``sac`` graph, alpha = 1);
- ``perf`` / ``gen``: the env's zoo best performer / best generalizer (``{env}_perf``,
  ``{env}_gen``) for Pendulum, Cartpole and Walker;
- ``hpt-perf`` / ``hpt-gen``: SB3's own SAC (learned alpha; the stand-in for ACME SAC) with
  the configuration of a ``metapg tune sb3-sac`` study that has the best adjusted performance /
  generalizability ("ACME SAC HPT Perf / Gen");
- for Ant and Humanoid: ``ant_perf``, ``humanoid_perf`` and ``sac``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from metapg_gp.errors import ConfigError
from metapg_gp.reports.paper import Reported, paper_row
from metapg_gp.scoring.records import EvalResult, Status
from metapg_gp.search.backends import Backend, SerialBackend
from metapg_gp.search.cache import CachedEvaluation, Outcome
from metapg_gp.search.config import VALIDATION_SEED_BASE
from metapg_gp.search.store import RunStore
from metapg_gp.search.tasks import DEFAULT_EVALUATOR, EvalSpec

PHASE = "reproduce"
FORMAT = "metapg-reproduce/1"
METRICS = ("f_perf", "f_perf_adj", "f_gen", "f_gen_adj")
BOOTSTRAP_SAMPLES = 10_000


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


BASELINE_ROWS = {"sb3-sac": "SB3 SAC (learned alpha) with the env's hyperparameters, untuned",
                 "sb3-ppo": "SB3 PPO with the env's hyperparameters that apply, untuned"}


def baseline_rows(names: Sequence[str]) -> list[Row]:
    """Untuned baseline rows (no paper value: the paper shows only tuned baselines)."""
    unknown = [n for n in names if n not in BASELINE_ROWS]
    if unknown:
        raise ConfigError(f"unknown baselines {unknown}; expected: {', '.join(BASELINE_ROWS)}")
    return [Row(n, f"{n} untuned", "sac", algorithm=n, note=BASELINE_ROWS[n]) for n in names]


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
                    selected_for="f_perf_adj" if env == "humanoid" else None)]
    else:
        rows = [Row("sac", "Warm-start SAC", "sac"),
                Row("perf", "Best performer", f"{env}_perf", selected_for="f_perf_adj"),
                Row("gen", "Best generalizer", f"{env}_gen", selected_for="f_gen_adj")]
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


@dataclass
class Cell:
    """A row's evaluation record and the statistics of a table line."""

    row: Row
    record: EvalResult
    paper: Reported | None
    ours: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    """metric -> (value, 95 % interval low, high)."""


def bootstrap(per_seed: Sequence[float], *, kappa: float | None = None,
              samples: int = BOOTSTRAP_SAMPLES, seed: int = 0) -> tuple[float, float, float]:
    """The mean (or ``mean - kappa * std`` with ``kappa``) over seeds and its 95 % percentile
    bootstrap interval (seeds resampled with replacement; a fixed generator, so tables are
    reproducible). Identical seeds give a point."""
    x = np.asarray(per_seed, dtype=np.float64)

    def stat(a: np.ndarray) -> np.ndarray:
        m = a.mean(axis=-1)
        return m if kappa is None else m - kappa * a.std(axis=-1)

    value = float(stat(x))
    rng = np.random.default_rng(seed)
    draws = stat(x[rng.integers(0, len(x), size=(samples, len(x)))])
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return value, float(lo), float(hi)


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
    """

    def __init__(self, run_dir: str | Path, env: str, seeds: Sequence[int], *,
                 budget: str = "paper", protocol: str | None = None, kappa: float = 1.0,
                 backend: Backend | None = None, task: str | None = None) -> None:
        from metapg_gp.scoring.budgets import get_budget

        spec = get_budget(budget).spec(env, task=task, protocol=protocol)
        self.env, self.seeds, self.budget, self.kappa = env, tuple(seeds), budget, kappa
        self.protocol, self.task = spec.protocol, task
        self.run_dir = Path(run_dir)
        self.backend = backend if backend is not None else SerialBackend()
        if (self.run_dir / "run.sqlite").exists():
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

    def run(self, rows: Sequence[Row], on_item: Any = None,
            specs: Sequence[EvalSpec] | None = None) -> list[Outcome]:
        """Evaluate the rows' cells not in the store yet (all in one batch, so the process
        and Ray backends run them in parallel); returns every row's outcome.

        Args:
            rows: The rows.
            on_item: Called with each outcome as it is known.
            specs: One evaluation per row (default: :meth:`spec` of each row).
        """
        from metapg_gp.zoo import get_loss

        specs = list(specs) if specs is not None else [self.spec(r) for r in rows]
        engine = CachedEvaluation(specs[0], store=self.store, map=self.backend.map)
        return engine([get_loss(r.loss) for r in rows], specs=specs, on_item=on_item)


def score_cell(row: Row, record: EvalResult, paper: Reported | None, kappa: float) -> Cell:
    """One table cell: ``record``'s statistics (mean or mean - kappa * std, with a bootstrap
    interval, per metric) beside the paper's row ``paper``."""
    cell = Cell(row, record, paper)
    if not record.status.failed:
        for m in METRICS:
            xs = record.per_seed.get(m.removesuffix("_adj"))
            if xs:
                cell.ours[m] = bootstrap(xs, kappa=kappa if m.endswith("_adj") else None)
    return cell


def cells(rows: Sequence[Row], outcomes: Sequence[Outcome], env: str,
          kappa: float) -> list[Cell]:
    """Table cells: each row's record with its statistics and the paper's row."""
    out = []
    for row, o in zip(rows, outcomes, strict=True):
        try:
            paper = paper_row(env, row.paper)
        except ConfigError:
            paper = None
        out.append(score_cell(row, o.record, paper, kappa))
    return out


def instability(cell: Cell, reference: Cell | None) -> dict[str, float]:
    """sigma / sigma_WS of our f_perf and f_gen against warm-start SAC's on the same seeds."""
    if reference is None or cell.record.status.failed or reference.record.status.failed:
        return {}
    out = {}
    for m in ("f_perf", "f_gen"):
        s, ref = np.std(cell.record.per_seed[m]), np.std(reference.record.per_seed[m])
        out[f"instability_{m[2:]}"] = float(s / ref) if ref > 0 else math.inf
    return out


def direction(cell: Cell, reference: Cell | None) -> str:
    """``"holds"``, ``"does not hold"`` or ``""``: is the row above warm-start SAC on the
    score it was selected for, as in the paper?"""
    m = cell.row.selected_for
    if m is None or reference is None or cell.paper is None or m not in cell.ours \
            or m not in reference.ours:
        return ""
    ref_paper = paper_row(cell.record.env, reference.row.paper)
    paper_up = getattr(cell.paper, m) > getattr(ref_paper, m)
    ours_up = cell.ours[m][0] > reference.ours[m][0]
    word = "above" if paper_up else "below"
    return f"{'holds' if ours_up == paper_up else 'does not hold'} ({word} SAC on {m})"


def _fmt(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3f}"


def table_rows(table: Sequence[Cell]) -> list[dict[str, str]]:
    """One dict per row: ours, the paper's and the difference for every metric."""
    ref = next((c for c in table if c.row.key == "sac"), None)
    out = []
    for c in table:
        line = {"row": c.row.key, "paper row": c.paper.algorithm if c.paper else "—",
                "status": f"failed ({c.record.status.value})" if c.record.status.failed
                else "ok"}
        for m in METRICS:
            p = getattr(c.paper, m) if c.paper else None
            line[f"{m} paper"] = _fmt(p)
            if m in c.ours:
                v, lo, hi = c.ours[m]
                line[f"{m} ours"] = f"{v:.3f} [{lo:.3f}, {hi:.3f}]"
                line[f"{m} Δ"] = "—" if p is None else f"{v - p:+.3f}"
            else:
                line[f"{m} ours"], line[f"{m} Δ"] = "—", "—"
        inst = instability(c, ref)
        for m in ("instability_perf", "instability_gen"):
            p = getattr(c.paper, m) if c.paper else None
            line[f"{m} ours"] = _fmt(inst.get(m))
            line[f"{m} paper"] = _fmt(p)
        line["paper's direction"] = direction(c, ref)
        out.append(line)
    return out


def markdown(lines: Sequence[Mapping[str, str]], title: str, notes: Sequence[str] = ()) -> str:
    """The table as Markdown (ours as mean [95 % bootstrap interval] over seeds)."""
    cols = list(dict.fromkeys(k for ln in lines for k in ln))
    head = "| " + " | ".join(cols) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = ["| " + " | ".join(ln.get(c, "") for c in cols) + " |" for ln in lines]
    return "\n".join([f"### {title}", "", head, sep, *body, "", *[f"- {n}" for n in notes]])


def write_table(lines: Sequence[Mapping[str, str]], out: Path, stem: str, title: str,
                notes: Sequence[str] = ()) -> list[Path]:
    """``stem.csv`` and ``stem.md`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    cols = list(dict.fromkeys(k for ln in lines for k in ln))
    with open(out / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(lines)
    (out / f"{stem}.md").write_text(markdown(lines, title, notes) + "\n")
    return [out / f"{stem}.csv", out / f"{stem}.md"]


def default_seeds(n: int) -> tuple[int, ...]:
    """The meta-validation seeds 1000 .. 1000 + n - 1 (paper Sec. 4)."""
    if n < 1:
        raise ConfigError(f"--seeds must be at least 1, got {n}")
    return tuple(range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + n))


def figures(table: Sequence[Cell], out: Path, env: str) -> list[Path]:
    """The paper's figures from the cells: perturbation curves, training curves and, where
    logged, entropy and actor gradient norm (best generalizer against SAC)."""
    from metapg_gp.envs import get_env_spec
    from metapg_gp.reports.plots import (
        plot_diagnostics,
        plot_perturbations,
        plot_training_curves,
        title_of,
    )

    ok = [c for c in table if not c.record.status.failed]
    if not ok:
        return []
    rec = ok[0].record
    title = title_of(env, rec.seeds, rec.budget, rec.protocol)
    names = {c.row.key: f"{c.row.loss if c.row.algorithm == 'graph' else c.row.algorithm}"
                        f" ({c.row.key})" for c in ok}
    spec = get_env_spec(env)
    paths = [plot_perturbations({names[c.row.key]: c.record.extra.get("per_config") or {}
                                 for c in ok}, out / f"{env}-perturbation.png", title=title,
                                train_config=spec.train_config, n_seeds=len(rec.seeds),
                                env=env),
             plot_training_curves({names[c.row.key]: c.record.extra.get("curves") or []
                                   for c in ok}, out / f"{env}-training.png", title=title)]
    logs = {names[c.row.key]: c.record.extra["diagnostics"] for c in ok
            if c.row.key in ("sac", "gen")
            and (c.record.extra.get("diagnostics") or {}).get("updates")}
    if logs:
        paths.append(plot_diagnostics(logs, out / f"{env}-entropy-gradnorm.png", title=title))
    return paths


def summary_json(table: Sequence[Cell]) -> str:
    """The cells' settings and per-seed scores as JSON (for the notebook)."""
    return json.dumps([{"row": c.row.key, "loss": c.row.loss, "algorithm": c.row.algorithm,
                        "hyperparams": dict(c.row.hyperparams), "status": c.record.status.value,
                        "env": c.record.env, "seeds": c.record.seeds,
                        "budget": c.record.budget, "protocol": c.record.protocol,
                        "kappa": c.record.kappa, "per_seed": c.record.per_seed,
                        "scores": c.record.scores, "wall_time_s": c.record.wall_time,
                        "cpu_s": c.record.extra.get("cpu_s"),
                        "per_config": c.record.extra.get("per_config"),
                        "error": c.record.error} for c in table], indent=1)


def ok_status(record: EvalResult) -> bool:
    return record.status is Status.OK


# ---------------------------------------------------------------------------- protocol study
def do_nothing_scores(env: str, protocol: str, seeds: Sequence[int],
                      episodes: int) -> dict[str, float]:
    """f_perf and f_gen of a policy that always acts 0 (the zero torque, the middle of the
    action range), under ``protocol``: the floor a protocol puts under every score."""
    from metapg_gp.envs import get_env_spec
    from metapg_gp.envs.grid import evaluate_policy_grid
    from metapg_gp.scoring import fitness

    spec = get_env_spec(env, protocol=protocol)
    grid = spec.grid_configs()
    configs = [spec.config()] + [cfg for _, _, cfg in grid]
    act_dim = int(np.prod(spec.make(seed=0).action_space.shape or (1,)))

    def zero(obs: np.ndarray) -> np.ndarray:
        return np.zeros(obs.shape[:-1] + (act_dim,), dtype=np.float32)

    norm = spec.normalize(evaluate_policy_grid(zero, spec, configs, episodes, list(seeds),
                                               n_policies=len(seeds), max_batch=2048))
    by_param: dict[str, list[int]] = {}
    for k, (param, _, _) in enumerate(grid, start=1):
        by_param.setdefault(param, []).append(k)
    gen = fitness.f_gen({p: norm[:, idx] for p, idx in by_param.items()})
    return {"f_perf": float(fitness.f_perf(norm[:, 0]).mean()), "f_gen": float(gen.mean())}


def protocol_lines(env: str, protocols: Sequence[str], outcomes: Sequence[Outcome],
                   seeds: Sequence[int], kappa: float, episodes: int) -> list[dict[str, str]]:
    """One line per protocol: warm-start SAC's scores, their distance to the paper's
    warm-start row, and a do-nothing policy's scores."""
    paper = paper_row(env, "Warm-start SAC")
    assert paper.f_perf is not None and paper.f_gen is not None
    out = []
    for proto, o in zip(protocols, outcomes, strict=True):
        rec = o.record
        line = {"protocol": proto, "status": "ok"}
        if rec.status.failed:
            line["status"] = f"failed ({rec.status.value}: {(rec.error or '').splitlines()[0]})"
        else:
            for m in METRICS:
                v, lo, hi = bootstrap(rec.per_seed[m.removesuffix("_adj")],
                                      kappa=kappa if m.endswith("_adj") else None)
                line[m] = f"{v:.3f} [{lo:.3f}, {hi:.3f}]"
            dist = math.hypot(rec.scores["f_perf"] - paper.f_perf,
                              rec.scores["f_gen"] - paper.f_gen)
            line["distance to paper"] = f"{dist:.3f}"
            line["CPU-s"] = f"{rec.extra.get('cpu_s', math.nan):.0f}"
        nothing = do_nothing_scores(env, proto, seeds, episodes)
        line["do-nothing f_perf"] = f"{nothing['f_perf']:.3f}"
        line["do-nothing f_gen"] = f"{nothing['f_gen']:.3f}"
        out.append(line)
    dists = [float(ln["distance to paper"]) for ln in out if "distance to paper" in ln]
    for ln in out:
        if dists and ln.get("distance to paper") == f"{min(dists):.3f}":
            ln["closest"] = "yes"
    return out
