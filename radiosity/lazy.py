"""Package attributes imported on first use, so that importing the package itself is cheap."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping

__all__ = ["lazy_attributes"]


def lazy_attributes(package: str, where: Mapping[str, str], public: Iterable[str],
                    namespace: dict) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for a package's ``__init__``: attribute ``name`` is taken
    from submodule ``where[name]`` of ``package`` when first asked for, then kept in the
    package's ``namespace`` (its ``globals()``)."""

    def __getattr__(name: str):
        try:
            module = where[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(importlib.import_module(f".{module}", package), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__
