"""Choosing evenly spread items of a source (the cloud-level sampling lives in :mod:`equivreg.cloud`)."""

from __future__ import annotations

import numpy as np

__all__ = ["evenly_spaced"]


def evenly_spaced(n: int, k: int | None) -> list[int]:
    """``k`` indices evenly spread over ``range(n)`` (all of them if ``k`` is None or ≥ n): sources
    list shapes by class, so a prefix would be one class.

    >>> evenly_spaced(10, 3)
    [0, 4, 9]
    """
    if k is None or k >= n:
        return list(range(n))
    return [int(i) for i in np.linspace(0, n - 1, k).round()]
