"""What a meta-training run does: :class:`EvolutionConfig` (paper Sec. 4, App. B).

A config is plain data: it is stored in the run directory, read back by ``resume``/``show``,
and may come from a preset, a TOML file (``metapg evolve --config FILE.toml``) and command-line
options, in that order of precedence. Every field is checked when the config is built or read,
so a bad value is one clear line, never a traceback mid-run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from metapg_gp.errors import ConfigError
from metapg_gp.genome.graph import DEFAULT_MAX_SIZE, MAX_GRAPH_SIZE
from metapg_gp.genome.mutation import MUTATIONS
from metapg_gp.search.tasks import DEFAULT_EVALUATOR, EvalSpec

SURROGATE_EVALUATOR = "metapg_gp.scoring.surrogate:evaluate"
DEFAULT_OBJECTIVES: tuple[tuple[str, float], ...] = (("f_perf_adj", 1.0), ("f_gen_adj", 1.0))
VALIDATION_SEED_BASE, TEST_SEED_BASE = 1000, 2000
SCHEDULES = ("generational", "async", "random", "regularized")
SELECTIONS = ("paper", "distinct")


@dataclass(frozen=True, kw_only=True)
class EvolutionConfig:
    """What a meta-training run does (paper Sec. 4 "Meta-training details", App. B).

    Args:
        env: Training env family (paper App. C).
        population: Population size (paper: 1000; Brax: 100).
        generations: Generations after generation 0; None: until ``max_evaluations``.
        max_evaluations: Stop after a generation once this many trainings ran.
        max_cpu_hours: Stop after a generation once the run's trainings have spent this many
            CPU-hours (the logbook's ``cpu_s`` summed over the run, resumes included): a
            budget in the unit long runs are planned in. None: no such limit.
        train_seeds: S_train (paper: 10 seeds).
        validation_seeds: S_valid, disjoint from S_train (Sec. 4, meta-validation).
        test_seeds: S_test, disjoint from both (Sec. 4, meta-testing).
        budget: Training budget name understood by the evaluator.
        protocol: Episode-length protocol of the env (None: the env's paper protocol).
        objectives: (score name, weight) pairs; +1 maximizes, -1 minimizes (e.g. instability).
        warm_start: Zoo name or graph file of the warm start (App. D: SAC).
        max_size: Maximum graph size (60; Brax 80).
        seed: Seed of the driver's ``random.Random`` (padding, tournaments, mutation).
        evaluator: Import path of the fitness function.
        kappa: Stability penalty, mean - kappa * std (Eq. 3; paper: 1).
        hurdle: Let the evaluator stop early on the hurdle (Sec. 3.3).
        hurdle_env: Env of the hurdle (None: the budget's, Pendulum).
        device: Torch device for training.
        threads: Torch intra-op threads per evaluation (1: parallelism comes from workers).
        preset: Name of the preset the config came from.
        cache_from: Other run directories whose stores serve as a read-only cache.
        schedule: ``generational`` (the paper's Algorithm 1), ``async`` (steady state), or a
            baseline search: ``random`` or ``regularized`` (aging evolution;
            :mod:`metapg_gp.search.baselines`).
        remutate: Re-mutate an offspring whose fingerprint is already in the population up
            to this many times (0: never; diversity, see ``search.evolve``).
        mutation: ``paper`` (App. B) or ``active`` (mutate until the active part changes,
            Goldman & Punch 2013; :mod:`metapg_gp.genome.mutation`).
        selection: ``paper`` (``selNSGA2`` on P ∪ Q, Algorithm 1) or ``distinct`` (one
            individual per fingerprint, offspring first, so a neutral offspring takes its
            parent's place: Miller's neutral drift; :func:`~metapg_gp.search.loop.distinct_pool`).
        tournament: Entrants of each parent tournament (2: the paper's binary tournament).
        sample: Entrants of each parent tournament of the ``regularized`` schedule (aging
            evolution's sample size; its generation 0 is Algorithm 1's, with ``tournament``).
        crossover: Share of offspring made by the cone crossover of two tournament parents
            instead of mutation (0: the paper's mutation only, App. B;
            :mod:`metapg_gp.genome.crossover`).
        fidelity: Name of a fidelity ladder (successive halving inside the ``async``
            schedule, :mod:`metapg_gp.search.ladder`); None: the paper's single hurdle.
        group: Candidates of one rung trained together as one lockstep by a worker
            (docs/design.md "Many candidates in one lockstep"; their records are those of
            one by one). 1: one candidate per task.
    """

    env: str = "pendulum"
    population: int = 8
    generations: int | None = 3
    max_evaluations: int | None = None
    max_cpu_hours: float | None = None
    train_seeds: tuple[int, ...] = (0, 1)
    validation_seeds: tuple[int, ...] = (1000, 1001)
    test_seeds: tuple[int, ...] = (2000, 2001)
    budget: str = "quick"
    protocol: str | None = None
    objectives: tuple[tuple[str, float], ...] = DEFAULT_OBJECTIVES
    warm_start: str = "sac"
    max_size: int = DEFAULT_MAX_SIZE
    seed: int = 0
    evaluator: str = DEFAULT_EVALUATOR
    kappa: float = 1.0
    hurdle: bool = True
    hurdle_env: str | None = None
    device: str = "cpu"
    threads: int = 1
    preset: str | None = None
    cache_from: tuple[str, ...] = ()
    schedule: str = "generational"
    remutate: int = 0
    mutation: str = "paper"
    selection: str = "paper"
    tournament: int = 2
    sample: int = 4
    crossover: float = 0.0
    fidelity: str | None = None
    group: int = 1

    def __post_init__(self) -> None:
        def bad(msg: str) -> ConfigError:
            return ConfigError(f"invalid run config: {msg}")

        if self.population < 1:
            raise bad(f"population must be at least 1, got {self.population}")
        if self.generations is None and self.max_evaluations is None \
                and self.max_cpu_hours is None:
            raise bad("give generations, max_evaluations or max_cpu_hours (or several)")
        if self.generations is not None and self.generations < 0:
            raise bad(f"generations must be >= 0, got {self.generations}")
        if self.max_evaluations is not None and self.max_evaluations < 1:
            raise bad(f"max_evaluations must be at least 1, got {self.max_evaluations}")
        if self.max_cpu_hours is not None and not (math.isfinite(self.max_cpu_hours)
                                                   and self.max_cpu_hours > 0):
            raise bad(f"max_cpu_hours must be a positive number, got {self.max_cpu_hours}")
        if not self.objectives:
            raise bad("objectives must be non-empty (score name, weight) pairs")
        for name, w in self.objectives:
            if not name or not math.isfinite(w) or w == 0:
                raise bad(f"objective ({name!r}, {w}) needs a name and a finite non-zero weight")
        if not math.isfinite(self.kappa) or self.kappa < 0:
            raise bad(f"kappa must be a finite number >= 0, got {self.kappa}")
        if not 1 <= self.max_size <= MAX_GRAPH_SIZE:
            raise bad(f"max_size must be in 1..{MAX_GRAPH_SIZE}, got {self.max_size}")
        if self.threads < 1:
            raise bad(f"threads must be at least 1, got {self.threads}")
        if self.schedule not in SCHEDULES:
            raise bad(f"unknown schedule {self.schedule!r}; expected one of: "
                      f"{', '.join(SCHEDULES)}")
        if self.remutate < 0:
            raise bad(f"remutate must be >= 0, got {self.remutate}")
        if self.group < 1:
            raise bad(f"group must be at least 1, got {self.group}")
        if self.mutation not in MUTATIONS:
            raise bad(f"unknown mutation {self.mutation!r}; expected one of: "
                      f"{', '.join(MUTATIONS)}")
        if self.selection not in SELECTIONS:
            raise bad(f"unknown selection {self.selection!r}; expected one of: "
                      f"{', '.join(SELECTIONS)}")
        if self.fidelity is not None and self.schedule != "async":
            raise bad(f"fidelity ladder {self.fidelity!r} runs in the asynchronous schedule; "
                      f"set schedule 'async' (got {self.schedule!r})")
        if self.tournament < 1:
            raise bad(f"tournament must be at least 1, got {self.tournament}")
        if self.sample < 1:
            raise bad(f"sample must be at least 1, got {self.sample}")
        if not 0.0 <= self.crossover <= 1.0:
            raise bad(f"crossover must be a share in [0, 1], got {self.crossover}")
        sets = [set(self.train_seeds), set(self.validation_seeds), set(self.test_seeds)]
        if not self.train_seeds or any(a & b for i, a in enumerate(sets) for b in sets[i + 1:]):
            raise bad("train, validation and test seed sets must be non-empty and disjoint "
                      "(paper Sec. 4)")
        if any(s < 0 for s in self.train_seeds + self.validation_seeds + self.test_seeds):
            raise bad("seeds must be non-negative integers")

    @staticmethod
    def seed_sets(n: int) -> dict[str, tuple[int, ...]]:
        """Disjoint S_train = 0..n-1, S_valid = 1000.., S_test = 2000.. (paper Sec. 4)."""
        if not 1 <= n <= VALIDATION_SEED_BASE:
            raise ConfigError(f"number of seeds must be in 1..{VALIDATION_SEED_BASE}, got {n}")
        return {"train_seeds": tuple(range(n)),
                "validation_seeds": tuple(range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + n)),
                "test_seeds": tuple(range(TEST_SEED_BASE, TEST_SEED_BASE + n))}

    @property
    def objective_names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.objectives)

    def eval_options(self) -> dict[str, Any]:
        """Keyword arguments of the evaluator for this run."""
        opts: dict[str, Any] = {"kappa": self.kappa, "hurdle": self.hurdle,
                                "device": self.device, "threads": self.threads}
        if self.protocol is not None:
            opts["protocol"] = self.protocol
        if self.hurdle_env is not None:
            opts["hurdle_env"] = self.hurdle_env
        return opts

    def eval_spec(self, *, phase: str = "train", env: str | None = None,
                  seeds: Sequence[int] | None = None) -> EvalSpec:
        """How to evaluate a graph in one phase.

        Args:
            phase: ``train``, ``validate`` or ``test``.
            env: Env (default: the training env).
            seeds: Seeds (default: S_train).
        """
        return EvalSpec(env=env or self.env, budget=self.budget, evaluator=self.evaluator,
                        seeds=tuple(self.train_seeds if seeds is None else seeds), phase=phase,
                        options=self.eval_options())

    def with_(self, **changes: Any) -> EvolutionConfig:
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("train_seeds", "validation_seeds", "test_seeds", "cache_from"):
            d[k] = list(d[k])
        d["objectives"] = [list(o) for o in self.objectives]
        return d

    @classmethod
    def from_dict(cls, d: Any, *, where: str = "run config") -> EvolutionConfig:
        """A config from its :meth:`to_dict` form (a stored config or a TOML table).

        Raises:
            ConfigError: one line naming the field with a missing, unknown or mistyped value.
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"{where} must be a table of settings, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown setting {unknown[0]!r}; expected one of: "
                              f"{', '.join(sorted(known))}")
        out = {k: _coerce(k, v, where) for k, v in d.items()}
        return cls(**out)

    @classmethod
    def from_toml(cls, path: str | Path, **base: Any) -> EvolutionConfig:
        """A config from a TOML file of :class:`EvolutionConfig` fields over ``base``.

        Raises:
            ConfigError: unreadable or malformed file, unknown or mistyped setting.
        """
        return cls.from_dict({**base, **read_toml(path)}, where=str(path))


def read_toml(path: str | Path) -> dict[str, Any]:
    """The table of a TOML file (``tomllib``), with one-line errors."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None


_INT_TUPLES = ("train_seeds", "validation_seeds", "test_seeds")
_OPTIONAL_INT = ("generations", "max_evaluations")
_OPTIONAL_STR = ("protocol", "preset", "hurdle_env", "fidelity")
_INTS = ("population", "max_size", "seed", "threads", "remutate", "tournament", "sample",
         "group")
_STRS = ("env", "budget", "warm_start", "evaluator", "device", "schedule", "mutation",
         "selection")


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _coerce(name: str, value: Any, where: str) -> Any:
    """``value`` checked (and converted to tuples) for field ``name``."""
    def bad(expected: str) -> ConfigError:
        return ConfigError(f"{where}: setting {name!r} must be {expected}, got {value!r}")

    if name in _INT_TUPLES:
        if not isinstance(value, Sequence) or isinstance(value, str) or \
                not all(_is_int(s) for s in value):
            raise bad("a list of integers")
        return tuple(value)
    if name == "cache_from":
        if not isinstance(value, Sequence) or isinstance(value, str) or \
                not all(isinstance(s, str) for s in value):
            raise bad("a list of run directories")
        return tuple(value)
    if name == "objectives":
        ok = isinstance(value, Sequence) and not isinstance(value, str) and all(
            isinstance(o, Sequence) and not isinstance(o, str) and len(o) == 2
            and isinstance(o[0], str) and isinstance(o[1], (int, float))
            and not isinstance(o[1], bool) for o in value)
        if not ok:
            raise bad("a list of [score name, weight] pairs")
        return tuple((str(n), float(w)) for n, w in value)
    if name in _OPTIONAL_INT:
        if value is not None and not _is_int(value):
            raise bad("an integer or absent")
        return value
    if name in _OPTIONAL_STR:
        if value is not None and not isinstance(value, str):
            raise bad("a string or absent")
        return value
    if name in _INTS:
        if not _is_int(value):
            raise bad("an integer")
        return value
    if name in _STRS:
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if name in ("kappa", "crossover"):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise bad("a number")
        return float(value)
    if name == "max_cpu_hours":
        if value is not None and (not isinstance(value, (int, float)) or isinstance(value, bool)):
            raise bad("a number or absent")
        return None if value is None else float(value)
    if name == "hurdle":
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    raise bad("a known setting")  # pragma: no cover - every field is listed above
