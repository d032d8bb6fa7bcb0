"""A tuning's settings (:class:`TuneConfig`): what they may be, the env spec and search space
they resolve to, and how the settings stored in a run directory are read back and compared
with the ones a resumed run is given.

A tuning run directory is named ``<loss>-<env>`` (:func:`run_dir_name`) under a root
(``runs/tune`` by default; ``metapg reproduce transfer`` looks there).
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from metapg_gp.errors import ConfigError
from metapg_gp.search.store import StoreError
from metapg_gp.search.tasks import DEFAULT_EVALUATOR
from metapg_gp.search.tuning.spaces import SAMPLERS, grid_size, search_space, tuning_seeds

FORMAT = "metapg-tune/1"
DEFAULT_TRIALS = 24  # tpe and random; grid: the whole grid
MAX_TRIALS_FACTOR = 5  # at most this many trials per distinct configuration asked for
BASELINE_LOSSES = ("sb3-sac", "sb3-ppo")


def loss_name(loss: str) -> str:
    """The name a tuning run directory uses for ``loss``: a zoo or baseline name as is, a
    graph file by its stem."""
    return Path(loss).stem if loss.endswith(".json") else loss


def run_dir_name(loss: str, env: str) -> str:
    """``<loss>-<env>``: the tuning run directory of ``loss`` on ``env`` under a root
    (``runs/tune`` by default; ``metapg reproduce transfer`` looks there)."""
    return f"{loss_name(loss)}-{env}"


def default_batch(backend: str, workers: int | None) -> int:
    """Trials per batch: ``workers`` if given, else 1 on the serial backend and the CPU
    count otherwise."""
    if workers is not None:
        return workers
    return 1 if backend == "serial" else max(1, os.cpu_count() or 1)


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
FIXED = ("loss", "env", "sampler", "seeds", "budget", "protocol", "kappa", "seed",
         "evaluator", "task")


def check_config(config: TuneConfig) -> tuple[Any, dict[str, tuple[Any, ...]]]:
    """The env spec and search space of ``config``.

    Raises:
        ConfigError: one line for any bad setting.
    """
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


def graph_of(config: TuneConfig) -> Any:
    """The graph a tuning trains (baselines: ``sac``, the loss SB3's SAC implements; its
    fingerprint keys the baseline's records, as in ``metapg reproduce``)."""
    from metapg_gp.zoo import get_loss

    return get_loss("sac" if config.algorithm != "graph" else config.loss)


def resumed_config(run_dir: Path, stored: dict[str, Any],
                   given: TuneConfig | None) -> TuneConfig:
    """The settings stored in a tuning's run store, with ``given``'s trial budget.

    Args:
        run_dir: The run directory (named in errors).
        stored: The run store's config.
        given: The settings the run is resumed with (None: the stored ones).

    Raises:
        StoreError: the store does not hold a tuning, or its settings are malformed.
        ConfigError: one line naming each setting of ``given`` that differs (but ``trials``
            and ``batch``).
    """
    if stored.get("format") != FORMAT or not isinstance(stored.get("graph_json"), str):
        raise StoreError(f"{run_dir} holds a run store that is not a tuning "
                         f"(format {stored.get('format')!r}); pick another --run-dir")
    known = {k: v for k, v in stored.items() if k in TuneConfig.__dataclass_fields__}
    try:
        old = TuneConfig(**known)
    except TypeError as exc:
        raise StoreError(f"{run_dir}: malformed tuning config ({exc})") from None
    if given is None:
        return old
    was, mine = old.to_dict(), given.to_dict()
    if given.protocol is None:  # the paper's protocol, stored by name
        mine["protocol"] = old.protocol
    if given.loss != old.loss and given.loss.endswith(".json") \
            and graph_of(given).to_json() == stored["graph_json"]:
        mine["loss"] = old.loss  # the same graph from another path
    diff = [f"{k} {was[k]!r} (given {mine[k]!r})" for k in FIXED if mine[k] != was[k]]
    if diff:
        raise ConfigError(f"run directory {run_dir} holds a tuning with other "
                          f"settings: {'; '.join(diff)}; repeat its settings to resume "
                          "it or pick another --run-dir")
    return TuneConfig(**{**was, "trials": given.trials or old.trials})
