"""Package attributes loaded on first use (PEP 562), so that importing a package stays light."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

__all__ = ["lazy_attributes"]


def lazy_attributes(package: str, namespace: dict[str, Any], names: dict[str, str]) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for ``package`` whose ``names`` map an attribute to the module (relative
    to ``package``) that defines it; a loaded attribute is kept in ``namespace`` (the package's globals).

    >>> getattr_, dir_ = lazy_attributes("equivreg", {}, {"read_points": ".io"})
    >>> getattr_("read_points").__name__, "read_points" in dir_()
    ('read_points', True)
    """

    def __getattr__(name: str) -> Any:  # noqa: ANN401
        if name not in names:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(names[name], package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(names))

    return __getattr__, __dir__
