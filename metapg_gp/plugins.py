"""User extensions that every process sees (base layer).

Registries (:class:`metapg_gp.registry.Registry`: ``register_env`` / ``get_env``,
``register_budget`` / ``get_budget``, ``register_preset`` / ``get_preset``,
``register_language`` / ``get_language``, all exported by :mod:`metapg_gp`) live in each
process. A name registered in a user's script is unknown to a worker process of the process
or Ray backend, so registrations belong in an importable module named in the environment
variable ``METAPG_PLUGINS`` (comma-separated module names): a registry that misses a name
imports those modules once and looks again, in the driver and in every worker alike.
"""

from __future__ import annotations

import importlib
import os

from metapg_gp.errors import ConfigError

PLUGINS_VAR = "METAPG_PLUGINS"
_loaded: set[str] = set()


def load_plugins() -> list[str]:
    """Import the modules named in ``METAPG_PLUGINS`` not imported yet; returns their names.

    Raises:
        ConfigError: one line when a named module cannot be imported.
    """
    new = []
    for name in filter(None, (n.strip() for n in os.environ.get(PLUGINS_VAR, "").split(","))):
        if name in _loaded:
            continue
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise ConfigError(f"{PLUGINS_VAR} names {name!r}, which cannot be imported: "
                              f"{exc}") from None
        _loaded.add(name)
        new.append(name)
    return new
