"""Exact occupancy labels for meshes, and watertight repair of meshes that are not closed.

Training needs ground-truth occupancy: is a query point inside the shape? For a watertight mesh
(closed, edge-manifold, consistently wound, positive volume, no self-intersections)
:func:`occupancy` is an exact inside test: Open3D's ray-parity test, with a majority vote over
several rays so that rays grazing an edge or a vertex do not flip a label. Real meshes (ModelNet
OFF files, artist-made OBJ furniture) are often not watertight: holes, open faces, loose parts,
overlapping parts, inconsistent normals. :func:`make_watertight` turns such a mesh into a
watertight one by voxel flood fill (see its docstring); :func:`label_occupancy` is the whole
pipeline (label exactly when watertight, repair first otherwise).

IoU, as used here: the volumetric IoU ``|A ∩ B| / |A ∪ B|`` of two solids, estimated by Monte
Carlo from labels of the same uniform queries in the padded bounding box of the shapes (the box
must hold both solids; then the estimate does not depend on its size, only its noise does).

Unusable meshes raise :class:`~equivreg.errors.InputError` with a one-line message that names the
mesh and the problem; the problem alone is in the exception's ``reason`` attribute, and
:func:`mesh_problem` returns it without raising.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = [
    "DEFAULT_RESOLUTION",
    "OccupancyAgreement",
    "mesh_problem",
    "validate_mesh",
    "is_watertight",
    "has_self_intersections",
    "occupancy",
    "make_watertight",
    "ensure_watertight",
    "label_occupancy",
    "box_queries",
    "occupancy_iou",
    "occupancy_agreement",
    "mesh_occupancy_agreement",
]

DEFAULT_RESOLUTION = 64
_CHUNK = 262_144  # query points per Open3D call: bounds memory at a few tens of MB
_JITTER = np.array([0.3183, 0.2718, 0.1414])  # grid offset in cells: keeps grid lines off axis-aligned faces
_VOTE_DIRECTIONS = 9  # rays per point for the parity vote on open meshes (odd)


# ---------------------------------------------------------------------------------------------
# Input checks
# ---------------------------------------------------------------------------------------------


def _error(name: str, reason: str) -> InputError:
    err = InputError(f"{name}: {reason}")
    err.reason = reason  # type: ignore[attr-defined]
    return err


def _name(mesh: Any, name: str | None) -> str:
    if name:
        return name
    meta = getattr(mesh, "metadata", None)
    if isinstance(meta, dict) and meta.get("file_name"):
        return str(meta["file_name"])
    return "mesh"


def _as_trimesh(mesh: Any, name: str):
    """A ``trimesh.Trimesh`` from a Trimesh, a Scene (parts concatenated) or ``(vertices, faces)``."""
    import trimesh

    if isinstance(mesh, trimesh.Trimesh):
        return mesh
    if isinstance(mesh, trimesh.Scene):
        if not any(isinstance(g, trimesh.Trimesh) for g in mesh.geometry.values()):
            raise _error(name, "the scene holds no triangle mesh")
        return mesh.to_mesh() if hasattr(mesh, "to_mesh") else mesh.dump(concatenate=True)
    if isinstance(mesh, tuple) and len(mesh) == 2:
        vertices = np.asarray(mesh[0], dtype=np.float64)
        faces = np.asarray(mesh[1])
        if vertices.ndim != 2 or vertices.shape[-1] != 3 or (faces.size and (faces.ndim != 2 or faces.shape[1] != 3)):
            shapes = f"{list(vertices.shape)} and {list(faces.shape)}"
            raise _error(name, f"expected vertices [V, 3] and faces [F, 3], got {shapes}")
        return trimesh.Trimesh(vertices, faces.reshape(-1, 3).astype(np.int64), process=False)
    raise _error(name, f"not a triangle mesh (got {type(mesh).__name__})")


def _problem(mesh) -> str | None:
    v = np.asarray(mesh.vertices, dtype=np.float64)  # [V, 3]
    f = np.asarray(mesh.faces)  # [F, 3]
    if len(v) == 0:
        return "the mesh has no vertices"
    if len(f) == 0:
        return "the mesh has no faces"
    if f.min() < 0 or f.max() >= len(v):
        return f"face indices out of range for {len(v)} vertices"
    bad = int((~np.isfinite(v)).any(axis=1).sum())
    if bad:
        return f"{bad} vertex(es) have NaN or infinite coordinates"
    if not float(mesh.area) > 0.0:
        return "zero surface area (every face is degenerate)"
    used = v[np.unique(f)]
    sv = np.linalg.svd(used - used.mean(axis=0), compute_uv=False)  # [3]
    if sv[-1] <= 1e-9 * sv[0]:
        return "all vertices lie in one plane: flat geometry encloses no volume"
    return None


def mesh_problem(mesh: Any) -> str | None:
    """Why ``mesh`` cannot be labelled or repaired (no faces, NaN vertices, zero area, flat), or None."""
    try:
        m = _as_trimesh(mesh, "mesh")
    except InputError as exc:
        return exc.reason  # type: ignore[attr-defined]
    return _problem(m)


def validate_mesh(mesh: Any, name: str | None = None):
    """The mesh as a ``trimesh.Trimesh``; raises :class:`InputError` naming it and the problem."""
    label = _name(mesh, name)
    m = _as_trimesh(mesh, label)
    reason = _problem(m)
    if reason is not None:
        raise _error(label, reason)
    return m


def _merged(mesh):
    """A copy with coincident vertices merged and faces with repeated indices dropped."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), process=False)
    m.merge_vertices()
    f = m.faces
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    if not keep.all():
        m.update_faces(keep)
        m.remove_unreferenced_vertices()
    return m


