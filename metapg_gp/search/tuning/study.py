"""A tuning's Optuna study in a run directory (paper Sec. 4 "Hyperparameter tuning", App. E.3):
created on first use, run in batches of trials, resumed where it stopped.

One trial is one :func:`~metapg_gp.scoring.evaluate.evaluate` of the loss (or of SB3's SAC or
PPO) with the trial's hyperparameters, on the tuning seeds
(:func:`~metapg_gp.search.tuning.spaces.tuning_seeds`), with no hurdle. The study maximizes two
objectives, f_perf_adj and f_gen_adj; the result names HPT Perf and HPT Gen
(:mod:`metapg_gp.search.tuning.results`).

Resume and determinism. The run directory holds Optuna's SQLite storage (``optuna.sqlite``,
opened as the run store opens its own database) and a
:class:`~metapg_gp.search.store.RunStore` (``run.sqlite``) with every trial's evaluation
record, keyed by the hyperparameters (they are evaluator options, so they are in the
:class:`~metapg_gp.search.tasks.EvalSpec` cache key). Trials run in synchronous batches of
``batch`` trials: the batch is written down, its trials are asked, evaluated through the
backend (serial, process or Ray), each record committed as it finishes, then all are told.
Each trial's suggestion depends only on the finished history and the trial number (the
sampler is reseeded per trial and parameter; the grid's order is fixed by the seed), so a
killed run resumes the batch it was in: trials left RUNNING keep their parameters (one whose
parameters were only partly drawn gets the rest drawn exactly as before), an evaluation that
finished but was not yet told comes from the run store instead of training again, and the
run ends with the same trials and the same chosen configurations as an uninterrupted one.
A failed evaluation is told its finite failure score (``record.objective``), never NaN or inf.
"""

from __future__ import annotations

import hashlib
import sqlite3
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

from metapg_gp.errors import ConfigError
from metapg_gp.search.backends import Backend, SerialBackend
from metapg_gp.search.cache import CachedEvaluation, Outcome
from metapg_gp.search.database import connect_sqlite
from metapg_gp.search.store import FILENAME, RunStore, StoreError
from metapg_gp.search.tasks import EvalSpec
from metapg_gp.search.tuning.config import (
    DEFAULT_TRIALS,
    FORMAT,
    MAX_TRIALS_FACTOR,
    TuneConfig,
    check_config,
    graph_of,
    resumed_config,
)
from metapg_gp.search.tuning.results import (
    OBJECTIVES,
    TrialRow,
    TuningResult,
    choose,
    record_attrs,
    trial_row,
    trial_rows,
)
from metapg_gp.search.tuning.spaces import grid_size, make_sampler, tuning_seeds

PHASE = "tune"
OPTUNA_FILENAME = "optuna.sqlite"
STUDY_NAME = "metapg-tune"


def _derived_seed(seed: int, number: int, name: str) -> int:
    """A sampler seed for one parameter of one trial: a function of the run's seed and the
    trial number only, so a resumed run draws what an uninterrupted one drew."""
    h = hashlib.sha256(f"{seed}:{number}:{name}".encode()).hexdigest()
    return int(h[:8], 16)


def _optuna_sqlite(path: str, readonly: bool = False) -> sqlite3.Connection:
    """A connection to Optuna's database, opened as the run store opens its own (WAL and
    ``synchronous=NORMAL``: a commit survives a killed process without an fsync; ~10x faster
    trial bookkeeping), but with sqlite3's own transactions, which SQLAlchemy expects."""
    con = connect_sqlite(path, readonly=readonly)
    # sqlite3's default, an implicit BEGIN before a write (None reads to SQLAlchemy as
    # autocommit); typeshed leaves "" out of the values it accepts
    con.isolation_level = ""  # type: ignore[assignment]
    return con


@contextmanager
def _quiet_optuna() -> Iterator[Any]:
    """Optuna without its INFO lines (one per trial), its verbosity restored afterwards."""
    import optuna

    before = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        yield optuna
    finally:
        optuna.logging.set_verbosity(before)


