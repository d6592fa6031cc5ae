"""Real RGB-D scans: Microsoft 7-Scenes depth frames and 3DMatch test fragments.

* 7-Scenes: ``frame-NNNNNN.depth.png`` (uint16 millimetres; 0 and 65535 are invalid),
  ``frame-NNNNNN.pose.txt`` (4x4 camera-to-world), ``camera-intrinsics.txt`` (3x3 K).
  Camera frame: x right, y down, z forward (metres).
* 3DMatch: ``cloud_bin_N.ply`` (xyz, metres, in the fragment's own frame), ``cloud_bin_N.info.txt``
  (a header line ``scene seq start end`` then the 4x4 fragment-to-world pose), ``gt.log`` (Redwood log:
  a line ``i j n`` then a 4x4 transform) and ``gt.info`` (a line ``i j n`` then a 6x6 information matrix).

Ground-truth convention (checked against the ``.info.txt`` poses in ``tests/data/test_scans.py``):
the transform of the pair ``(i, j)`` in ``gt.log`` is ``inv(pose_i) @ pose_j``; it maps fragment ``j``
(source) into the frame of fragment ``i`` (target): ``target ≈ source @ T[:3, :3].T + T[:3, 3]``.
The :class:`FramePair` of two 7-Scenes frames follows the same convention.

Transforms apply to row points as ``P @ T[:3, :3].T + T[:3, 3]``. Open3D (for PNG) and trimesh (for PLY,
through :func:`equivreg.io.read_points`) are imported lazily.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ..errors import InputError
from ..io import check_readable

__all__ = [
    "SEVEN_SCENES_TEST_FROM",
    "Intrinsics",
    "SEVEN_SCENES_INTRINSICS",
    "read_intrinsics",
    "read_pose",
    "read_depth_image",
    "depth_to_points",
    "read_depth_frame",
    "read_log",
    "read_info",
    "FramePair",
    "FragmentPair",
    "SevenScenesSequence",
    "ThreeDMatchScene",
]

#: Depth values that mark invalid pixels in 7-Scenes/Kinect PNGs (besides those over ``max_depth``).
INVALID_DEPTHS = (0, 65535)
#: Frames of a 7-Scenes sequence from this id on are the test frames: the 7-Scenes benchmarks use
#: only them, and stage-3 fine-tuning never sees them (for the shared redkitchen seq-01: frames
#: 8..37 train, 38..57 test).
SEVEN_SCENES_TEST_FROM = 38

_FRAME_RE = re.compile(r"^frame-(\d+)\.depth\.png$")
_FRAGMENT_RE = re.compile(r"^cloud_bin_(\d+)\.ply$")


# ----------------------------------------------------------------------------------------------- helpers


def _check_dir(path: Path) -> None:
    if not path.exists():
        raise InputError(f"{path}: no such folder")
    if not path.is_dir():
        raise InputError(f"{path}: not a folder")


def _read_lines(path: Path) -> list[str]:
    """Non-empty lines of a text file (stripped); a missing or binary file raises :class:`InputError`."""
    check_readable(path)
    try:
        with open(path, encoding="utf-8", errors="strict") as f:
            return [ln.strip() for ln in f if ln.strip()]
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or type(exc).__name__})") from None


def _parse_floats(line: str, n: int, path: Path, lineno: int) -> list[float]:
    parts = line.split()
    if len(parts) != n:
        raise InputError(f"{path}: line {lineno} has {len(parts)} value(s); expected {n}")
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        raise InputError(f"{path}: line {lineno} is not numeric: {line[:60]!r}") from None
    if not all(np.isfinite(vals)):
        raise InputError(f"{path}: line {lineno} holds a non-finite value")
    return vals


def _parse_matrix(lines: list[str], start: int, n: int, path: Path) -> np.ndarray:
    """The ``n x n`` matrix on ``lines[start:start+n]`` (``start`` is 0-based; messages count from 1)."""
    if start + n > len(lines):
        raise InputError(f"{path}: truncated: expected {n} matrix rows after line {start}, found {len(lines) - start}")
    return np.array([_parse_floats(lines[start + r], n, path, start + r + 1) for r in range(n)], dtype=np.float64)


def _check_rigid(T: np.ndarray, path: Path, tol: float = 1e-2) -> np.ndarray:
    """``T`` if it is a 4x4 rigid transform within ``tol`` (the data's poses are orthonormal to ~6e-4)."""
    R = T[:3, :3]
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise InputError(f"{path}: the last row of the 4x4 transform is {T[3].tolist()}, expected [0, 0, 0, 1]")
    if np.abs(R.T @ R - np.eye(3)).max() > tol or np.linalg.det(R) <= 0:
        raise InputError(f"{path}: the 3x3 block of the 4x4 transform is not a rotation")
    return T


def _apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


# ----------------------------------------------------------------------------------------- intrinsics


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; pixel ``(u, v)`` (column, row; integer indices) looks along
    ``((u - cx) / fx, (v - cy) / fy, 1)`` in the camera frame (x right, y down, z forward).

    >>> bool(np.allclose(Intrinsics(585.0, 585.0, 320.0, 240.0, 640, 480).matrix[0], [585.0, 0.0, 320.0]))
    True
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0 and np.isfinite([self.fx, self.fy, self.cx, self.cy]).all()):
            raise InputError(f"intrinsics: focal lengths must be positive and finite, got fx={self.fx}, fy={self.fy}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise InputError(f"intrinsics: image size must be positive, got {self.width}x{self.height}")

    @property
    def matrix(self) -> np.ndarray:
        """``[3, 3]`` camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


#: The 7-Scenes Kinect depth camera (as in the 3DMatch toolbox's ``camera-intrinsics.txt``).
SEVEN_SCENES_INTRINSICS = Intrinsics(585.0, 585.0, 320.0, 240.0, 640, 480)


def read_intrinsics(path: str | os.PathLike[str], *, width: int = 640, height: int = 480) -> Intrinsics:
    """Read a 3x3 camera matrix K (whitespace-separated text, e.g. ``camera-intrinsics.txt``).

    The file holds no image size: ``width`` and ``height`` (default 640x480, 7-Scenes) are given.
    """
    path = Path(path)
    lines = _read_lines(path)
    if len(lines) != 3:
        raise InputError(f"{path}: expected a 3x3 camera matrix (3 lines), found {len(lines)} line(s)")
    K = _parse_matrix(lines, 0, 3, path)
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
        raise InputError(f"{path}: not a camera matrix (expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])")
    if K[0, 1] != 0.0:
        raise InputError(f"{path}: skewed camera matrices (K[0, 1] = {K[0, 1]}) are not supported")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{path}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    return Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))


def read_pose(path: str | os.PathLike[str], *, skip_lines: int = 0) -> np.ndarray:
    """Read a 4x4 rigid transform from text (``skip_lines`` header lines first): ``[4, 4]`` float64."""
    path = Path(path)
    lines = _read_lines(path)[skip_lines:]
    if len(lines) != 4:
        raise InputError(f"{path}: expected a 4x4 pose (4 lines), found {len(lines)} line(s)")
    T = np.array([_parse_floats(ln, 4, path, skip_lines + r + 1) for r, ln in enumerate(lines)])
    return _check_rigid(T, path)


# ----------------------------------------------------------------------------------------------- depth


def read_depth_image(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a single-channel 16-bit depth PNG (via Open3D): ``[H, W]`` uint16, raw units."""
    import open3d as o3d

    path = Path(path)
    check_readable(path)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    image = o3d.io.read_image(str(path))
    if image.is_empty():
        raise InputError(f"{path}: cannot read the image (not a PNG/JPEG file, or corrupt)")
    depth = np.asarray(image)
    if depth.ndim != 2 or depth.dtype != np.uint16:
        kind = f"{depth.shape[2]}-channel" if depth.ndim == 3 else "single-channel"
        raise InputError(f"{path}: expected a single-channel 16-bit depth image, got a {kind} {depth.dtype} image")
    return np.array(depth)  # a copy that owns its memory


def depth_to_points(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    *,
    pose: np.ndarray | None = None,
    depth_scale: float = 1000.0,
    max_depth: float | None = None,
    stride: int = 1,
) -> np.ndarray:
    """Back-project the valid pixels of a raw depth image ``[H, W]`` to points ``[M, 3]`` (row-major order).

    Depth ``z = depth / depth_scale`` (metres for millimetre PNGs); pixels equal to 0 or 65535, not finite,
    or deeper than ``max_depth`` (metres) are skipped; ``stride`` keeps every ``stride``-th row and column.
    Points are in the camera frame (x right, y down, z forward), or the world frame with a camera-to-world
    ``pose [4, 4]``.

    >>> K = Intrinsics(2.0, 2.0, 1.0, 0.0, 2, 1)
    >>> bool(np.allclose(depth_to_points(np.array([[0, 3000]], dtype=np.uint16), K), [[0.0, 0.0, 3.0]]))  # (u=1, v=0) at 3 m
    True
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"depth image: expected shape [H, W], got {list(depth.shape)}")
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise InputError(
            f"depth image: size {depth.shape[1]}x{depth.shape[0]} does not match the intrinsics' "
            f"{intrinsics.width}x{intrinsics.height}"
        )
    if int(stride) != stride or stride < 1:
        raise InputError(f"stride must be a positive integer, got {stride}")
    if not depth_scale > 0:
        raise InputError(f"depth_scale must be positive, got {depth_scale}")
    stride = int(stride)
    sub = depth[::stride, ::stride]
    valid = np.isfinite(sub) & (sub > 0)
    if np.issubdtype(sub.dtype, np.integer):
        valid &= ~np.isin(sub, INVALID_DEPTHS)
    v, u = np.nonzero(valid)  # row-major
    z = sub[v, u].astype(np.float64) / depth_scale  # [M]
    if max_depth is not None:
        keep = z <= max_depth
        u, v, z = u[keep], v[keep], z[keep]
    u = u.astype(np.float64) * stride
    v = v.astype(np.float64) * stride
    pts = np.stack([(u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, z], axis=1)
    if pose is not None:
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4):
            raise InputError(f"pose: expected a 4x4 transform, got shape {list(pose.shape)}")
        pts = _apply(pose, pts)
    return pts


def read_depth_frame(
    depth_png: str | os.PathLike[str],
    intrinsics: Intrinsics,
    *,
    pose: np.ndarray | None = None,
    depth_scale: float = 1000.0,
    max_depth: float | None = None,
    stride: int = 1,
) -> np.ndarray:
    """Read a 16-bit depth PNG and back-project it (see :func:`depth_to_points`): ``[M, 3]`` float64."""
    depth = read_depth_image(depth_png)
    try:
        return depth_to_points(
            depth, intrinsics, pose=pose, depth_scale=depth_scale, max_depth=max_depth, stride=stride
        )
    except InputError as exc:
        raise InputError(f"{depth_png}: {exc}") from None


# ------------------------------------------------------------------------------------------ log files


def _read_blocks(path: str | os.PathLike[str], size: int) -> list[tuple[int, int, int, np.ndarray]]:
    path = Path(path)
    lines = _read_lines(path)
    if not lines:
        raise InputError(f"{path}: the file is empty")
    block = 1 + size
    out = []
    for start in range(0, len(lines), block):
        header = lines[start].split()
        if len(header) != 3:
            raise InputError(f"{path}: line {start + 1} should be a header 'i j n', got {lines[start][:60]!r}")
        try:
            i, j, n = (int(h) for h in header)
        except ValueError:
            raise InputError(f"{path}: line {start + 1} should be a header of 3 integers, got {lines[start][:60]!r}") from None
        out.append((i, j, n, _parse_matrix(lines, start + 1, size, path)))
    return out


def read_log(path: str | os.PathLike[str]) -> list[tuple[int, int, int, np.ndarray]]:
    """Parse a Redwood/3DMatch ``.log`` file: ``[(i, j, n, T [4, 4]), ...]`` in file order.

    In 3DMatch's ``gt.log``, ``T = inv(pose_i) @ pose_j`` maps fragment ``j`` into fragment ``i``'s frame;
    ``n`` is the number of fragments of the scene.
    """
    entries = _read_blocks(path, 4)
    for k, (_, _, _, T) in enumerate(entries):
        try:
            _check_rigid(T, Path(path))
        except InputError as exc:
            raise InputError(f"{exc} (entry {k + 1})") from None
    return entries


def read_info(path: str | os.PathLike[str]) -> list[tuple[int, int, int, np.ndarray]]:
    """Parse a Redwood/3DMatch ``.info`` file: ``[(i, j, n, information [6, 6]), ...]`` in file order."""
    return _read_blocks(path, 6)


# ---------------------------------------------------------------------------------------------- pairs


@dataclass(frozen=True, eq=False)
class _Pair:
    i: int
    j: int
    transform: np.ndarray  # [4, 4]

    @property
    def rotation(self) -> np.ndarray:
        """``[3, 3]`` rotation of :attr:`transform`."""
        return self.transform[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        """``[3]`` translation of :attr:`transform`."""
        return self.transform[:3, 3]

    def apply(self, points_j: np.ndarray) -> np.ndarray:
        """Map points ``[N, 3]`` of ``j`` (source) into the frame of ``i`` (target)."""
        return _apply(self.transform, points_j)


@dataclass(frozen=True, eq=False)
class FramePair(_Pair):
    """Two 7-Scenes frames ``i`` (target) and ``j`` (source) with the ground-truth relative pose.

    ``transform = inv(pose_i) @ pose_j`` maps camera-frame points of frame ``j`` into the camera frame of
    frame ``i``: ``points_i ≈ points_j @ rotation.T + translation``.
    """


@dataclass(frozen=True, eq=False)
class FragmentPair(_Pair):
    """A ground-truth pair of 3DMatch fragments from ``gt.log``: ``i`` is the target, ``j`` the source.

    ``transform [4, 4]`` maps fragment ``j`` into fragment ``i``'s frame,
    ``fragment_i ≈ fragment_j @ rotation.T + translation`` on their overlap; it equals
    ``inv(pose_i) @ pose_j`` of the ``.info.txt`` poses. ``n`` is the scene's fragment count (log header) and
    ``information [6, 6]`` the pair's matrix from ``gt.info`` (``None`` without that file).
    """

    n: int = 0
    information: np.ndarray | None = None


# --------------------------------------------------------------------------------------------- 7-Scenes


class SevenScenesSequence:
    """A 7-Scenes sequence folder: depth frames, camera-to-world poses and the depth camera's intrinsics.

    ``intrinsics`` defaults to the folder's ``camera-intrinsics.txt`` (the original 7-Scenes release has none:
    pass :data:`SEVEN_SCENES_INTRINSICS`). Frame ids are the numbers of the ``frame-NNNNNN.depth.png`` files.
    """

    def __init__(self, folder: str | os.PathLike[str], *, intrinsics: Intrinsics | None = None) -> None:
        self.folder = Path(folder)
        _check_dir(self.folder)
        matches = [m for p in self.folder.iterdir() if (m := _FRAME_RE.match(p.name))]
        if not matches:
            raise InputError(f"{self.folder}: no frame-NNNNNN.depth.png files in the folder")
        self.frames: list[int] = sorted(int(m.group(1)) for m in matches)
        self._digits = len(matches[0].group(1))
        if intrinsics is None:
            intrinsics = read_intrinsics(self.folder / "camera-intrinsics.txt")
        self.intrinsics = intrinsics

    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:
        return f"SevenScenesSequence({str(self.folder)!r}, {len(self)} frames)"

    def _path(self, frame: int, suffix: str) -> Path:
        if frame not in self.frames:
            raise InputError(f"{self.folder}: no frame {frame} (frames {self.frames[0]}..{self.frames[-1]})")
        return self.folder / f"frame-{frame:0{self._digits}d}.{suffix}"

    def depth_path(self, frame: int) -> Path:
        """Path of the frame's depth PNG."""
        return self._path(frame, "depth.png")

    def pose(self, frame: int) -> np.ndarray:
        """``[4, 4]`` camera-to-world pose of ``frame``."""
        return read_pose(self._path(frame, "pose.txt"))

    def points(
        self,
        frame: int,
        *,
        coords: Literal["camera", "world"] = "camera",
        stride: int = 1,
        max_depth: float | None = None,
    ) -> np.ndarray:
        """Back-projected depth of ``frame``, ``[M, 3]`` metres, in the camera or world frame."""
        if coords not in ("camera", "world"):
            raise InputError(f"coords must be 'camera' or 'world', got {coords!r}")
        pose = self.pose(frame) if coords == "world" else None
        return read_depth_frame(self.depth_path(frame), self.intrinsics, pose=pose, max_depth=max_depth, stride=stride)

    def pairs(self, step: int = 1) -> list[FramePair]:
        """Frames ``(f, f + step)`` both on disk, as :class:`FramePair` (``i = f`` target, ``j = f + step`` source)."""
        if int(step) != step or step < 1:
            raise InputError(f"step must be a positive integer, got {step}")
        have = set(self.frames)
        out = []
        for f in self.frames:
            if f + step in have:
                Ti, Tj = self.pose(f), self.pose(f + step)
                out.append(FramePair(f, f + step, np.linalg.inv(Ti) @ Tj))
        return out