def _open_edges(mesh) -> np.ndarray:
    """Edges used by exactly one face: ``[B, 2]`` vertex indices (holes' rims, open sheets)."""
    import trimesh

    edges = mesh.edges_sorted  # [3F, 2]
    return edges[trimesh.grouping.group_rows(edges, require_count=1)]


# ---------------------------------------------------------------------------------------------
# Open3D scene
# ---------------------------------------------------------------------------------------------


class _Scene:
    """An Open3D raycasting scene of a mesh, in float32 coordinates relative to the bbox centre."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        self.o3d = o3d
        self.centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))  # [3] float64
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(vertices - self.centre, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
        )

    def local(self, points: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(points - self.centre, dtype=np.float32)

    def _t(self, arr: np.ndarray):
        return self.o3d.core.Tensor(np.ascontiguousarray(arr, dtype=np.float32))

    def occupancy(self, local: np.ndarray, nsamples: int) -> np.ndarray:
        out = np.empty(len(local), dtype=bool)
        for s in range(0, len(local), _CHUNK):
            occ = self.scene.compute_occupancy(self._t(local[s : s + _CHUNK]), nsamples=nsamples)
            out[s : s + _CHUNK] = occ.numpy() > 0.5
        return out

    def distance(self, local: np.ndarray) -> np.ndarray:
        out = np.empty(len(local), dtype=np.float64)
        for s in range(0, len(local), _CHUNK):
            out[s : s + _CHUNK] = self.scene.compute_distance(self._t(local[s : s + _CHUNK])).numpy()
        return out

    def first_hit(self, rays: np.ndarray) -> np.ndarray:
        out = np.empty(len(rays), dtype=np.float64)
        for s in range(0, len(rays), _CHUNK):
            out[s : s + _CHUNK] = self.scene.cast_rays(self._t(rays[s : s + _CHUNK]))["t_hit"].numpy()
        return out

    def parity_vote(self, local: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Majority over ``directions [K, 3]`` of odd crossing counts: a soft inside test for open meshes."""
        k = len(directions)
        out = np.empty(len(local), dtype=bool)
        step = max(1, _CHUNK // k)
        for s in range(0, len(local), step):
            p = local[s : s + step]  # [q, 3]
            rays = np.concatenate(
                [np.repeat(p, k, axis=0), np.tile(directions, (len(p), 1))], axis=1
            )  # [q K, 6]
            odd = (self.scene.count_intersections(self._t(rays)).numpy() % 2 == 1).reshape(len(p), k)
            out[s : s + step] = odd.sum(axis=1) * 2 > k
        return out


def _vote_directions(k: int) -> np.ndarray:
    """``k`` well-spread unit directions (a rotated Fibonacci sphere), none along a grid axis: ``[k, 3]``."""
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    phi = i * np.pi * (3.0 - np.sqrt(5.0)) + 0.377
    r = np.sqrt(1.0 - z * z)
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    c, s = np.cos(0.61), np.sin(0.61)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    rot = rx @ ry
    return d @ rot.T


# ---------------------------------------------------------------------------------------------
# Watertightness
# ---------------------------------------------------------------------------------------------


def has_self_intersections(mesh: Any) -> bool:
    """True if some edge pierces a face it is not incident to (transversal self-intersection).

    Catches overlapping loose parts (e.g. two boxes concatenated) and folded surfaces, for which
    ray parity is wrong. Coplanar overlaps are not detected.
    """
    m = _merged(validate_mesh(mesh))
    sc = _Scene(m.vertices, m.faces)
    v = sc.local(m.vertices).astype(np.float64)  # [V, 3]
    e = m.edges_unique  # [E, 2]
    faces = m.faces
    step = 65_536
    for s in range(0, len(e), step):
        ee = e[s : s + step]
        rays = np.concatenate([v[ee[:, 0]], v[ee[:, 1]] - v[ee[:, 0]]], axis=1)  # [e, 6]: t in [0, 1] spans the edge
        hits = sc.scene.list_intersections(sc._t(rays))
        t = hits["t_hit"].numpy()
        ray = hits["ray_ids"].numpy().astype(np.int64)
        tri = faces[hits["primitive_ids"].numpy().astype(np.int64)]  # [H, 3]
        inner = (t > 1e-4) & (t < 1.0 - 1e-4)
        incident = (tri == ee[ray, 0:1]).any(axis=1) | (tri == ee[ray, 1:2]).any(axis=1)
        cand = np.flatnonzero(inner & ~incident)
        if len(cand) and _segments_pierce(v[ee[ray[cand], 0]], v[ee[ray[cand], 1]], v[tri[cand]]).any():
            return True
    return False


def _segments_pierce(p0: np.ndarray, p1: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Float64 re-check of float32 hits: segment ``p0 → p1 [H, 3]`` crosses triangle ``tri [H, 3, 3]``
    strictly inside both (Möller–Trumbore); near-coplanar pairs count as not crossing."""
    d = p1 - p0
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pvec = np.cross(d, e2)
    det = (e1 * pvec).sum(axis=1)
    scale = np.linalg.norm(d, axis=1) * np.linalg.norm(np.cross(e1, e2), axis=1)
    ok = np.abs(det) > 1e-9 * np.maximum(scale, 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0 - tri[:, 0]
    u = (s * pvec).sum(axis=1) * inv
    qvec = np.cross(s, e1)
    w = (d * qvec).sum(axis=1) * inv
    t = (e2 * qvec).sum(axis=1) * inv
    eps = 1e-9
    return ok & (u > eps) & (w > eps) & (u + w < 1 - eps) & (t > eps) & (t < 1 - eps)


def _closed_report(m) -> str | None:
    """Why the merged mesh ``m`` is not closed (ray parity undefined), or None."""
    if m.is_watertight:
        return None
    n_open = len(_open_edges(m))
    if n_open:
        return f"not watertight: {n_open} open edge(s) (holes or open faces); repair it with make_watertight"
    return "not watertight: non-manifold edges shared by more than two faces; repair it with make_watertight"


def is_watertight(mesh: Any, *, check_self_intersections: bool = True) -> bool:
    """True if every edge joins exactly two faces, winding is consistent, volume is positive and
    (unless ``check_self_intersections=False``) no part pierces another. Never raises."""
    if mesh_problem(mesh) is not None:
        return False
    m = _merged(_as_trimesh(mesh, "mesh"))
    if not (m.is_watertight and m.is_winding_consistent and float(m.volume) > 0.0):
        return False
    return not (check_self_intersections and has_self_intersections(m))


# ---------------------------------------------------------------------------------------------
# Occupancy
# ---------------------------------------------------------------------------------------------


def _as_queries(points: Any, name: str) -> np.ndarray:
    q = np.asarray(points, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3:
        raise _error(name, f"query points must be [Q, 3], got {list(q.shape)}")
    if not np.isfinite(q).all():
        raise _error(name, "query points contain NaN or infinite coordinates")
    return q


def occupancy(
    mesh: Any, points: np.ndarray, *, nsamples: int = 5, check: bool = True, name: str | None = None
) -> np.ndarray:
    """Exact inside test of a closed mesh: ``points [Q, 3]`` float64 → ``bool [Q]``.

    Ray parity (Open3D ``RaycastingScene.compute_occupancy``), majority of ``nsamples`` rays (odd).
    Parity ignores face orientation, so inverted normals label correctly. ``check`` rejects meshes
    for which parity is undefined (open, non-manifold or self-intersecting): repair those first
    (:func:`label_occupancy` does). Queries go in chunks, so memory stays bounded.
    """
    label = _name(mesh, name)
    if nsamples < 1 or nsamples % 2 == 0:
        raise _error(label, f"nsamples must be a positive odd number, got {nsamples}")
    m = validate_mesh(mesh, label)
    q = _as_queries(points, label)  # [Q, 3]
    if check:
        merged = _merged(m)
        reason = _closed_report(merged)
        if reason is None and has_self_intersections(merged):
            reason = "self-intersecting (overlapping parts): ray parity is wrong there; repair it with make_watertight"
        if reason is not None:
            raise _error(label, reason)
    if len(q) == 0:
        return np.zeros(0, dtype=bool)
    sc = _Scene(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces))
    return sc.occupancy(sc.local(q), nsamples)


# ---------------------------------------------------------------------------------------------
# Repair
# ---------------------------------------------------------------------------------------------


def _rim_zone(m, local_vertices: np.ndarray, grid: np.ndarray, radius: float, step: float) -> np.ndarray:
    """Grid points within ``radius`` of an open edge (sampled every ``step``): ``bool [N]``."""
    from scipy.spatial import cKDTree

    rim = _open_edges(m)
    if len(rim) == 0 or radius <= 0:
        return np.zeros(len(grid), dtype=bool)
    a, b = local_vertices[rim[:, 0]], local_vertices[rim[:, 1]]  # [B, 3]
    n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(np.int64))  # [B]
    edge = np.repeat(np.arange(len(rim)), n + 1)
    t = np.concatenate([np.linspace(0.0, 1.0, k + 1) for k in n])
    samples = a[edge] + t[:, None] * (b - a)[edge]  # [S, 3]
    dist, _ = cKDTree(samples).query(grid, k=1, distance_upper_bound=radius)
    return np.isfinite(dist) & (dist < radius)


def _exterior(blocked: list[np.ndarray], free: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """Free grid points connected to the grid border through unblocked edges: ``bool [N]``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = int(np.prod(shape))
    idx = np.arange(n, dtype=np.int64).reshape(shape)
    free3 = free.reshape(shape)
    rows, cols = [], []
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis] = slice(0, -1)
        hi[axis] = slice(1, None)
        ok = free3[tuple(lo)] & free3[tuple(hi)] & ~blocked[axis].reshape(shape)[tuple(lo)]
        rows.append(idx[tuple(lo)][ok])
        cols.append(idx[tuple(hi)][ok])
    r = np.concatenate(rows).astype(np.int32)
    c = np.concatenate(cols).astype(np.int32)
    graph = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    border = np.zeros(shape, dtype=bool)
    border[[0, -1], :, :] = border[:, [0, -1], :] = border[:, :, [0, -1]] = True
    border = border.ravel() & free
    return free & np.isin(comp, np.unique(comp[border]))


def _label_boundary(inside3: np.ndarray) -> np.ndarray:
    """Grid points with a 6-neighbour of the other label: ``bool`` like ``inside3``."""
    b = np.zeros_like(inside3)
    for axis in range(3):
        diff = np.diff(inside3, axis=axis)
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis] = slice(0, -1)
        hi[axis] = slice(1, None)
        b[tuple(lo)] |= diff
        b[tuple(hi)] |= diff
    return b


