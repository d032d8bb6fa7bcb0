"""metapg-gp: MetaPG (arXiv 2204.04292) as a DEAP genetic-programming extension.

Loss functions of an actor-critic algorithm are typed DAGs (:class:`LossGraph`) over the
paper's search language (App. A.1); DEAP's NSGA-II evolves them; a stable-baselines3 SAC
subclass and a lockstep multi-seed trainer train agents with them; SymPy prints them.

What a user needs is exported here (``from metapg_gp import get_loss, evaluate, EvolvedSAC``;
the registries' ``register_*`` / ``get_*`` pairs; :data:`__all__` lists every name), each
imported on first access, so ``import metapg_gp`` does no work and has no side effect. The
package is
layered; each folder imports only from the ones before it (``tests/test_layout.py`` checks):

1. ``errors``, ``status``, ``plugins``, ``registry``: base types, the registry rule;
2. ``language/``: kinds and shapes, the typed primitive set, the network contract, symbols;
3. ``genome/``: the DAG, mutation, DEAP trees, compilation, the gradient fingerprint;
4. ``zoo``, ``formulas``: the published losses and how a loss reads;
5. ``train/``: hyperparameters, the lockstep trainer, ``EvolvedSAC``, SB3 baselines;
6. ``envs/``: env specs, perturbation grids, protocols, the registry;
7. ``scoring/``: records, fitness (Eq. 1-3), budgets, ``evaluate``;
8. ``search/``: run config, NSGA-II parts, the loop, store and cache, backends, phases,
   presets, results, tuning;
9. ``reports/``: tables, exports, progress, plots, reproduction of the paper;
10. ``cli/``: the ``metapg`` command.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# What a user needs, by the module that defines it; imported on first access (PEP 562).
_EXPORTS: dict[str, tuple[str, ...]] = {
    "metapg_gp.errors": ("ConfigError", "MetaPGError"),
    "metapg_gp.registry": ("Registry",),
    "metapg_gp.language.kinds": ("Tensor",),
    "metapg_gp.language.primitive_set": ("InputSpec", "OutputSpec", "PrimitiveError",
                                         "TypedPrimitiveSet"),
    "metapg_gp.language.registry": ("get_language", "register_language"),
    "metapg_gp.genome.graph": ("GraphError", "LossGraph"),
    "metapg_gp.genome.sampling": ("pad",),
    "metapg_gp.genome.compile": ("CompiledLoss", "compile_graph"),
    "metapg_gp.genome.fingerprint": ("fingerprint",),
    "metapg_gp.genome.mutation": ("get_mutation", "mutate"),
    "metapg_gp.genome.trees": ("from_trees", "to_trees"),
    "metapg_gp.zoo": ("get_loss",),
    "metapg_gp.train.hyperparams": ("SACHyperparams",),
    "metapg_gp.train.sb3": ("EvolvedSAC",),
    "metapg_gp.train.lockstep": ("LockstepTrainer",),
    "metapg_gp.envs.spec": ("EnvSpec", "Protocol"),
    "metapg_gp.envs.registry": ("get_env", "register_env"),
    "metapg_gp.scoring.budgets": ("Budget", "get_budget", "register_budget"),
    "metapg_gp.scoring.evaluate": ("evaluate",),
    "metapg_gp.scoring.records": ("EvalResult",),
    "metapg_gp.search.config": ("EvolutionConfig",),
    "metapg_gp.search.evolve": ("Evolution", "EvolutionResult"),
    "metapg_gp.search.loop": ("NSGA2Loop",),
    "metapg_gp.search.es": ("OnePlusLambda",),
    "metapg_gp.search.presets": ("Preset", "get_preset", "register_preset"),
}
_SUBMODULES = ("formulas", "zoo")  # exported as modules: metapg_gp.formulas.show(...)
_LAZY = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted([*_LAZY, *_SUBMODULES, "__version__"])


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        value = importlib.import_module(f"metapg_gp.{name}")
    elif name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    else:
        raise AttributeError(f"module 'metapg_gp' has no attribute {name!r}")
    globals()[name] = value  # the next access skips __getattr__
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
