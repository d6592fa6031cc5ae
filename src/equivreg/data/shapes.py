"""Procedural shapes: the embedded default data (no files needed), deterministic per seed.

A shape is a union of primitives, each with an exact inside test (ellipsoid, box, capsule,
cylinder, torus, and star-shaped bodies ``‖x − c‖ < r(direction)``). The mesh is the primitives'
tessellations joined by an exact boolean union (manifold3d), so it is watertight, and
:meth:`ProceduralShape.contains` is the analytic inside test of the same solid (up to tessellation).
Families are randomised so that a shape has no rotational symmetry, except those marked
``symmetric`` (a symmetric shape has no unique registration rotation).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .occnet import occnet_normalization

__all__ = [
    "Primitive",
    "ProceduralShape",
    "ShapeFamily",
    "SHAPE_FAMILIES",
    "procedural_shape",
    "procedural_mesh",
    "procedural_points",
]


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix()


@dataclass(frozen=True)
class Primitive:
    """A solid in a local frame: world ``x = R @ local + center``."""

    kind: str  # ellipsoid | box | capsule | cylinder | torus | star
    center: np.ndarray  # [3]
    rotation: np.ndarray  # [3, 3]
    params: dict = field(default_factory=dict)

    def local(self, points: np.ndarray) -> np.ndarray:
        return (points - self.center) @ self.rotation  # [N, 3] = Rᵀ (x − c) row-wise

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Exact inside test ``[N] bool`` for world points ``[N, 3]``."""
        p = self.local(points)
        k, a = self.kind, self.params
        if k == "ellipsoid":
            return ((p / a["radii"]) ** 2).sum(axis=1) < 1.0
        if k == "box":
            return (np.abs(p) < a["half"]).all(axis=1)
        if k == "capsule":  # segment along local z from -h to +h
            z = np.clip(p[:, 2], -a["half_height"], a["half_height"])
            return ((p - np.c_[np.zeros((len(p), 2)), z]) ** 2).sum(axis=1) < a["radius"] ** 2
        if k == "cylinder":
            return ((p[:, :2] ** 2).sum(axis=1) < a["radius"] ** 2) & (np.abs(p[:, 2]) < a["half_height"])
        if k == "torus":  # ring in the local xy plane
            ring = np.sqrt((p[:, :2] ** 2).sum(axis=1)) - a["major"]
            return ring**2 + p[:, 2] ** 2 < a["minor"] ** 2
        if k == "star":
            r = np.linalg.norm(p, axis=1)
            u = p / np.maximum(r, 1e-12)[:, None]
            return r < a["radial"](u)
        raise ValueError(f"unknown primitive {k!r}")

    def mesh(self):
        import trimesh

        k, a = self.kind, self.params
        if k == "ellipsoid":
            s = trimesh.creation.icosphere(subdivisions=4)
            m = trimesh.Trimesh(s.vertices * a["radii"], s.faces, process=False)
        elif k == "box":
            m = trimesh.creation.box(extents=2 * np.asarray(a["half"]))
        elif k == "capsule":
            m = trimesh.creation.capsule(height=2 * a["half_height"], radius=a["radius"], count=[32, 32])
        elif k == "cylinder":
            m = trimesh.creation.cylinder(radius=a["radius"], height=2 * a["half_height"], sections=64)
        elif k == "torus":
            m = trimesh.creation.torus(major_radius=a["major"], minor_radius=a["minor"], major_sections=64, minor_sections=32)
        elif k == "star":
            s = trimesh.creation.icosphere(subdivisions=4)
            u = s.vertices / np.linalg.norm(s.vertices, axis=1, keepdims=True)
            m = trimesh.Trimesh(u * a["radial"](u)[:, None], s.faces, process=False)
        else:
            raise ValueError(f"unknown primitive {k!r}")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.rotation, self.center
        return m.apply_transform(T)


