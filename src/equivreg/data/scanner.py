"""A virtual depth scanner: pinhole rays cast onto a triangle mesh with Open3D's ``RaycastingScene``.

Scans of one mesh from different viewpoints give partial, partially overlapping clouds in one world
frame, like real depth scans of an object (the self-occluded side is missing). Randomness (viewpoints,
depth noise) comes only from a passed ``np.random.Generator`` or integer seed.

The camera follows :mod:`equivreg.data.scans`: x right, y down, z forward; pixel ``(u, v)`` looks along
``((u - cx) / fx, (v - cy) / fy, 1)``, so :func:`~equivreg.data.scans.depth_to_points` of
:meth:`VirtualScanner.depth_image` (``depth_scale=1``, ``pose=camera_pose(...)``) gives the points of
:meth:`VirtualScanner.scan` back.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import InputError
from .scans import Intrinsics

__all__ = ["VirtualScanner", "look_at", "viewpoints", "view_pair"]

def _as_rng(rng: np.random.Generator | int | None, what: str) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise InputError(f"{what}: rng must be a np.random.Generator or an integer seed, got {type(rng).__name__}")


def _vec3(v: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise InputError(f"{name} must be a finite 3-vector, got {np.asarray(v).tolist()!r}")
    return a


def look_at(
    eye: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
    up: Sequence[float] | np.ndarray | None = None,
) -> np.ndarray:
    """``[4, 4]`` camera-to-world pose of a camera at ``eye`` looking at ``target`` (x right, y down, z forward).

    ``up`` is the world direction that appears upwards in the image (default +z, or +y when looking along z).

    >>> T = look_at([0.0, -3.0, 0.0])  # on the -y axis, looking at the origin, z up
    >>> bool(np.allclose(T[:3, :3], [[1, 0, 0], [0, 0, 1], [0, -1, 0]]))  # columns: right = +x, down = -z, forward = +y
    True
    """
    eye, target = _vec3(eye, "eye"), _vec3(target, "target")
    forward = target - eye
    dist = np.linalg.norm(forward)
    if dist < 1e-12:
        raise InputError(f"eye and target coincide at {eye.tolist()}")
    forward /= dist
    if up is None:
        up_vec = np.array([0.0, 0.0, 1.0])
        if np.linalg.norm(np.cross(forward, up_vec)) < 1e-6:
            up_vec = np.array([0.0, 1.0, 0.0])
    else:
        up_vec = _vec3(up, "up")
    right = np.cross(forward, up_vec)
    if np.linalg.norm(right) < 1e-9 * max(np.linalg.norm(up_vec), 1e-300):
        raise InputError(f"up {up_vec.tolist()} is parallel to the viewing direction (or zero)")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, forward, eye
    return T


def _unit_vectors(n: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    norms = np.linalg.norm(v, axis=1, keepdims=True)
    while (norms < 1e-12).any():  # measure-zero, but keep it exact
        bad = norms[:, 0] < 1e-12
        v[bad] = rng.normal(size=(int(bad.sum()), 3))
        norms = np.linalg.norm(v, axis=1, keepdims=True)
    return v / norms


def viewpoints(
    n: int,
    radius: float,
    rng: np.random.Generator | int,
    *,
    center: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """``n`` camera positions uniformly distributed on the sphere of ``radius`` about ``center``: ``[n, 3]``.

    >>> eyes = viewpoints(4, 3.0, np.random.default_rng(0))
    >>> eyes.shape, bool(np.allclose(np.linalg.norm(eyes, axis=1), 3.0))
    ((4, 3), True)
    """
    if int(n) != n or n < 0:
        raise InputError(f"viewpoints: n must be a non-negative integer, got {n}")
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"viewpoints: radius must be positive, got {radius}")
    rng = _as_rng(rng, "viewpoints")
    return _vec3(center, "center") + radius * _unit_vectors(int(n), rng)


def view_pair(
    radius: float,
    angle_deg: float,
    rng: np.random.Generator | int,
    *,
    center: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Two camera positions ``[2, 3]`` on the sphere of ``radius``, ``angle_deg`` apart as seen from ``center``.

    The first is uniform on the sphere, the second is it rotated by ``angle_deg`` about a uniformly random
    axis perpendicular to it: scans from the two give partial overlap that shrinks as the angle grows.

    >>> a, b = view_pair(2.0, 90.0, 0)
    >>> bool(np.isclose(np.degrees(np.arccos(a @ b / 4.0)), 90.0))
    True
    """
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"view_pair: radius must be positive, got {radius}")
    if not (np.isfinite(angle_deg) and 0.0 <= angle_deg <= 180.0):
        raise InputError(f"view_pair: angle_deg must lie in [0, 180], got {angle_deg}")
    rng = _as_rng(rng, "view_pair")
    a = _unit_vectors(1, rng)[0]
    p = _unit_vectors(1, rng)[0]
    p -= (p @ a) * a
    while np.linalg.norm(p) < 1e-6:
        p = _unit_vectors(1, rng)[0]
        p -= (p @ a) * a
    p /= np.linalg.norm(p)
    theta = np.radians(angle_deg)
    b = np.cos(theta) * a + np.sin(theta) * p
    return _vec3(center, "center") + radius * np.stack([a, b])


