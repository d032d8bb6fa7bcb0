"""The paper's transfer tables (App. E.4, ``tab:benchmark_*``) measured by this code.

For an env ENV (RWRL Cartpole, RWRL Walker or Gym Pendulum) the rows are the best performer
and the best generalizer evolved on each *other* env (the zoo's ``{other}_perf`` and
``{other}_gen``) and SB3's SAC with its defaults (learned alpha; the stand-in for the paper's
"ACME SAC"), each hyperparameter-tuned on ENV (``metapg tune LOSS --env ENV``), then re-scored
on the meta-validation seeds under its two tuned configurations, HPT Perf and HPT Gen
(App. E.3), beside the paper's stability-adjusted scores under the same two configurations
(``reports/data/reported_transfer.csv``).

Each loss's tuning is found by name under a root: ``ROOT/<loss>-<env>``
(:func:`metapg_gp.search.tuning.config.run_dir_name`; ``runs/tune`` by default, where
``metapg tune`` writes). A row whose tuning is missing, is of something else, or has no
successful trial yet is shown as "not tuned yet" rather than failing the table. The tuned
rows (:func:`ready_rows`) are cells of a :class:`~metapg_gp.search.cells.Reproduction` (phase
``reproduce``, as ``metapg reproduce scores``), so an interrupted transfer reproduction
resumes without re-training a finished cell; the table has the same format as ``metapg
reproduce scores``.

The paper's grey row (the loss evolved on ENV itself, tuned on ENV) is not a transfer and
is left to ``metapg reproduce scores``; its numbers are quoted in the table's notes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from metapg_gp.errors import ConfigError
from metapg_gp.reports.paper import Reported, ReportedTransfer, reported_transfer
from metapg_gp.reports.reproduce import (
    SCORES,
    Cell,
    compare,
    direction,
    score_cell,
    table_notes,
    table_rows,
)
from metapg_gp.scoring import stats
from metapg_gp.scoring.records import EvalResult, Status
from metapg_gp.search.cache import Outcome
from metapg_gp.search.cells import Reproduction, Row
from metapg_gp.search.store import StoreError
from metapg_gp.search.tuning.config import run_dir_name
from metapg_gp.search.tuning.results import CHOICES
from metapg_gp.search.tuning.study import load

TRANSFER_ENVS = ("cartpole", "walker", "pendulum")  # the paper's order of rows
BASELINE = "sb3-sac"
DEFAULT_ROOT = "runs/tune"


@dataclass(frozen=True)
class Candidate:
    """A loss moved to another env.

    Args:
        loss: Zoo name of the graph, or ``sb3-sac``.
        label: The paper's row label (``Walker Perf.``, ``ACME SAC``).
    """

    loss: str
    label: str


@dataclass(frozen=True)
class Planned:
    """One line of a transfer table: a candidate under one of its tuned configurations.

    Args:
        candidate: The loss.
        choice: ``hpt-perf`` or ``hpt-gen``.
        row: The reproduction row (the tuned hyperparameters; none when not tuned).
        paper: The paper's numbers for it (f_perf_adj and f_gen_adj only), or None.
        tuning_dir: Where its tuning is looked for.
        missing: Why it cannot be scored yet ("not tuned yet ..."), or None.
    """

    candidate: Candidate
    choice: str
    row: Row
    paper: Reported | None
    tuning_dir: Path
    missing: str | None = None


def candidates(env: str) -> list[Candidate]:
    """The rows of ``env``'s transfer table: each other env's best performer and best
    generalizer, then SB3 SAC.

    Raises:
        ConfigError: one line for an env without a transfer table.
    """
    if env not in TRANSFER_ENVS:
        raise ConfigError(f"the paper has transfer tables for {', '.join(TRANSFER_ENVS)}, "
                          f"not {env!r}")
    out = []
    for other in TRANSFER_ENVS:
        if other != env:
            out += [Candidate(f"{other}_perf", f"{other.capitalize()} Perf."),
                    Candidate(f"{other}_gen", f"{other.capitalize()} Gen.")]
    return [*out, Candidate(BASELINE, "ACME SAC")]


def paper_transfer(env: str, label: str) -> ReportedTransfer | None:
    """The paper's transfer row ``label`` of ``env``'s table (None if it has none)."""
    return next((r for r in reported_transfer() if r.env == env and r.algorithm == label), None)


def _paper(env: str, candidate: Candidate, choice: str, choice_label: str) -> Reported | None:
    r = paper_transfer(env, candidate.label)
    if r is None:
        return None
    perf, gen = r.perf_config if choice == "hpt-perf" else r.gen_config
    return Reported(table=r.table, env=env, algorithm=f"{candidate.label}, {choice_label}",
                    f_perf_adj=perf, f_gen_adj=gen)


def _tuned(candidate: Candidate, env: str, where: Path) -> tuple[dict[str, Any], str]:
    """The chosen configurations of a candidate's tuning and a note on it; raises
    ConfigError with the "not tuned yet" reason."""
    try:
        result = load(where)
    except StoreError:
        raise ConfigError(f"not tuned yet (no tuning in {where})") from None
    cfg = result.config
    if (cfg.loss, cfg.env) != (candidate.loss, env):
        raise ConfigError(f"not tuned yet ({where} tunes {cfg.loss} on {cfg.env})")
    if not result.chosen:
        raise ConfigError(f"not tuned yet (no successful trial in {where}, "
                          f"{result.finished} finished)")
    note = (f"tuned in {where}: {result.finished} trials ({cfg.sampler}), {cfg.seeds} tuning "
            f"seeds, budget {cfg.budget}, protocol {cfg.protocol}")
    return {k: dict(v.params) for k, v in result.chosen.items()}, note


def plan(env: str, root: str | Path = DEFAULT_ROOT) -> list[Planned]:
    """Every line of ``env``'s transfer table with its tuned configuration, or why it has
    none yet.

    Args:
        env: ``cartpole``, ``walker`` or ``pendulum``.
        root: Where the tunings are (``ROOT/<loss>-<env>``).
    """
    out = []
    for c in candidates(env):
        where = Path(root) / run_dir_name(c.loss, env)
        try:
            configs, note = _tuned(c, env, where)
            missing = None
        except ConfigError as exc:
            configs, note, missing = {}, "", str(exc)
        algorithm = BASELINE if c.loss == BASELINE else "graph"
        for key, label, maximized, _ in CHOICES:
            row = Row(f"{c.loss} {key}", f"{c.label} ({label})",
                      "sac" if algorithm == BASELINE else c.loss, algorithm=algorithm,
                      hyperparams=tuple(sorted(configs.get(key, {}).items())),
                      selected_for=maximized, note=note)
            out.append(Planned(c, key, row, _paper(env, c, key, label), where, missing))
    return out


def tune_command(p: Planned, env: str) -> str:
    """The command that makes the tuning a line is missing."""
    return f"metapg tune {p.candidate.loss} --env {env} --run-dir {p.tuning_dir}"


def ready_rows(planned: Sequence[Planned]) -> list[Row]:
    """The rows of the tuned lines: the cells to run (:meth:`Reproduction.run`)."""
    return [p.row for p in planned if p.missing is None]


def transfer_cells(planned: Sequence[Planned], outcomes: Sequence[Outcome],
                   repro: Reproduction) -> list[Cell]:
    """The table cells: the tuned lines scored from their outcomes, the lines not tuned yet
    as placeholder cells.

    Args:
        planned: The lines (:func:`plan`).
        outcomes: The outcomes of :func:`ready_rows`, in order.
        repro: The reproduction on the transfer env (its env and kappa).
    """
    ready = iter(outcomes)
    out = []
    for p in planned:
        if p.missing is not None:
            rec = EvalResult.failure(Status.ERROR, p.missing, env=repro.env)
            out.append(Cell(p.row, rec, p.paper))
        else:
            out.append(score_cell(p.row, next(ready).record, p.paper, repro.kappa))
    return out


def transfer_lines(planned: Sequence[Planned], table: Sequence[Cell]) -> list[dict[str, str]]:
    """The table lines (the format of ``metapg reproduce scores``), "not tuned yet" in the
    status of lines without a tuning.

    The table has no warm-start SAC row: each line is compared, seed by seed, with the ACME
    SAC line (SB3 SAC) of the same tuning choice, HPT Perf with HPT Perf and HPT Gen with HPT
    Gen, the comparison the paper's transfer tables make (App. E.4). The verdict reads the
    paired interval of the score the choice maximizes (``f_perf`` for HPT Perf), on the
    paper's side of ACME SAC in its table.
    """
    lines = table_rows(table)
    acme = {p.choice: c for p, c in zip(planned, table, strict=True)
            if p.candidate.loss == BASELINE and p.missing is None}
    for p, cell, line in zip(planned, table, lines, strict=True):
        if p.missing is not None:
            line["status"] = p.missing
        for m in SCORES:  # warm-start SAC's columns: no such row here
            del line[f"Δ{m} vs SAC (paired)"], line[f"P({m} > SAC)"]
        del line["paper's direction"], line["verdict"]
        ref = acme.get(p.choice)
        comp = compare(cell, ref)
        for m in SCORES:
            line[f"Δ{m} vs ACME SAC (paired)"] = (
                stats.format_interval(comp[m].diff, signed=True) if m in comp else "—")
            line[f"P({m} > ACME SAC)"] = (f"{comp[m].p_improvement:.3f}" if m in comp
                                          else "—")
        line["paper's direction"], line["verdict"] = (
            direction(cell, ref, "ACME SAC") if cell is not ref else ("", ""))
    return lines


def transfer_notes(env: str, planned: Sequence[Planned], repro: Reproduction) -> list[str]:
    """What the table shows, the tunings it used and the paper's own-env row."""
    notes = [*table_notes(repro.seeds, repro.kappa)[:1],
             f"budget {repro.budget}, protocol {repro.protocol}",
             "paired: each line against the ACME SAC line of the same tuning choice (HPT "
             "Perf against HPT Perf), trained on the same seeds (env seeds and "
             "network-initialization streams); Δ vs ACME SAC is the mean of the per-seed "
             "differences [95 % t-interval]; P(> ACME SAC): rliable's probability of "
             "improvement; there is no warm-start SAC row, so no instability ratios",
             "verdict: the paper's direction is the line's side of ACME SAC in its table on "
             "the score the choice maximizes (f_perf_adj for HPT Perf, f_gen_adj for HPT Gen); "
             "holds when the paired interval of that score (f_perf, f_gen) excludes 0 on that "
             "side, reversed on the other, else unresolved at n = N",
             f"paper: tab:benchmark_{env} (App. E.4), f_perf_adj and f_gen_adj under the "
             "configuration tuned for performance (HPT Perf) and for generalizability "
             "(HPT Gen); it reports no raw scores or instabilities for transfer",
             "each loss is tuned on this env: HPT Perf / HPT Gen are its trials with the best "
             "f_perf_adj / f_gen_adj on the tuning seeds 3000, ...",
             "ACME SAC: SB3's SAC with its defaults (learned alpha), the stand-in for ACME SAC"]
    seen = set()
    for p in planned:
        if p.row.note and p.candidate.loss not in seen:
            seen.add(p.candidate.loss)
            notes.append(f"{p.candidate.loss}: {p.row.note}")
    own = paper_transfer(env, env.capitalize())
    if own is not None:
        notes.append(f"the paper's own-env row ({env.capitalize()}, evolved on {env}): HPT Perf "
                     f"{own.perf_config[0]:.3f} / {own.perf_config[1]:.3f}, HPT Gen "
                     f"{own.gen_config[0]:.3f} / {own.gen_config[1]:.3f} (f_perf_adj / "
                     "f_gen_adj); see 'metapg reproduce scores'")
    return notes
