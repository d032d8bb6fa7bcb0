"""One rule for every registry of named things (base layer): envs, budgets, presets, languages.

As gymnasium's ``register`` / ``make``: :meth:`Registry.register` adds a name and refuses a
taken one unless ``overwrite=True``; :meth:`Registry.lookup` returns the value of a name and,
on a miss, first imports the modules named in ``METAPG_PLUGINS`` (:mod:`metapg_gp.plugins`)
and looks again, so a name a plugin registers is known in every process. Errors are one line:

- ``env 'x' is already registered (pass overwrite=True)``
- ``unknown env 'x'; expected one of: ant, cartpole, ...`` (the known names, sorted)
- ``env must be a name, got int``

A registry is a mapping (``ENV_SPECS["walker"]``, ``for name in PRESETS``); assigning or
deleting an item directly (tests clean up that way) bypasses the taken-name check.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, MutableMapping
from typing import Generic, TypeVar

from metapg_gp.errors import ConfigError
from metapg_gp.plugins import load_plugins

T = TypeVar("T")


class Registry(MutableMapping[str, T], Generic[T]):
    """Named values of one kind.

    Args:
        kind: What a value is, for messages (``"env"``, ``"budget"``, ...).
        entries: The built-in entries, in display order.
    """

    def __init__(self, kind: str, entries: Mapping[str, T] | None = None) -> None:
        self.kind = kind
        self._entries: dict[str, T] = dict(entries or {})

    def register(self, name: str, value: T, *, overwrite: bool = False) -> T:
        """Add ``value`` as ``name``; returns it.

        Raises:
            ConfigError: ``name`` is not a string, or is taken (and ``overwrite`` is False).
        """
        self._check_name(name)
        if name in self._entries and not overwrite:
            raise ConfigError(f"{self.kind} {name!r} is already registered "
                              "(pass overwrite=True)")
        self._entries[name] = value
        return value

    def lookup(self, name: str) -> T:
        """The value registered as ``name`` (plugins are loaded on a miss).

        Raises:
            ConfigError: ``name`` is not a string, or unknown (the message lists the known
                names).
        """
        self._check_name(name)
        if name not in self._entries:
            load_plugins()
        if name not in self._entries:
            raise ConfigError(f"unknown {self.kind} {name!r}; expected one of: "
                              f"{', '.join(sorted(self._entries))}")
        return self._entries[name]

    def _check_name(self, name: object) -> None:
        if not isinstance(name, str):
            raise ConfigError(f"{self.kind} must be a name, got {type(name).__name__}")

    # Mapping protocol: plain dict semantics, no plugin loading.
    def __getitem__(self, name: str) -> T:
        return self._entries[name]

    def __setitem__(self, name: str, value: T) -> None:
        self._entries[name] = value

    def __delitem__(self, name: str) -> None:
        del self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {sorted(self._entries)})"


__all__ = ["Registry"]