class VirtualScanner:
    """Depth scans of a triangle mesh by a ``width x height`` pinhole camera with horizontal ``fov_deg``.

    ``mesh`` is a ``trimesh.Trimesh`` (or anything with ``vertices [V, 3]`` and ``faces [F, 3]``). Pixels are
    square; the principal point is the image centre.

    >>> import trimesh
    >>> scanner = VirtualScanner(trimesh.creation.icosphere(subdivisions=3), width=32, height=24)
    >>> pts = scanner.scan([0.0, 0.0, 3.0])
    >>> bool(np.all(pts[:, 2] > 0)), bool(np.allclose(np.linalg.norm(pts, axis=1), 1.0, atol=0.01))
    (True, True)
    """

    def __init__(self, mesh: Any, *, width: int = 160, height: int = 120, fov_deg: float = 60.0) -> None:
        import open3d as o3d

        vertices = np.asarray(getattr(mesh, "vertices", None) if mesh is not None else None, dtype=np.float64)
        faces = np.asarray(getattr(mesh, "faces", None) if mesh is not None else None)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise InputError(f"VirtualScanner: the mesh needs vertices of shape [V, 3], got {list(vertices.shape)}")
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0 or not np.issubdtype(faces.dtype, np.integer):
            raise InputError(f"VirtualScanner: the mesh needs integer faces of shape [F, 3], got {list(faces.shape)}")
        if not np.isfinite(vertices).all():
            raise InputError("VirtualScanner: the mesh has non-finite vertices")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise InputError(f"VirtualScanner: face indices must lie in [0, {len(vertices) - 1}]")
        if int(width) != width or int(height) != height or width < 1 or height < 1:
            raise InputError(f"VirtualScanner: width and height must be positive integers, got {width}x{height}")
        if not (np.isfinite(fov_deg) and 0.0 < fov_deg < 180.0):
            raise InputError(f"VirtualScanner: fov_deg must lie in (0, 180), got {fov_deg}")
        self.width, self.height, self.fov_deg = int(width), int(height), float(fov_deg)
        f = float(0.5 * self.width / np.tan(0.5 * np.radians(self.fov_deg)))
        #: The camera's intrinsics (pixel centres at integer ``u, v``; the image spans ``[-0.5, width - 0.5]``).
        self.intrinsics = Intrinsics(f, f, 0.5 * (self.width - 1), 0.5 * (self.height - 1), self.width, self.height)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
        )
        v, u = np.mgrid[0 : self.height, 0 : self.width]  # row-major pixel grid
        dirs = np.stack([(u - self.intrinsics.cx) / f, (v - self.intrinsics.cy) / f, np.ones_like(u, float)], axis=-1)
        self._dirs_cam = dirs.reshape(-1, 3)  # [H*W, 3], z = 1

    def __repr__(self) -> str:
        return f"VirtualScanner({self.width}x{self.height}, fov {self.fov_deg:g} deg)"

    def camera_pose(
        self,
        eye: Sequence[float] | np.ndarray,
        target: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        up: Sequence[float] | np.ndarray | None = None,
    ) -> np.ndarray:
        """``[4, 4]`` camera-to-world pose of the view (see :func:`look_at`)."""
        return look_at(eye, target, up)

    def _cast(
        self, pose: np.ndarray, noise: float, rng: np.random.Generator | int | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Ray range along unit directions ``[H*W]`` (inf where the ray misses) and the unit world directions."""
        import open3d as o3d

        if not (np.isfinite(noise) and noise >= 0):
            raise InputError(f"scan: noise must be a non-negative standard deviation, got {noise}")
        dirs = self._dirs_cam @ pose[:3, :3].T  # [H*W, 3]
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        rays = np.concatenate([np.broadcast_to(pose[:3, 3], dirs.shape), dirs], axis=1).astype(np.float32)
        t = self._scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)  # [H*W]
        if noise > 0:
            if rng is None:
                raise InputError("scan: noise > 0 needs rng (a np.random.Generator or an integer seed)")
            t = t + noise * _as_rng(rng, "scan").normal(size=t.shape)
        return t, dirs

    def scan(
        self,
        eye: Sequence[float] | np.ndarray,
        target: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        up: Sequence[float] | np.ndarray | None = None,
        noise: float = 0.0,
        rng: np.random.Generator | int | None = None,
    ) -> np.ndarray:
        """World-frame hit points ``[M, 3]`` of the rays that hit the mesh (row-major pixel order).

        ``noise`` is the standard deviation of Gaussian noise added to each hit's range along its ray
        (mesh units); it needs ``rng``. ``M`` is 0 when the mesh is out of view.
        """
        pose = look_at(eye, target, up)
        t, dirs = self._cast(pose, noise, rng)
        hit = np.isfinite(t)
        return pose[:3, 3] + t[hit, None] * dirs[hit]

    def depth_image(
        self,
        eye: Sequence[float] | np.ndarray,
        target: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        up: Sequence[float] | np.ndarray | None = None,
        noise: float = 0.0,
        rng: np.random.Generator | int | None = None,
    ) -> np.ndarray:
        """``[height, width]`` z-depth (along the optical axis, mesh units) of the view; 0 where rays miss."""
        pose = look_at(eye, target, up)
        t, dirs = self._cast(pose, noise, rng)
        z = t * (dirs @ pose[:3, 2])
        z[~np.isfinite(z)] = 0.0
        return z.reshape(self.height, self.width)
