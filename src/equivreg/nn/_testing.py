"""Equivariance checks that ship with the library (after e3nn's ``assert_equivariant``)."""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import nn

from ..geometry import uniform_rotation

__all__ = ["EQUIVARIANCE_TOLERANCE", "rotate_vectors", "equivariance_error", "assert_equivariant"]

#: Relative equivariance error allowed per dtype (one table, as e3nn keeps): float64 leaves ~1e-14
#: of rounding through a whole encoder; float32 ~1e-6, with margin for mean-pooled features that
#: cancel to ~1e-4 of the per-point values (equivreg.registration's ``Precision.AUTO`` notes).
EQUIVARIANCE_TOLERANCE = {torch.float64: 1e-9, torch.float32: 1e-4}


def rotate_vectors(x: torch.Tensor, R: torch.Tensor, vector_dim: int) -> torch.Tensor:
    """Apply ``v ↦ v R`` to the length-3 axis ``vector_dim`` of ``x`` (row-vector convention)."""
    if x.shape[vector_dim] != 3:
        raise ValueError(f"axis {vector_dim} of a {tuple(x.shape)} tensor is not a 3-vector axis")
    return (x.movedim(vector_dim, -1) @ R.to(x.dtype)).movedim(-1, vector_dim)


def equivariance_error(
    fn: Callable[[torch.Tensor], torch.Tensor],
    x: torch.Tensor,
    *,
    in_vector_dim: int = 2,
    out_vector_dim: int | None = 2,
    n_rotations: int = 3,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
) -> float:
    """Largest relative error ``‖f(x R) − f(x) R‖ / ‖f(x)‖`` over random rotations ``R``.

    ``fn`` may be an ``nn.Module``: a copy of it is converted to ``dtype`` (float64 by default) and
    its ``training`` flag is kept. ``out_vector_dim=None`` checks invariance ``f(x R) = f(x)``.
    The global RNG is re-seeded before each call, so stochastic layers (ball sampling) draw alike.
    """
    if isinstance(fn, nn.Module):
        fn = copy.deepcopy(fn).to(dtype)
    x = x.to(dtype)
    rotations = uniform_rotation(n_rotations, generator=torch.Generator().manual_seed(seed), dtype=dtype)

    def call(inp: torch.Tensor) -> torch.Tensor:
        torch.manual_seed(seed)
        out = fn(inp)
        return out[0] if isinstance(out, tuple) else out

    with torch.no_grad():
        ref = call(x)
        worst = 0.0
        for R in rotations:
            out = call(rotate_vectors(x, R, in_vector_dim))
            expected = ref if out_vector_dim is None else rotate_vectors(ref, R, out_vector_dim)
            err = float((out - expected).norm() / expected.norm().clamp_min(torch.finfo(dtype).tiny))
            worst = max(worst, err)
    return worst


def assert_equivariant(
    fn: Callable[[torch.Tensor], torch.Tensor],
    x: torch.Tensor,
    *,
    in_vector_dim: int = 2,
    out_vector_dim: int | None = 2,
    tolerance: float | None = None,
    dtype: torch.dtype = torch.float64,
    n_rotations: int = 3,
    seed: int = 0,
) -> float:
    """Raise ``AssertionError`` unless ``fn`` is SO(3)-equivariant to ``tolerance`` (relative; default:
    :data:`EQUIVARIANCE_TOLERANCE` of ``dtype``).

    Returns the measured error.

    >>> from equivreg.nn import VNLinear
    >>> err = assert_equivariant(VNLinear(4, 5), torch.randn(2, 4, 3, 7))
    >>> err < 1e-12
    True
    """
    err = equivariance_error(
        fn, x, in_vector_dim=in_vector_dim, out_vector_dim=out_vector_dim, n_rotations=n_rotations, seed=seed, dtype=dtype
    )
    tolerance = EQUIVARIANCE_TOLERANCE[dtype] if tolerance is None else tolerance
    kind = "invariance" if out_vector_dim is None else "equivariance"
    if not err <= tolerance:
        raise AssertionError(f"{kind} error {err:.3e} exceeds {tolerance:.1e} ({dtype})")
    return err
