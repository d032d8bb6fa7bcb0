"""Registry of search languages (primitive sets) by name, so graphs pickle as plain data."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from metapg_gp.primitive_set import TypedPrimitiveSet

LANGUAGES: dict[str, str] = {"actor_critic": "primitives.actor_critic:actor_critic_set"}


def get_language(name: str) -> TypedPrimitiveSet:
    """The primitive set registered under ``name`` (built on first use).

    Raises:
        ValueError: unknown language.
    """
    try:
        target = LANGUAGES[name]
    except KeyError:
        raise ValueError(f"unknown language {name!r}; expected one of: "
                         f"{', '.join(sorted(LANGUAGES))}") from None
    module, attr = target.split(":")
    factory: Callable[[], TypedPrimitiveSet] = getattr(importlib.import_module(module), attr)
    return factory()


def register_language(name: str, target: str) -> None:
    """Register ``"module:function"`` returning a primitive set under ``name``."""
    LANGUAGES[name] = target