def make_watertight(
    mesh: Any,
    resolution: int = DEFAULT_RESOLUTION,
    method: str = "voxel",
    *,
    close_holes: float = 1.5,
    vote_rays: int = _VOTE_DIRECTIONS,
    name: str | None = None,
):
    """A watertight ``trimesh.Trimesh`` enclosing the solid of ``mesh``, in the input's coordinates.

    ``method="voxel"``: a grid with ``resolution`` cells along the longest bounding-box side
    (pitch ``h``) is labelled inside/outside, then marching cubes extracts the surface.

    1. Flood fill of the outside from the grid border, where the step between two neighbouring
       grid points is blocked if the segment crosses the surface (Open3D ray cast) and points
       within ``close_holes · h`` of an open edge are walls (closes holes up to ~2·close_holes
       voxels wide). Whatever the fill does not reach is inside: exact for closed meshes,
       whatever their orientation, loose parts, overlaps or nested shells (cavities are filled).
    2. Only if the mesh has open edges: the points the fill reached inside the bounding box, and
       the walls near the rims, are labelled by a parity vote over ``vote_rays`` ray directions
       (a point inside a box with a missing face sees the surface in most directions).
    3. Marching cubes on ``±`` the exact distance to the input surface (sign from the labels),
       so the surface lies on the input surface to sub-voxel accuracy where it was closed.

    ``mesh.metadata`` of the result records the pitch, grid size, open edges and
    ``voxel_agreement``: the fraction of grid points where :func:`occupancy` of the result equals
    the voxel label. Raises :class:`InputError` for unusable input and when nothing is inside
    (flat or single-sided geometry such as a plane, or parts thinner than the pitch).
    """
    import trimesh
    from skimage.measure import marching_cubes

    label = _name(mesh, name)
    if method != "voxel":
        raise _error(label, f"unknown repair method {method!r}; available: 'voxel'")
    if not isinstance(resolution, (int, np.integer)) or not 8 <= int(resolution) <= 1024:
        raise _error(label, f"resolution must be an integer in [8, 1024], got {resolution!r}")
    if close_holes < 0:
        raise _error(label, f"close_holes must be >= 0 voxels, got {close_holes}")
    if vote_rays < 0 or (vote_rays and vote_rays % 2 == 0):
        raise _error(label, f"vote_rays must be 0 or a positive odd number, got {vote_rays}")
    m = _merged(validate_mesh(mesh, label))
    sc = _Scene(m.vertices, m.faces)
    v = sc.local(m.vertices).astype(np.float64)  # [V, 3]
    lo, hi = v.min(axis=0), v.max(axis=0)
    h = float((hi - lo).max()) / int(resolution)
    pad = 2 + int(np.ceil(close_holes))
    origin = lo - (pad + _JITTER) * h  # [3]
    shape = tuple(int(k) for k in np.ceil((hi - origin) / h).astype(np.int64) + pad + 1)
    axes = [origin[i] + h * np.arange(shape[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)  # [N, 3] local coordinates

    blocked = []
    for axis in range(3):
        step = np.zeros((len(grid), 3))
        step[:, axis] = h
        blocked.append(sc.first_hit(np.concatenate([grid, step], axis=1)) <= 1.0)  # [N]: crosses before the neighbour
    rim = _rim_zone(m, v, grid, close_holes * h, 0.5 * h)  # [N]
    exterior = _exterior(blocked, ~rim, shape)  # [N]
    inside = ~exterior & ~rim
    n_open = len(_open_edges(m))
    if n_open and vote_rays:
        in_box = ((grid >= lo) & (grid <= hi)).all(axis=1)
        cand = np.flatnonzero((exterior | rim) & in_box)
        inside[cand] = sc.parity_vote(grid[cand], _vote_directions(vote_rays))
    if not inside.any():
        raise _error(
            label,
            f"empty interior after voxel repair at resolution {resolution}: flat or single-sided geometry "
            f"(such as a plane), or parts thinner than the voxel pitch {h:.3g}",
        )

    inside3 = inside.reshape(shape)
    field = np.where(inside3, -2.0 * h, 2.0 * h)  # [nx, ny, nz]: signed distance where it matters
    near = _label_boundary(inside3)
    dist = np.maximum(sc.distance(grid[near.ravel()]), 1e-3 * h)
    field[near] = np.where(inside3[near], -dist, dist)
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(h, h, h), allow_degenerate=False)
    verts = verts.astype(np.float64) + origin + sc.centre
    out = trimesh.Trimesh(verts, faces, process=True)
    if float(out.volume) < 0:
        out.invert()
    if not (out.is_watertight and out.is_winding_consistent and float(out.volume) > 0):
        raise _error(label, f"voxel repair at resolution {resolution} did not give a closed surface")
    agree = occupancy(out, grid + sc.centre, nsamples=3, check=False) == inside
    out.metadata.update(
        {
            "repair": "voxel",
            "source": label,
            "resolution": int(resolution),
            "pitch": h,
            "grid_shape": shape,
            "open_edges": n_open,
            "inside_voxels": int(inside.sum()),
            "voxel_agreement": float(agree.mean()),
        }
    )
    return out


def ensure_watertight(mesh: Any, *, resolution: int = DEFAULT_RESOLUTION, name: str | None = None):
    """The mesh itself (vertices merged) if watertight, re-oriented if only its winding is off,
    else :func:`make_watertight`; ``metadata["repair"]`` says which ("none", "reoriented", "voxel")."""
    label = _name(mesh, name)
    m = _merged(validate_mesh(mesh, label))
    if m.is_watertight and not has_self_intersections(m):
        if not (m.is_winding_consistent and float(m.volume) > 0):
            m.fix_normals()
            if float(m.volume) < 0:
                m.invert()
            m.metadata["repair"] = "reoriented"
        else:
            m.metadata["repair"] = "none"
        if m.is_winding_consistent and float(m.volume) > 0:
            return m
    return make_watertight(m, resolution, name=label)


def label_occupancy(
    mesh: Any, points: np.ndarray, *, resolution: int = DEFAULT_RESOLUTION, nsamples: int = 5, name: str | None = None
) -> np.ndarray:
    """The pipeline: occupancy ``bool [Q]`` of ``points [Q, 3]``, exact if the mesh is watertight,
    else of its voxel repair at ``resolution``."""
    label = _name(mesh, name)
    q = _as_queries(points, label)
    return occupancy(ensure_watertight(mesh, resolution=resolution, name=label), q, nsamples=nsamples, check=False)


# ---------------------------------------------------------------------------------------------
# Agreement
# ---------------------------------------------------------------------------------------------


def box_queries(bounds: np.ndarray, n: int, *, padding: float = 0.1, seed: int = 0) -> np.ndarray:
    """``n`` uniform points ``[n, 3]`` in ``bounds [2, 3]`` grown by ``padding`` × its longest side."""
    b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    grow = padding * float((b[1] - b[0]).max())
    rng = np.random.default_rng(seed)
    return rng.uniform(b[0] - grow, b[1] + grow, size=(int(n), 3))


def occupancy_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Volumetric IoU ``|A ∩ B| / |A ∪ B|`` from labels ``a, b bool [Q]`` of the same queries.

    With uniform queries in a (padded) box holding both solids this is a Monte Carlo estimate of
    ``vol(A ∩ B) / vol(A ∪ B)``. Two empty sets agree perfectly: 1.0.
    """
    a = np.asarray(a, dtype=bool).ravel()
    b = np.asarray(b, dtype=bool).ravel()
    if a.shape != b.shape:
        raise InputError(f"occupancy labels differ in length: {a.size} and {b.size}")
    union = int((a | b).sum())
    return 1.0 if union == 0 else float((a & b).sum()) / union


@dataclass(frozen=True)
class OccupancyAgreement:
    """How labels compare with a reference on the same queries."""

    iou: float  # volumetric IoU, see occupancy_iou
    accuracy: float  # fraction of queries with the same label
    inside_fraction: float  # of the labels
    reference_inside_fraction: float
    n_queries: int


def occupancy_agreement(labels: np.ndarray, reference: np.ndarray) -> OccupancyAgreement:
    """Agreement of ``labels bool [Q]`` with exact ``reference bool [Q]`` on the same queries."""
    a = np.asarray(labels, dtype=bool).ravel()
    b = np.asarray(reference, dtype=bool).ravel()
    iou = occupancy_iou(a, b)
    return OccupancyAgreement(
        iou=iou,
        accuracy=float((a == b).mean()) if a.size else 1.0,
        inside_fraction=float(a.mean()) if a.size else 0.0,
        reference_inside_fraction=float(b.mean()) if b.size else 0.0,
        n_queries=int(a.size),
    )


def mesh_occupancy_agreement(
    mesh: Any,
    reference: Callable[[np.ndarray], np.ndarray] | Any,
    *,
    n_queries: int = 100_000,
    padding: float = 0.1,
    seed: int = 0,
    name: str | None = None,
) -> OccupancyAgreement:
    """Agreement of a watertight ``mesh``'s :func:`occupancy` with an exact ``reference``: an inside
    test ``points [Q, 3] → bool [Q]`` or a watertight mesh, on uniform queries in the padded
    bounding box of the mesh (and of the reference mesh)."""
    label = _name(mesh, name)
    m = validate_mesh(mesh, label)
    bounds = np.asarray(m.bounds, dtype=np.float64)  # [2, 3]
    if not callable(reference):
        ref = validate_mesh(reference, "reference")
        rb = np.asarray(ref.bounds, dtype=np.float64)
        bounds = np.stack([np.minimum(bounds[0], rb[0]), np.maximum(bounds[1], rb[1])])
    q = box_queries(bounds, n_queries, padding=padding, seed=seed)  # [Q, 3]
    labels = occupancy(m, q, check=False)
    exact = np.asarray(reference(q) if callable(reference) else occupancy(ref, q), dtype=bool)
    return occupancy_agreement(labels, exact)