@dataclass(frozen=True, eq=False)
class ProceduralShape:
    """A union of primitives, normalised OccNet-style into the unit cube (bounding-box centre at 0,
    largest extent 1). ``contains`` is exact for the solid; ``mesh`` (a ``trimesh.Trimesh`` in the
    normalised frame) is watertight."""

    family: str
    seed: int
    parts: tuple[Primitive, ...]
    symmetric: bool
    loc: np.ndarray  # [3] raw-frame bounding-box centre
    scale: float  # raw-frame largest extent
    mesh: object  # trimesh.Trimesh, normalised frame

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Exact occupancy ``[N] bool`` of normalised-frame points ``[N, 3]``."""
        raw = np.asarray(points, dtype=np.float64) * self.scale + self.loc
        inside = np.zeros(len(raw), dtype=bool)
        for part in self.parts:
            inside |= part.contains(raw)
        return inside

    def surface(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` uniform surface samples and their outward normals, ``([n, 3], [n, 3])``."""
        import trimesh

        m = self.mesh
        pts, faces = trimesh.sample.sample_surface(m, n, seed=rng)
        return np.asarray(pts, dtype=np.float64), np.asarray(m.face_normals[faces], dtype=np.float64)


def _union_mesh(parts: tuple[Primitive, ...]):
    import trimesh

    meshes = [p.mesh() for p in parts]
    if len(meshes) == 1:
        return meshes[0]
    return trimesh.boolean.union(meshes, engine="manifold")


# --- families -------------------------------------------------------------------------------------

I3 = np.eye(3)


