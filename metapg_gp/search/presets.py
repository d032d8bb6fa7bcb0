"""Named run settings (one table): a quick Pendulum smoke run and the paper's sizes, and the
config of a new run resolved from a preset, a TOML file and overrides (:func:`resolve_config`).

Paper Sec. 4 "Meta-training details": population 1,000, graphs of at most 60 nodes, 10 seeds
per phase, ~100K evaluated graphs per experiment on RWRL/Gym (Brax: population 100, 80
nodes, 4 seeds, ~200K graphs on Ant and ~50K on Humanoid: ``ant-paper``,
``humanoid-paper``). ``pendulum-quick`` is sized to finish within 10 minutes on 2 cores with
the "quick" training budget and still show a front; the budgets themselves are in
:mod:`metapg_gp.scoring.budgets`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from metapg_gp.errors import ConfigError
from metapg_gp.registry import Registry
from metapg_gp.search.config import EvolutionConfig


@dataclass(frozen=True, kw_only=True)
class Preset:
    """One row of :data:`PRESETS`.

    Args:
        name: ``metapg evolve --preset`` name.
        env: Training env (paper App. C).
        population: Population size.
        generations: Generations after generation 0 (None: until ``max_evaluations``).
        max_evaluations: Evaluation budget (paper: ~100K graphs per experiment).
        seeds: Seeds per phase (S_train, S_valid, S_test each this size).
        budget: Training budget name ("quick" or "paper").
        max_size: Maximum graph size.
        description: One line for ``metapg presets``.
        settings: Further :class:`EvolutionConfig` fields (``protocol``, ``schedule``,
            ``fidelity``, ...); overrides win over them.
    """

    name: str
    env: str
    population: int
    generations: int | None
    max_evaluations: int | None
    seeds: int
    budget: str
    max_size: int = 60
    description: str = ""
    settings: Mapping[str, Any] = field(default_factory=dict)

    def config(self, **overrides: Any) -> EvolutionConfig:
        """The run config of this preset with ``overrides`` (None values are ignored).

        Raises:
            ConfigError: an override out of range (``seeds=0`` included).
        """
        n = overrides.pop("seeds", None)
        n = self.seeds if n is None else n
        base: dict[str, Any] = {"env": self.env, "population": self.population,
                                "generations": self.generations,
                                "max_evaluations": self.max_evaluations, "budget": self.budget,
                                "max_size": self.max_size, "preset": self.name,
                                **EvolutionConfig.seed_sets(n), **self.settings}
        base.update({k: v for k, v in overrides.items() if v is not None})
        return EvolutionConfig(**base)


def _brax_paper(env: str, label: str, evaluations: int) -> Preset:
    """Sec. 4 "Meta-training details" for the Brax envs: population 100, graphs of at most 80
    nodes, 4 seeds per phase, ~200K (Ant) / ~50K (Humanoid) evaluated graphs."""
    return Preset(name=f"{env}-paper", env=env, population=100, generations=None,
                  max_evaluations=evaluations, seeds=4, budget="paper", max_size=80,
                  description=f"paper scale on {label} (Sec. 4): population 100, 80-node "
                              f"graphs, ~{evaluations // 1000}K evaluations, 4 seeds")


def _paper(env: str, label: str) -> Preset:
    return Preset(name=f"{env}-paper", env=env, population=1000, generations=None,
                  max_evaluations=100_000, seeds=10, budget="paper",
                  description=f"paper scale on {label} (Sec. 4): population 1000, "
                              "~100K evaluations, 10 seeds")


PRESETS: Registry[Preset] = Registry("preset", {p.name: p for p in (
    # group 6: a worker trains six candidates as one lockstep, 1.6-1.75x less CPU per
    # quick-budget candidate (docs/results/trainer-batched); generational, so the run's
    # records and front are those of group 1
    Preset(name="pendulum-quick", env="pendulum", population=12, generations=5,
           max_evaluations=None, seeds=2, budget="quick", settings={"group": 6},
           description="smoke run: a small front on Gym Pendulum in < 10 min on 2 cores"),
    Preset(name="pendulum-ladder", env="pendulum", population=24, generations=None,
           max_evaluations=400, seeds=3, budget="paper",
           settings={"protocol": "train200-eval2000", "schedule": "async",
                     "fidelity": "pendulum"},
           description="discovery on Gym Pendulum: the paper budget (protocol "
                       "train200-eval2000) on 3 seeds after the paper hurdle, the top third "
                       "re-scored on 10 seeds (fidelity ladder 'pendulum'), async"),
    _paper("pendulum", "Gym Pendulum"),
    _paper("cartpole", "RWRL Cartpole"),
    _paper("walker", "RWRL Walker"),
    _brax_paper("ant", "Brax Ant (MuJoCo Ant-v5 here)", 200_000),
    _brax_paper("humanoid", "Brax Humanoid (MuJoCo Humanoid-v5 here)", 50_000),
)})
DEFAULT_PRESET = "pendulum-quick"


def register_preset(preset: Preset, *, overwrite: bool = False) -> Preset:
    """Add a preset (``metapg evolve --preset NAME``); see :mod:`metapg_gp.plugins` for
    making it known to worker processes.

    Raises:
        ConfigError: the name is taken (and ``overwrite`` is False).
    """
    return PRESETS.register(preset.name, preset, overwrite=overwrite)


def get_preset(name: str) -> Preset:
    """A preset by name.

    Raises:
        ConfigError: one line naming the bad name and the known ones.
    """
    return PRESETS.lookup(name)


def resolve_config(preset: str | None = None, *, seeds: int | None = None,
                   toml: str | Path | None = None,
                   overrides: Mapping[str, Any] | None = None) -> EvolutionConfig:
    """The checked config of a new run: preset < TOML file < overrides (``metapg evolve``).

    Args:
        preset: Preset name (default :data:`DEFAULT_PRESET`).
        seeds: Seeds per phase of the preset (None: the preset's). Applied to the preset, so
            seed lists in the TOML file win over it.
        toml: A TOML file of :class:`EvolutionConfig` fields over the preset's.
        overrides: Fields over the file's (:class:`EvolutionConfig` names and types, as
            :meth:`EvolutionConfig.from_dict` checks them); None values are ignored.

    Returns:
        The config with ``protocol`` pinned to the protocol the budget evaluates (the cache
        keys hold it by name), its env, budget, protocol and hurdle env known, its evaluator
        loadable, its fidelity ladder (if any) known and fitting the run, and its
        ``cache_from`` run directories readable.

    Raises:
        ConfigError: one line naming the bad preset, file, setting or value.
        StoreError: a ``cache_from`` directory that is not a readable run store.
    """
    from metapg_gp.envs import get_env
    from metapg_gp.scoring.budgets import get_budget
    from metapg_gp.search.store import RunStore
    from metapg_gp.search.tasks import load_evaluator

    config = get_preset(preset or DEFAULT_PRESET).config(seeds=seeds)
    if toml is not None:
        config = EvolutionConfig.from_toml(toml, **config.to_dict())
    given = {k: v for k, v in (overrides or {}).items() if v is not None}
    if given:
        config = EvolutionConfig.from_dict({**config.to_dict(), **given}, where="overrides")
    spec = get_budget(config.budget).spec(config.env, protocol=config.protocol)
    config = config.with_(protocol=spec.protocol)
    if config.hurdle_env is not None:
        get_env(config.hurdle_env)
    load_evaluator(config.evaluator)
    if config.fidelity is not None:
        from metapg_gp.search.ladder import RungSpecs

        RungSpecs(config)  # the ladder is known and fits the env, budget and seeds
    for d in config.cache_from:
        RunStore.open(d, readonly=True).close()
    return config


def describe_presets() -> str:
    """The ``metapg presets`` table: sizes and budgets of every preset."""
    head = ("name", "env", "population", "generations", "max evals", "seeds", "budget")
    rows = [(p.name, p.env, str(p.population), str(p.generations or "-"),
             str(p.max_evaluations or "-"), str(p.seeds), p.budget) for p in PRESETS.values()]
    widths = [max(len(r[i]) for r in (head, *rows)) for i in range(len(head))]
    lines = ["  ".join(x.ljust(w) for x, w in zip(head, widths)).rstrip()]
    for p, r in zip(PRESETS.values(), rows):
        lines.append("  ".join(x.ljust(w) for x, w in zip(r, widths)).rstrip())
        lines.append(f"    {p.description}")
        budget = budget_description(p.budget, p.env, p.settings.get("protocol"))
        if budget:
            lines.append(f"    {budget}")
    return "\n".join(lines)


def budget_description(budget: str, env: str, protocol: str | None = None) -> str:
    """What a budget means on an env (from :mod:`metapg_gp.scoring.budgets`); empty if unknown.

    Args:
        budget: Budget name.
        env: Env name.
        protocol: Episode-length protocol (None: the budget's for the env).
    """
    try:
        from metapg_gp.scoring.budgets import get_budget

        plan = get_budget(budget)
        return plan.describe(plan.spec(env, protocol=protocol))
    except ConfigError:
        return ""