# --------------------------------------------------------------------------------------------- 3DMatch


class ThreeDMatchScene:
    """A 3DMatch test scene folder: ``cloud_bin_N.ply`` fragments, their poses and the ground-truth pairs."""

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.folder = Path(folder)
        _check_dir(self.folder)
        self.fragments: list[int] = sorted(
            int(m.group(1)) for p in self.folder.iterdir() if (m := _FRAGMENT_RE.match(p.name))
        )
        if not self.fragments:
            raise InputError(f"{self.folder}: no cloud_bin_N.ply fragments in the folder")

    @property
    def name(self) -> str:
        """The scene's name (its folder's)."""
        return self.folder.name

    def __len__(self) -> int:
        return len(self.fragments)

    def __repr__(self) -> str:
        return f"ThreeDMatchScene({str(self.folder)!r}, {len(self)} fragments)"

    def _path(self, i: int, suffix: str) -> Path:
        if i not in self.fragments:
            raise InputError(f"{self.folder}: no fragment {i} (have {len(self.fragments)}: cloud_bin_N.ply)")
        return self.folder / f"cloud_bin_{i}.{suffix}"

    def fragment(self, i: int) -> np.ndarray:
        """Points of fragment ``i``, ``[N, 3]`` metres, in the fragment's own frame."""
        from ..io import read_points

        return read_points(self._path(i, "ply"))

    def pose(self, i: int) -> np.ndarray:
        """``[4, 4]`` fragment-to-world pose of fragment ``i`` (from ``cloud_bin_i.info.txt``)."""
        return read_pose(self._path(i, "info.txt"), skip_lines=1)

    def gt_pairs(self) -> list[FragmentPair]:
        """The pairs of ``gt.log`` in file order, with ``gt.info``'s information matrices when that file exists.

        Each :class:`FragmentPair` maps fragment ``j`` (source) into fragment ``i`` (target).
        """
        log_path = self.folder / "gt.log"
        entries = read_log(log_path)
        info_path = self.folder / "gt.info"
        infos: dict[tuple[int, int], np.ndarray] = {}
        if info_path.exists():
            infos = {(i, j): m for i, j, _, m in read_info(info_path)}
            missing = [(i, j) for i, j, _, _ in entries if (i, j) not in infos]
            if missing:
                raise InputError(f"{info_path}: no information matrix for {len(missing)} pair(s) of gt.log, e.g. {missing[0]}")
        return [FragmentPair(i, j, T, n=n, information=infos.get((i, j))) for i, j, n, T in entries]
