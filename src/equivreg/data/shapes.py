"""Procedural shapes: the embedded default data (no files needed), deterministic per seed.

Every shape is star-shaped about the origin: a radial function ``r(u)`` on the unit sphere displaces
an icosphere, so the mesh is watertight and ``‖x‖ < r(x/‖x‖)`` is an exact inside test. Each family
is randomised so that a shape has no rotational symmetry, except those marked ``symmetric``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["ShapeFamily", "SHAPE_FAMILIES", "procedural_mesh", "procedural_points"]

RadialFn = Callable[[np.ndarray], np.ndarray]  # unit directions [M, 3] -> radii [M]


@dataclass(frozen=True)
class ShapeFamily:
    make: Callable[[np.random.Generator], RadialFn]
    symmetric: bool
    description: str


def _bumps(rng: np.random.Generator, n: int, amp: tuple[float, float], sharp: tuple[float, float]) -> RadialFn:
    centres = rng.normal(size=(n, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    amps = rng.uniform(*amp, size=n)
    kappa = rng.uniform(*sharp, size=n)
    return lambda u: (amps * np.exp(kappa * (u @ centres.T - 1.0))).sum(axis=1)


def _blob(rng: np.random.Generator) -> RadialFn:
    bumps = _bumps(rng, 6, (-0.25, 0.6), (2.0, 8.0))
    return lambda u: 0.8 + bumps(u)


def _superellipsoid(rng: np.random.Generator) -> RadialFn:
    axes = np.sort(rng.uniform(0.45, 1.0, size=3))[::-1] * [1.0, 0.8, 0.6]
    eps = rng.uniform(0.35, 1.0)
    taper = rng.normal(size=3)
    taper *= rng.uniform(0.2, 0.35) / np.linalg.norm(taper)
    bump = _bumps(rng, 1, (0.2, 0.35), (6.0, 10.0))

    def r(u: np.ndarray) -> np.ndarray:
        base = ((np.abs(u / axes) ** (2.0 / eps)).sum(axis=1)) ** (-eps / 2.0)
        return base * (1.0 + u @ taper) + bump(u)

    return r


def _rounded_box(rng: np.random.Generator) -> RadialFn:
    half = rng.uniform(0.4, 1.0, size=3)
    p = rng.uniform(4.0, 8.0)  # L^p "box-ness"
    bumps = _bumps(rng, 2, (0.15, 0.3), (8.0, 14.0))
    return lambda u: ((np.abs(u / half) ** p).sum(axis=1)) ** (-1.0 / p) + bumps(u)


def _sphere(rng: np.random.Generator) -> RadialFn:
    return lambda u: np.full(len(u), 0.8)


SHAPE_FAMILIES: dict[str, ShapeFamily] = {
    "blob": ShapeFamily(_blob, False, "smooth random blob (six Gaussian bumps on a sphere)"),
    "superellipsoid": ShapeFamily(_superellipsoid, False, "tapered superellipsoid with one bump"),
    "rounded-box": ShapeFamily(_rounded_box, False, "rounded box with two bumps"),
    "sphere": ShapeFamily(_sphere, True, "sphere (every rotation is a symmetry)"),
}


def procedural_mesh(family: str, seed: int = 0, subdivisions: int = 4):
    """A watertight ``trimesh.Trimesh`` of ``family`` (see :data:`SHAPE_FAMILIES`), deterministic per seed."""
    import trimesh

    if family not in SHAPE_FAMILIES:
        raise ValueError(f"unknown shape family {family!r}: choose from {', '.join(SHAPE_FAMILIES)}")
    radial = SHAPE_FAMILIES[family].make(np.random.default_rng(seed))
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    u = np.asarray(sphere.vertices)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    return trimesh.Trimesh(vertices=u * radial(u)[:, None], faces=sphere.faces, process=False)


def procedural_points(family: str, seed: int = 0, n: int = 1024) -> np.ndarray:
    """``n`` points sampled uniformly on the surface of :func:`procedural_mesh` ``[n, 3]``.

    >>> procedural_points("blob", seed=3, n=100).shape
    (100, 3)
    """
    import trimesh

    pts, _ = trimesh.sample.sample_surface(procedural_mesh(family, seed), n, seed=seed)
    return np.asarray(pts, dtype=np.float64)
