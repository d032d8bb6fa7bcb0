"""Hyperparameter tuning of a loss or a baseline on one env: an Optuna study in a run directory
(paper Sec. 4 "Hyperparameter tuning", App. E.3 "Hyperparameter tuning for transfer and
benchmark"; DESIGN.md "Milestone 2", tuning).

One trial is one :func:`~metapg_gp.scoring.evaluate.evaluate` of the loss (or of SB3's SAC or
PPO) with the trial's hyperparameters, on the tuning seeds 3000, 3001, ... (disjoint from the
meta-train, meta-validation 1000.. and meta-test 2000.. seeds), with no hurdle. The study
maximizes two objectives, f_perf_adj and f_gen_adj; the result names the two configurations
the paper keeps: **HPT Perf** (the trial with the best stability-adjusted performance) and
**HPT Gen** (the best stability-adjusted generalizability), which ``metapg reproduce`` then
re-scores on the meta-validation seeds.

Search spaces (:data:`SPACES`, chosen by the env's ``suite``) are the paper's tables:
``tab:hp_tuning_rwrl`` for RWRL and Gym (324 configurations) and ``tab:hp_tuning_brax`` for
Brax. SB3's PPO takes the parameters of the table that apply to it: discount, batch size,
learning rate and reward scale (:data:`metapg_gp.train.baselines.PPO_HYPERPARAMS`; it has no
target critic, so no tau, and SB3's PPO has no gradient-updates-per-step setting), i.e. 108
RWRL/Gym configurations.

Samplers: ``grid`` (Optuna's ``GridSampler`` over the full grid, in a seeded shuffled order),
``tpe`` and ``random`` (seeded, with a trial budget).

Resume and determinism. The run directory holds Optuna's SQLite storage (``optuna.sqlite``)
and a :class:`~metapg_gp.search.store.RunStore` (``run.sqlite``) with every trial's evaluation
record, keyed by the hyperparameters (they are evaluator options, so they are in the
:class:`~metapg_gp.search.cache.EvalSpec` cache key). Trials run in synchronous batches of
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
import math
import os
import sqlite3
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from metapg_gp.errors import ConfigError
from metapg_gp.search.backends import Backend, SerialBackend, run_task
from metapg_gp.search.cache import CachedEvaluation, EvalSpec, Outcome
from metapg_gp.search.config import DEFAULT_EVALUATOR
from metapg_gp.search.store import FILENAME, RunStore, StoreError

FORMAT = "metapg-tune/1"
PHASE = "tune"
OPTUNA_FILENAME = "optuna.sqlite"
STUDY_NAME = "metapg-tune"
TUNE_SEED_BASE = 3000
MAX_SEEDS = 1000  # 3000 .. 3999: disjoint from every other seed set
SAMPLERS = ("grid", "tpe", "random")
DEFAULT_TRIALS = 24  # tpe and random; grid: the whole grid
MAX_TRIALS_FACTOR = 5  # at most this many trials per distinct configuration asked for
OBJECTIVES = ("f_perf_adj", "f_gen_adj")
BASELINE_LOSSES = ("sb3-sac", "sb3-ppo")
SCORES = ("f_perf", "f_gen", "f_perf_std", "f_gen_std", "f_perf_adj", "f_gen_adj")
CHOICES = (("hpt-perf", "HPT Perf", "f_perf_adj", "f_gen_adj"),
           ("hpt-gen", "HPT Gen", "f_gen_adj", "f_perf_adj"))
"""(key, paper label, score maximized, tie-breaker) of the two chosen configurations."""

SearchSpace = Mapping[str, tuple[Any, ...]]

# tab:hp_tuning_rwrl (App. E.3): 3 * 3 * 3 * 3 * 4 = 324 configurations.
RWRL_GYM_SPACE: SearchSpace = {
    "gamma": (0.9, 0.99, 0.999),
    "batch_size": (32, 64, 128),
    "learning_rate": (1e-4, 3e-4, 1e-3),
    "tau": (0.005, 0.01, 0.05),
    "reward_scale": (0.1, 1.0, 5.0, 10.0),
}
# tab:hp_tuning_brax (App. E.3): "gradient updates per learning step" is gradient_steps.
BRAX_SPACE: SearchSpace = {
    "gamma": (0.95, 0.99, 0.999),
    "batch_size": (128, 256, 512),
    "learning_rate": (1e-4, 6e-4, 1e-3),
    "gradient_steps": (32, 64, 128),
    "reward_scale": (0.1, 1.0, 10.0, 100.0),
}
SPACES: dict[str, SearchSpace] = {"rwrl_gym": RWRL_GYM_SPACE, "brax": BRAX_SPACE}


def search_space(suite: str, algorithm: str = "graph") -> dict[str, tuple[Any, ...]]:
    """The paper's tuning grid for an env suite, restricted to what ``algorithm`` uses.

    Args:
        suite: ``rwrl_gym`` or ``brax`` (:attr:`metapg_gp.envs.spec.EnvSpec.suite`).
        algorithm: ``graph``, ``sb3-sac`` (the whole grid) or ``sb3-ppo`` (discount, batch
            size, learning rate, reward scale).

    Raises:
        ConfigError: one line for an unknown suite.
    """
    if suite not in SPACES:
        raise ConfigError(f"no tuning grid for env suite {suite!r}; expected one of: "
                          f"{', '.join(SPACES)}")
    space = dict(SPACES[suite])
    if algorithm == "sb3-ppo":
        from metapg_gp.train.baselines import PPO_HYPERPARAMS

        space = {k: v for k, v in space.items() if k in PPO_HYPERPARAMS}
    return space


def grid_size(space: SearchSpace) -> int:
    """Number of configurations of a grid."""
    return math.prod(len(v) for v in space.values())


def tuning_seeds(n: int) -> tuple[int, ...]:
    """The tuning seeds 3000 .. 3000 + n - 1.

    Raises:
        ConfigError: ``n`` outside 1 .. :data:`MAX_SEEDS`.
    """
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_SEEDS:
        raise ConfigError(f"--seeds must be in 1..{MAX_SEEDS}, got {n!r}")
    return tuple(range(TUNE_SEED_BASE, TUNE_SEED_BASE + n))


def loss_name(loss: str) -> str:
    """The name a tuning run directory uses for ``loss``: a zoo or baseline name as is, a
    graph file by its stem."""
    return Path(loss).stem if loss.endswith(".json") else loss


def run_dir_name(loss: str, env: str) -> str:
    """``<loss>-<env>``: the tuning run directory of ``loss`` on ``env`` under a root
    (``runs/tune`` by default; ``metapg reproduce transfer`` looks there)."""
    return f"{loss_name(loss)}-{env}"


@dataclass(frozen=True, kw_only=True)
class TuneConfig:
    """What a tuning run does; stored in its run store and checked on resume.

    Args:
        loss: A zoo name, a graph ``.json`` file, or a baseline (``sb3-sac``, ``sb3-ppo``).
        env: The env the loss is tuned on.
        sampler: ``grid``, ``tpe`` or ``random``.
        trials: Distinct configurations to evaluate (None: the whole grid for ``grid``,
            :data:`DEFAULT_TRIALS` otherwise; repeats of a configuration are answered by the
            cache and not counted, up to :data:`MAX_TRIALS_FACTOR` trials per configuration);
            a resumed run may raise it.
        seeds: Number of tuning seeds (3000, 3001, ...).
        budget: Budget name of every trial's evaluation.
        protocol: Episode-length protocol (None: the env's paper protocol).
        kappa: Stability penalty of Eq. 3.
        seed: Seed of the sampler.
        batch: Trials asked, evaluated and told together (the backend's parallelism).
        evaluator: Import path of the evaluation function.
        task: Task variant of the env (None: its default).
    """

    loss: str
    env: str
    sampler: str = "tpe"
    trials: int | None = None
    seeds: int = 3
    budget: str = "paper"
    protocol: str | None = None
    kappa: float = 1.0
    seed: int = 0
    batch: int = 1
    evaluator: str = DEFAULT_EVALUATOR
    task: str | None = None

    @property
    def algorithm(self) -> str:
        """``graph`` or the baseline's name."""
        return self.loss if self.loss in BASELINE_LOSSES else "graph"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# Settings a resumed run must repeat (``trials`` may grow; ``batch`` stays the stored one).
_FIXED = ("loss", "env", "sampler", "seeds", "budget", "protocol", "kappa", "seed",
          "evaluator", "task")


@dataclass(frozen=True)
class TrialRow:
    """One trial of the table.

    Args:
        number: Optuna's trial number (0, 1, ...).
        params: The hyperparameters.
        scores: ``f_perf``, ``f_gen``, their stds and adjusted scores (empty on failure).
        status: ``ok``, a failure status (``nonfinite``, ``timed_out``, ...) or ``running``.
        values: The objective values told to Optuna (failure score on failure).
        error: First line of the error text of a failed trial.
        wall_time: Seconds the evaluation took.
    """

    number: int
    params: dict[str, Any]
    scores: dict[str, float] = field(default_factory=dict)
    status: str = "ok"
    values: tuple[float, ...] = ()
    error: str = ""
    wall_time: float | None = None

    @property
    def ok(self) -> bool:
        """A finished trial with finite objectives."""
        return self.status == "ok" and all(
            isinstance(self.scores.get(m), (int, float)) and math.isfinite(self.scores[m])
            for m in OBJECTIVES)


def choose(rows: Sequence[TrialRow]) -> dict[str, TrialRow]:
    """HPT Perf and HPT Gen (App. E.3): the successful trials with the best f_perf_adj and the
    best f_gen_adj; ties go to the better other objective, then to the earlier trial.

    Args:
        rows: Trials (failed and running ones are never chosen).

    Returns:
        ``{"hpt-perf": row, "hpt-gen": row}``, or ``{}`` when no trial succeeded.
    """
    ok = [r for r in rows if r.ok]
    if not ok:
        return {}
    def best(first: str, second: str) -> TrialRow:
        return max(ok, key=lambda r: (r.scores[first], r.scores[second], -r.number))

    return {key: best(first, second) for key, _, first, second in CHOICES}


@dataclass(frozen=True)
class TuningResult:
    """A tuning's trials and the two chosen configurations.

    Args:
        run_dir: The run directory.
        config: Its settings.
        rows: Every trial, by number.
        chosen: ``{"hpt-perf": row, "hpt-gen": row}`` (empty while no trial succeeded).
    """

    run_dir: Path
    config: TuneConfig
    rows: list[TrialRow]
    chosen: dict[str, TrialRow]

    @property
    def finished(self) -> int:
        return sum(r.status != "running" for r in self.rows)


def _derived_seed(seed: int, number: int, name: str) -> int:
    """A sampler seed for one parameter of one trial: a function of the run's seed and the
    trial number only, so a resumed run draws what an uninterrupted one drew."""
    h = hashlib.sha256(f"{seed}:{number}:{name}".encode()).hexdigest()
    return int(h[:8], 16)


def make_sampler(kind: str, space: SearchSpace, seed: int) -> Any:
    """An Optuna sampler.

    Args:
        kind: ``grid``, ``tpe`` or ``random``.
        space: The grid (``grid`` only).
        seed: Its seed.

    Raises:
        ConfigError: one line for an unknown sampler.
    """
    import optuna

    if kind == "grid":
        return optuna.samplers.GridSampler({k: list(v) for k, v in space.items()}, seed=seed)
    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed)
    if kind == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    raise ConfigError(f"unknown sampler {kind!r}; expected one of: {', '.join(SAMPLERS)}")


def _sqlite(path: str, readonly: bool = False) -> sqlite3.Connection:
    """A connection to Optuna's database: WAL and ``synchronous=NORMAL`` as the run store (a
    commit survives a killed process without an fsync; ~10x faster trial bookkeeping), or
    read-only (a directory that cannot be written is read as immutable)."""
    if readonly:
        uri = Path(path).as_uri()
        con = sqlite3.connect(f"{uri}?mode=ro", uri=True, timeout=30.0,
                              check_same_thread=False)
        try:
            con.execute("SELECT name FROM sqlite_master LIMIT 1").fetchall()
            return con
        except sqlite3.OperationalError:  # WAL without a writable -shm file
            con.close()
            return sqlite3.connect(f"{uri}?immutable=1", uri=True, check_same_thread=False)
    con = sqlite3.connect(path, timeout=30.0, check_same_thread=False)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA synchronous=NORMAL")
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


def _check_config(config: TuneConfig) -> tuple[Any, dict[str, tuple[Any, ...]]]:
    """The env spec and search space of ``config``; one line for any bad setting."""
    from metapg_gp.scoring.budgets import get_budget

    if config.sampler not in SAMPLERS:
        raise ConfigError(f"unknown sampler {config.sampler!r}; expected one of: "
                          f"{', '.join(SAMPLERS)}")
    tuning_seeds(config.seeds)
    if not isinstance(config.batch, int) or config.batch < 1:
        raise ConfigError(f"batch must be at least 1, got {config.batch!r}")
    if config.trials is not None and (not isinstance(config.trials, int) or config.trials < 1):
        raise ConfigError(f"--trials must be at least 1, got {config.trials!r}")
    if not isinstance(config.kappa, (int, float)) or not math.isfinite(config.kappa) \
            or config.kappa < 0:
        raise ConfigError(f"kappa must be a finite number >= 0, got {config.kappa!r}")
    if not isinstance(config.seed, int) or config.seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {config.seed!r}")
    spec = get_budget(config.budget).spec(config.env, task=config.task,
                                          protocol=config.protocol)
    space = search_space(spec.suite, config.algorithm)
    if config.sampler == "grid" and config.trials is not None \
            and config.trials > grid_size(space):
        raise ConfigError(f"--trials {config.trials} is more than the grid's "
                          f"{grid_size(space)} configurations")
    return spec, space


def _graph_of(config: TuneConfig) -> Any:
    """The graph a tuning trains (baselines: ``sac``, the loss SB3's SAC implements; its
    fingerprint keys the baseline's records, as in ``metapg reproduce``)."""
    from metapg_gp.zoo import get_loss

    return get_loss("sac" if config.algorithm != "graph" else config.loss)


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
                self.config = self._resumed(stored, config)
                self.spec, self.space = _check_config(self.config)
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
            spec, self.space = _check_config(config)
            self.config = replace(config, protocol=spec.protocol)  # stored by name
            self.spec = spec
            self.graph = _graph_of(self.config)
            self.store = RunStore.create(self.run_dir, {**self.config.to_dict(),
                                                        "format": FORMAT,
                                                        "graph_json": self.graph.to_json()})
        self.n_trials = self.config.trials or (
            grid_size(self.space) if self.config.sampler == "grid" else DEFAULT_TRIALS)

    # ------------------------------------------------------------------ settings
    def _resumed(self, stored: dict[str, Any], given: TuneConfig | None) -> TuneConfig:
        """The stored settings, with ``given``'s trial budget; one line if ``given``
        differs in anything else."""
        if stored.get("format") != FORMAT or not isinstance(stored.get("graph_json"), str):
            raise StoreError(f"{self.run_dir} holds a run store that is not a tuning "
                             f"(format {stored.get('format')!r}); pick another --run-dir")
        known = {k: v for k, v in stored.items() if k in TuneConfig.__dataclass_fields__}
        try:
            old = TuneConfig(**known)
        except TypeError as exc:
            raise StoreError(f"{self.run_dir}: malformed tuning config ({exc})") from None
        if given is None:
            return old
        was, mine = old.to_dict(), given.to_dict()
        if given.protocol is None:  # the paper's protocol, stored by name
            mine["protocol"] = old.protocol
        if given.loss != old.loss and given.loss.endswith(".json") \
                and _graph_of(given).to_json() == stored["graph_json"]:
            mine["loss"] = old.loss  # the same graph from another path
        diff = [f"{k} {was[k]!r} (given {mine[k]!r})" for k in _FIXED if mine[k] != was[k]]
        if diff:
            raise ConfigError(f"run directory {self.run_dir} holds a tuning with other "
                              f"settings: {'; '.join(diff)}; repeat its settings to resume "
                              "it or pick another --run-dir")
        return TuneConfig(**{**was, "trials": given.trials or old.trials})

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
                        engine_kwargs={"creator": partial(_sqlite, path, self.readonly)})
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

        rec = outcome.record
        scores = {k: float(rec.scores[k]) for k in SCORES
                  if isinstance(rec.scores.get(k), (int, float)) and math.isfinite(rec.scores[k])}
        trial.set_user_attr("record", {
            "status": rec.status.value, "key": outcome.key, "wall_time": float(rec.wall_time),
            "error": (rec.error or "").strip().split("\n")[0][:500], "scores": scores})
        study = self.study()
        # GridSampler.after_trial calls study.stop(), which works only inside optimize(): the
        # tell goes through a sampler that does nothing after a trial.
        study.sampler = optuna.samplers.RandomSampler(seed=0)
        return _row(study.tell(trial, [rec.objective(m) for m in OBJECTIVES]))

    def _engine_for(self) -> CachedEvaluation:
        if self._engine is None:
            self._engine = CachedEvaluation(self.eval_spec({}), store=self.store,
                                            map=self.backend.map, evaluate=run_task)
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


def _row(t: Any) -> TrialRow:
    """The table row of one Optuna ``FrozenTrial`` written by :class:`Tuning`."""
    from optuna.trial import TrialState

    attrs = t.user_attrs.get("record") or {}
    if t.state == TrialState.RUNNING:
        status = "running"
    elif t.state == TrialState.COMPLETE:
        status = str(attrs.get("status", "ok"))
    else:
        status = t.state.name.lower()
    scores = {str(k): float(v) for k, v in (attrs.get("scores") or {}).items()}
    return TrialRow(number=t.number, params=dict(t.params), scores=scores, status=status,
                    values=tuple(t.values or ()), error=str(attrs.get("error", "")),
                    wall_time=attrs.get("wall_time"))


def trial_rows(study: Any) -> list[TrialRow]:
    """The trial table of an Optuna study written by :class:`Tuning`, by trial number."""
    return [_row(t) for t in study.get_trials(deepcopy=False)]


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


def default_batch(backend: str, workers: int | None) -> int:
    """Trials per batch: ``workers`` if given, else 1 on the serial backend and the CPU
    count otherwise."""
    if workers is not None:
        return workers
    return 1 if backend == "serial" else max(1, os.cpu_count() or 1)
