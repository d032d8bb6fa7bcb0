"""Registry of search languages (primitive sets) by name, so graphs pickle as plain data.

A language is registered as the import path ``"module:function"`` of a function returning
its :class:`TypedPrimitiveSet`, not as the set itself: a worker process (process pool, Ray)
resolves the same language from a graph's ``language`` field by importing that path. The
registry follows the rule of :class:`metapg_gp.registry.Registry` (a taken name is refused
unless ``overwrite=True``); each set is built once, on first use.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from metapg_gp.errors import ConfigError
from metapg_gp.language.primitive_set import TypedPrimitiveSet
from metapg_gp.registry import Registry

LanguageFactory = Callable[[], TypedPrimitiveSet]

LANGUAGES: Registry[str] = Registry(
    "language", {"actor_critic": "primitives.actor_critic:build_actor_critic_set"})
_BUILT: dict[str, TypedPrimitiveSet] = {}  # by import path: an overwritten name rebuilds


def get_language(name: str) -> TypedPrimitiveSet:
    """The primitive set registered under ``name`` (built once, on first use).

    Raises:
        ConfigError: unknown language, or its import path does not resolve.
    """
    target = LANGUAGES.lookup(name)
    if target not in _BUILT:
        module, attr = target.split(":")
        try:
            factory: LanguageFactory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise ConfigError(f"language {name!r}: cannot import {target!r}: {exc}") from None
        _BUILT[target] = factory()
    return _BUILT[target]


def register_language(name: str, factory: str | LanguageFactory, *,
                      overwrite: bool = False) -> str:
    """Register a function returning a primitive set as the language ``name``.

    For the process and Ray backends, register in a module named in ``METAPG_PLUGINS``
    (see :mod:`metapg_gp.plugins`), so worker processes know the name too.

    Args:
        name: The name graphs carry in their ``language`` field.
        factory: ``"module:function"``, or a module-level function (registered by its
            import path, which worker processes import).
        overwrite: Replace a language of the same name instead of refusing.

    Returns:
        The registered import path.

    Raises:
        ConfigError: the name is taken (and ``overwrite`` is False), or ``factory`` has no
            import path (a lambda, a nested function, a function of ``__main__``).
    """
    target = factory if isinstance(factory, str) else _import_path(name, factory)
    module, _, attr = target.partition(":")
    if not module or not attr:
        raise ConfigError(f"language {name!r}: expected 'module:function', got {target!r}")
    return LANGUAGES.register(name, target, overwrite=overwrite)


def _import_path(name: str, factory: LanguageFactory) -> str:
    module = getattr(factory, "__module__", None)
    qualname = getattr(factory, "__qualname__", "")
    if not module or module == "__main__" or "." in qualname or "<" in qualname:
        raise ConfigError(f"language {name!r}: {factory!r} has no import path a worker "
                          "process could use; pass a module-level function of an importable "
                          "module, or 'module:function'")
    return f"{module}:{qualname}"


__all__ = ["LANGUAGES", "LanguageFactory", "get_language", "register_language"]