class Tuning:
    """A tuning run directory: created on first use, resumed when it exists.

    Args:
        run_dir: The run directory (``run.sqlite`` + ``optuna.sqlite``).
        config: The settings; None opens an existing run with its stored settings. For an
            existing run, every setting but ``trials`` and ``batch`` must match the stored
            one (``trials`` may grow; ``batch`` stays the stored value, so the batches, and
            with them the trials, are those of an uninterrupted run).
        backend: Where trials are evaluated (default: serial).
        storage: An Optuna storage (object or URL) to use instead of the run directory's
            ``optuna.sqlite`` (a shared database; ``InMemoryStorage`` in tests).
        readonly: Open an existing run for reading only (its table and choices).

    Raises:
        ConfigError: one line for bad settings or settings that differ from the stored run.
        StoreError: the directory holds something other than a tuning run.
    """

    def __init__(self, run_dir: str | Path, config: TuneConfig | None = None, *,
                 backend: Backend | None = None, storage: Any = None,
                 readonly: bool = False) -> None:
        from dataclasses import replace

        from metapg_gp.genome.graph import LossGraph

        self.run_dir = Path(run_dir)
        self.backend = backend if backend is not None else SerialBackend()
        self._engine: CachedEvaluation | None = None
        self._study: Any = None
        self._storage = storage
        self.readonly = readonly
        if (self.run_dir / FILENAME).exists():
            self.store = RunStore.open(self.run_dir, readonly=readonly)
            try:
                stored = self.store.config
                self.config = resumed_config(self.run_dir, stored, config)
                self.spec, self.space = check_config(self.config)
                self.graph = LossGraph.from_json(str(stored.get("graph_json")))
                if self.config.trials != stored.get("trials") and not readonly:
                    self.store.set_meta("config", {**stored, "trials": self.config.trials})
            except Exception:
                self.store.close()
                raise
        else:
            if config is None or readonly:
                raise StoreError(f"{self.run_dir} is not a tuning run directory (no "
                                 f"{FILENAME})")
            spec, self.space = check_config(config)
            self.config = replace(config, protocol=spec.protocol)  # stored by name
            self.spec = spec
            self.graph = graph_of(self.config)
            self.store = RunStore.create(self.run_dir, {**self.config.to_dict(),
                                                        "format": FORMAT,
                                                        "graph_json": self.graph.to_json()})
        self.n_trials = self.config.trials or (
            grid_size(self.space) if self.config.sampler == "grid" else DEFAULT_TRIALS)

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuning_seeds(self.config.seeds)

    def eval_spec(self, params: Mapping[str, Any]) -> EvalSpec:
        """The evaluation of one trial (its hyperparameters are in the cache key)."""
        options: dict[str, Any] = {"kappa": float(self.config.kappa), "hurdle": False,
                                   "threads": 1, "protocol": self.spec.protocol,
                                   "hyperparams": dict(params)}
        if self.config.task is not None:
            options["task"] = self.config.task
        if self.config.algorithm != "graph":
            options["algorithm"] = self.config.algorithm
        return EvalSpec(env=self.config.env, seeds=self.seeds, budget=self.config.budget,
                        evaluator=self.config.evaluator, phase=PHASE, options=options)

    # ------------------------------------------------------------------ the study
    def study(self) -> Any:
        """The Optuna study (created in ``optuna.sqlite`` on first use)."""
        if self._study is None:
            with _quiet_optuna() as optuna:
                storage = self._storage
                if storage is None:
                    path = str((self.run_dir / OPTUNA_FILENAME).resolve())
                    storage = optuna.storages.RDBStorage(
                        f"sqlite:///{path}",
                        engine_kwargs={"creator": partial(_optuna_sqlite, path, self.readonly)})
                if self.readonly:
                    self._study = optuna.load_study(study_name=STUDY_NAME, storage=storage)
                else:
                    self._study = optuna.create_study(
                        study_name=STUDY_NAME, storage=storage, load_if_exists=True,
                        directions=["maximize"] * len(OBJECTIVES),
                        sampler=optuna.samplers.RandomSampler(seed=self.config.seed))
        return self._study

    def _sampler_for(self, number: int, name: str) -> Any:
        if self.config.sampler == "grid":  # one shuffled order for every trial
            return make_sampler("grid", self.space, self.config.seed)
        return make_sampler(self.config.sampler, self.space,
                            _derived_seed(self.config.seed, number, name))

    def _draw(self, trial: Any) -> dict[str, Any]:
        """Every parameter of ``trial`` (the stored ones kept, the missing ones drawn)."""
        study = self.study()
        params = {}
        for name, values in self.space.items():
            study.sampler = self._sampler_for(trial.number, name)
            params[name] = trial.suggest_categorical(name, list(values))
        return params

    def _current_batch(self) -> tuple[int, int]:
        """The batch to work on, as trial numbers ``[start, end)``: the stored one while any
        of its trials is missing or unfinished, else the next one (written down first)."""
        from optuna.trial import TrialState

        trials = self.study().get_trials(deepcopy=False)
        batch = self.store.get_meta("batch")
        if isinstance(batch, list) and len(batch) == 2:
            start, end = int(batch[0]), int(batch[1])
            if len(trials) < end or any(t.state == TrialState.RUNNING
                                        for t in trials[start:end]):
                return start, end
        start = len(trials)
        # --trials counts distinct configurations: TPE may propose one it already tried (a
        # cache hit that trains nothing), so such repeats are not counted, up to a bound
        distinct = {tuple(sorted(tr.params.items())) for tr in trials
                    if tr.state != TrialState.RUNNING}
        left = self.n_trials - len(distinct)
        if left <= 0 or start >= MAX_TRIALS_FACTOR * self.n_trials:
            return start, start
        end = start + min(self.config.batch, left)
        self.store.set_meta("batch", [start, end])
        return start, end

    def _fill(self, start: int, end: int) -> list[tuple[Any, dict[str, Any]]]:
        """Ask the batch's missing trials; return its unfinished trials (Optuna ``Trial``
        objects) with their parameters."""
        import optuna
        from optuna.trial import TrialState

        study = self.study()
        trials = study.get_trials(deepcopy=False)
        todo = []
        for number in range(start, end):
            study.sampler = self._sampler_for(number, "")
            if number < len(trials):
                if trials[number].state != TrialState.RUNNING:
                    continue
                trial = optuna.Trial(study, trials[number]._trial_id)  # left by a kill
            else:
                trial = study.ask()
                if trial.number != number:
                    raise StoreError(f"{self.run_dir / OPTUNA_FILENAME}: expected trial "
                                     f"{number}, Optuna created {trial.number}; was the study "
                                     "changed by another program?")
            todo.append((trial, self._draw(trial)))
        return todo

    def _tell(self, trial: Any, outcome: Outcome) -> TrialRow:
        """Record the outcome on the trial and tell Optuna its objective values."""
        import optuna

        trial.set_user_attr("record", record_attrs(outcome))
        study = self.study()
        # GridSampler.after_trial calls study.stop(), which works only inside optimize(): the
        # tell goes through a sampler that does nothing after a trial.
        study.sampler = optuna.samplers.RandomSampler(seed=0)
        return trial_row(study.tell(trial, [outcome.record.objective(m) for m in OBJECTIVES]))

    def _engine_for(self) -> CachedEvaluation:
        if self._engine is None:
            self._engine = CachedEvaluation(self.eval_spec({}), store=self.store,
                                            map=self.backend.map)
        return self._engine

    def run(self, on_trial: Callable[[TrialRow], None] | None = None,
            on_batch: Callable[[TuningResult], Any] | None = None) -> TuningResult:
        """Run (or resume) the tuning up to its trial budget.

        Args:
            on_trial: Called with each trial's row once it is told.
            on_batch: Called with the result so far after each batch.

        Raises:
            StoreError: the run was opened read-only.
        """
        if self.readonly:
            raise StoreError(f"{self.run_dir} was opened read-only; a tuning writes to it")
        with _quiet_optuna():
            while True:
                start, end = self._current_batch()
                if start >= end:
                    break
                todo = self._fill(start, end)
                if todo:
                    specs = [self.eval_spec(p) for _, p in todo]
                    outcomes = self._engine_for()([self.graph] * len(todo), generation=start,
                                                  specs=specs)
                    for (trial, _), outcome in zip(todo, outcomes, strict=True):
                        row = self._tell(trial, outcome)
                        if on_trial is not None:
                            on_trial(row)
                if on_batch is not None:
                    on_batch(self.result())
        return self.result()

    # ------------------------------------------------------------------ reading
    def rows(self) -> list[TrialRow]:
        """Every trial of the study, by number."""
        return trial_rows(self.study())

    def result(self) -> TuningResult:
        rows = self.rows()
        return TuningResult(self.run_dir, self.config, rows, choose(rows))

    def close(self) -> None:
        self.store.close()
        if self._study is not None:  # release optuna.sqlite (SQLAlchemy keeps connections)
            storage = self._study._storage
            getattr(getattr(storage, "scoped_session", None), "remove", lambda: None)()
            getattr(getattr(storage, "engine", None), "dispose", lambda: None)()
            self._study = None

    def __enter__(self) -> Tuning:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def tune(run_dir: str | Path, config: TuneConfig, *, backend: Backend | None = None,
         on_trial: Callable[[TrialRow], None] | None = None,
         on_batch: Callable[[TuningResult], Any] | None = None) -> TuningResult:
    """Run or resume a tuning (see the module docstring).

    Args:
        run_dir: The run directory.
        config: The settings (an existing run must have the same ones; ``trials`` may grow).
        backend: Where trials are evaluated (default: serial).
        on_trial: Called with each trial's row once it is told.
        on_batch: Called with the result so far after each batch.
    """
    with Tuning(run_dir, config, backend=backend) as t:
        return t.run(on_trial=on_trial, on_batch=on_batch)


def load(run_dir: str | Path) -> TuningResult:
    """The trials and chosen configurations of an existing tuning run directory.

    Raises:
        StoreError: one line when ``run_dir`` is not a tuning run directory.
    """
    run_dir = Path(run_dir)
    if not (run_dir / OPTUNA_FILENAME).is_file():
        raise StoreError(f"{run_dir} is not a tuning run directory (no {OPTUNA_FILENAME}; "
                         "'metapg tune' writes one)")
    with Tuning(run_dir, readonly=True) as t:
        return t.result()


def chosen_configs(run_dir: str | Path) -> dict[str, dict[str, Any]]:
    """``{"hpt-perf": {hyperparams}, "hpt-gen": {hyperparams}}`` of a tuning run directory
    (for ``metapg reproduce scores --tuning DIR`` and ``metapg reproduce transfer``).

    Raises:
        StoreError: ``run_dir`` is not a tuning run directory.
        ConfigError: no trial of it has succeeded yet.
    """
    result = load(run_dir)
    if not result.chosen:
        raise ConfigError(f"the tuning in {run_dir} has no successful trial yet "
                          f"({result.finished} finished)")
    return {key: dict(row.params) for key, row in result.chosen.items()}