def _bumps(rng: np.random.Generator, n: int, amp: tuple[float, float], sharp: tuple[float, float]) -> Callable:
    centres = rng.normal(size=(n, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    amps = rng.uniform(*amp, size=n)
    kappa = rng.uniform(*sharp, size=n)
    return lambda u: (amps * np.exp(kappa * (u @ centres.T - 1.0))).sum(axis=1)


def _star(radial: Callable) -> Primitive:
    return Primitive("star", np.zeros(3), I3, {"radial": radial})


def _blob(rng):
    bumps = _bumps(rng, 6, (-0.25, 0.6), (2.0, 8.0))
    return [_star(lambda u: 0.8 + bumps(u))]


def _superellipsoid(rng):
    axes = np.sort(rng.uniform(0.45, 1.0, size=3))[::-1] * [1.0, 0.8, 0.6]
    eps = rng.uniform(0.35, 1.0)
    taper = rng.normal(size=3)
    taper *= rng.uniform(0.2, 0.35) / np.linalg.norm(taper)
    bump = _bumps(rng, 1, (0.2, 0.35), (6.0, 10.0))
    return [_star(lambda u: ((np.abs(u / axes) ** (2.0 / eps)).sum(axis=1)) ** (-eps / 2.0) * (1.0 + u @ taper) + bump(u))]


def _rounded_box(rng):
    half = rng.uniform(0.4, 1.0, size=3)
    p = rng.uniform(4.0, 8.0)
    bumps = _bumps(rng, 2, (0.15, 0.3), (8.0, 14.0))
    return [_star(lambda u: ((np.abs(u / half) ** p).sum(axis=1)) ** (-1.0 / p) + bumps(u))]


def _torus_knobs(rng):
    major, minor = rng.uniform(0.6, 0.9), rng.uniform(0.15, 0.3)
    parts = [Primitive("torus", np.zeros(3), I3, {"major": major, "minor": minor})]
    for ang in rng.uniform(0, 2 * np.pi, size=2) + [0.0, 2.0]:
        c = np.array([major * np.cos(ang), major * np.sin(ang), rng.uniform(-0.2, 0.3)])
        parts.append(Primitive("ellipsoid", c, _random_rotation(rng), {"radii": rng.uniform(0.2, 0.4, size=3)}))
    return parts


def _capsule_chain(rng):
    parts, joint = [], np.zeros(3)
    for _ in range(3):
        R = _random_rotation(rng)
        h, r = rng.uniform(0.3, 0.6), rng.uniform(0.12, 0.25)
        parts.append(Primitive("capsule", joint + R[:, 2] * h, R, {"half_height": h, "radius": r}))
        joint = joint + R[:, 2] * 2 * h
    return parts


def _box_stack(rng):
    parts = []
    for i in range(3):
        c = rng.uniform(-0.4, 0.4, size=3) + [0, 0, 0.35 * i]
        parts.append(Primitive("box", c, _random_rotation(rng), {"half": rng.uniform(0.15, 0.5, size=3)}))
    return parts


def _mug(rng):
    radius, half_h = rng.uniform(0.35, 0.6), rng.uniform(0.4, 0.7)
    major, minor = rng.uniform(0.2, 0.35), rng.uniform(0.05, 0.1)
    handle_rot = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # ring in the xz plane
    offset = rng.uniform(0.15, 0.35) * half_h  # off-centre handle: no 2-fold symmetry
    return [
        Primitive("cylinder", np.zeros(3), I3, {"radius": radius, "half_height": half_h}),
        Primitive("torus", np.array([radius + 0.5 * major, 0.0, offset]), handle_rot, {"major": major, "minor": minor}),
    ]


def _ellipsoid_cluster(rng):
    return [
        Primitive("ellipsoid", rng.uniform(-0.45, 0.45, size=3), _random_rotation(rng), {"radii": rng.uniform(0.15, 0.55, size=3)})
        for _ in range(4)
    ]


def _sphere(rng):
    return [Primitive("ellipsoid", np.zeros(3), I3, {"radii": np.full(3, 0.8)})]


def _cylinder(rng):
    return [Primitive("cylinder", np.zeros(3), I3, {"radius": 0.5, "half_height": rng.uniform(0.3, 0.8)})]


@dataclass(frozen=True)
class ShapeFamily:
    make: Callable[[np.random.Generator], list[Primitive]]
    symmetric: bool
    description: str


SHAPE_FAMILIES: dict[str, ShapeFamily] = {
    "blob": ShapeFamily(_blob, False, "smooth random blob (six Gaussian bumps on a sphere)"),
    "superellipsoid": ShapeFamily(_superellipsoid, False, "tapered superellipsoid with one bump"),
    "rounded-box": ShapeFamily(_rounded_box, False, "rounded box with two bumps"),
    "torus-knobs": ShapeFamily(_torus_knobs, False, "torus with two ellipsoidal knobs"),
    "capsule-chain": ShapeFamily(_capsule_chain, False, "three capsules joined at random angles"),
    "box-stack": ShapeFamily(_box_stack, False, "three boxes at random poses (CSG union)"),
    "mug": ShapeFamily(_mug, False, "cylinder with an off-centre torus handle"),
    "ellipsoid-cluster": ShapeFamily(_ellipsoid_cluster, False, "four random ellipsoids (CSG union)"),
    "sphere": ShapeFamily(_sphere, True, "sphere: every rotation is a symmetry"),
    "cylinder": ShapeFamily(_cylinder, True, "cylinder: symmetric about its axis"),
}


@functools.lru_cache(maxsize=64)
def procedural_shape(family: str, seed: int = 0) -> ProceduralShape:
    """The shape of ``family`` (see :data:`SHAPE_FAMILIES`) for ``seed``, normalised to the unit cube.

    >>> s = procedural_shape("mug", seed=1)
    >>> bool(s.contains(np.zeros((1, 3)))[0]), s.symmetric
    (True, False)

    Cached: the result is shared, so copy ``mesh`` before changing it.
    """
    if family not in SHAPE_FAMILIES:
        raise ValueError(f"unknown shape family {family!r}: choose from {', '.join(SHAPE_FAMILIES)}")
    fam = SHAPE_FAMILIES[family]
    parts = tuple(fam.make(np.random.default_rng([seed, list(SHAPE_FAMILIES).index(family)])))
    mesh = _union_mesh(parts)
    loc, scale = occnet_normalization(*mesh.bounds)
    mesh.apply_translation(-loc).apply_scale(1.0 / scale)
    return ProceduralShape(family, seed, parts, fam.symmetric, loc, scale, mesh)


def procedural_mesh(family: str, seed: int = 0):
    """Watertight ``trimesh.Trimesh`` of :func:`procedural_shape` in the unit-cube frame (a copy)."""
    return procedural_shape(family, seed).mesh.copy()


def procedural_points(family: str, seed: int = 0, n: int = 1024) -> np.ndarray:
    """``n`` points sampled uniformly on the shape's surface ``[n, 3]``.

    >>> procedural_points("blob", seed=3, n=100).shape
    (100, 3)
    """
    return procedural_shape(family, seed).surface(n, np.random.default_rng(seed))[0]
