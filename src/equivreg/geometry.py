"""Rotations, the paper's sampling protocol, angular errors and weighted Kabsch/Horn alignment.

Conventions used everywhere in equivreg:

* points are rows: a cloud is ``[N, 3]`` (or ``[B, N, 3]``), and rotating it by ``R`` gives ``P @ R.T``;
* ``R`` maps source to target: ``target ≈ source @ R.T + t``;
* quaternions are ``(w, x, y, z)`` with ``w >= 0``;
* angles are in degrees at the public boundary.

The conversions are the closed forms (quaternions from matrices by the best-conditioned of the four
Shepperd branches). Where gradients flow, the special-Procrustes solve is `roma
<https://naver.github.io/roma/>`_'s, whose backward pass is damped when singular values are close;
roma is imported only then: importing it imports ``torch._dynamo`` (about 2 s on these CPUs, more
than one registration takes).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from .errors import DegenerateInputError

__all__ = [
    "DegenerateInputError",
    "Alignment",
    "random_rotation",
    "uniform_rotation",
    "rotation_error_deg",
    "relative_angle_deg",
    "chordal_distance",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "matrix_to_axis_angle",
    "axis_angle_to_matrix",
    "kabsch",
    "cloud_singular_values",
    "check_cloud_rank",
]


class Alignment(NamedTuple):
    """Result of :func:`kabsch`: ``target ≈ source @ rotation.T + translation``."""

    rotation: torch.Tensor  # [..., 3, 3]
    translation: torch.Tensor  # [..., 3]
    singular_values: torch.Tensor  # [..., 3], descending, of the weighted cross-covariance


def _generator_device(generator: torch.Generator | None, device: torch.device | str | None) -> torch.device:
    if device is not None:
        return torch.device(device)
    return generator.device if generator is not None else torch.device("cpu")


def random_rotation(
    n: int,
    max_angle_deg: float,
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The paper's protocol: axis uniform on the sphere, angle uniform in ``[0, max_angle_deg]``.

    Returns ``[n, 3, 3]`` rotation matrices.

    >>> R = random_rotation(4, 30.0, generator=torch.Generator().manual_seed(0))
    >>> R.shape, bool((rotation_error_deg(R, torch.eye(3, dtype=R.dtype)) <= 30.0 + 1e-9).all())
    (torch.Size([4, 3, 3]), True)
    """
    if not 0.0 <= max_angle_deg <= 180.0:
        raise ValueError(f"max_angle_deg must lie in [0, 180], got {max_angle_deg}")
    dev = _generator_device(generator, device)
    axis = torch.randn(n, 3, generator=generator, dtype=dtype, device=dev)  # [n, 3]
    axis = axis / axis.norm(dim=-1, keepdim=True)
    angle = torch.rand(n, 1, generator=generator, dtype=dtype, device=dev) * math.radians(max_angle_deg)
    return axis_angle_to_matrix(axis * angle)


def uniform_rotation(
    n: int,
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Rotations drawn uniformly (Haar measure) on SO(3): ``[n, 3, 3]``.

    >>> R = uniform_rotation(2, generator=torch.Generator().manual_seed(0))
    >>> bool(torch.allclose(R @ R.transpose(-1, -2), torch.eye(3, dtype=R.dtype).expand(2, 3, 3)))
    True
    """
    dev = _generator_device(generator, device)
    q = torch.randn(n, 4, generator=generator, dtype=dtype, device=dev)  # normal in R^4 -> uniform on S^3
    return quaternion_to_matrix(q[:, [3, 0, 1, 2]])  # the draws read as (x, y, z, w): the rotations roma gave


def rotation_error_deg(R_est: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    """Isotropic rotation error ``angle(R_estᵀ R_gt)`` in degrees, ``[...]``.

    Computed as ``2·atan2(|v|, |w|)`` of the relative rotation's quaternion, which is accurate near
    both 0° and 180° (unlike ``acos((tr − 1)/2)``).

    >>> a = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 1e-7], dtype=torch.float64))
    >>> abs(float(rotation_error_deg(a, torch.eye(3, dtype=torch.float64))) / math.degrees(1e-7) - 1) < 1e-9
    True
    """
    q = matrix_to_quaternion(R_est.transpose(-1, -2) @ R_gt)  # [..., 4] wxyz, w >= 0
    return torch.rad2deg(2.0 * torch.atan2(q[..., 1:].norm(dim=-1), q[..., 0]))


def relative_angle_deg(R_est: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    """:func:`rotation_error_deg` in numpy, ``[...]``: ``atan2(‖M − Mᵀ‖/√2, tr M − 1)`` of ``M = R_estᵀ R_gt``
    (twice the sine and the cosine of the angle, each to rounding: accurate at every angle, 0° and 180°
    included). A handful of numpy calls where the torch version takes thirty small ones: verification
    threads meet the GIL at every call.

    >>> Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> bool(np.allclose(relative_angle_deg(np.stack([np.eye(3), Rz]), np.eye(3)), [0.0, 90.0]))
    True
    """
    M = np.swapaxes(np.asarray(R_est, dtype=np.float64), -1, -2) @ np.asarray(R_gt, dtype=np.float64)
    skew = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], axis=-1)
    return np.degrees(np.arctan2(np.linalg.norm(skew, axis=-1), np.trace(M, axis1=-2, axis2=-1) - 1.0))


def chordal_distance(R_est: torch.Tensor, R_gt: torch.Tensor, *, squared: bool = True) -> torch.Tensor:
    """Chordal distance ``‖R_gtᵀ R_est − I‖_F`` (squared by default: the paper's registration loss).

    Equals ``2√2·sin(θ/2)``, ``θ`` the rotation error.

    >>> R = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi], dtype=torch.float64))
    >>> abs(float(chordal_distance(R, torch.eye(3, dtype=torch.float64))) - 8.0) < 1e-12
    True
    """
    eye = torch.eye(3, dtype=R_est.dtype, device=R_est.device)
    d2 = ((R_gt.transpose(-1, -2) @ R_est - eye) ** 2).sum(dim=(-1, -2))
    return d2 if squared else d2.sqrt()


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``[..., 3, 3]`` to unit quaternions ``(w, x, y, z)`` with ``w >= 0``.

    Of Shepperd's four closed forms, the one dividing by the largest of ``4w², 4x², 4y², 4z²`` (stable
    at every angle, 180° included). Meant for rotations: other matrices give a unit quaternion, not
    the nearest rotation's (use :func:`kabsch` / special Procrustes for that).

    >>> q = matrix_to_quaternion(torch.diag(torch.tensor([1.0, -1.0, -1.0])))  # 180° about x
    >>> bool(torch.allclose(q, torch.tensor([0.0, 1.0, 0.0, 0.0])))
    True
    """
    m = R.reshape(-1, 3, 3)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m.reshape(-1, 9).unbind(-1)
    squares = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)  # 4w², 4x², 4y², 4z²
    a, b, c = m21 - m12, m02 - m20, m10 - m01  # 4wx, 4wy, 4wz
    d, e, f = m01 + m10, m02 + m20, m12 + m21  # 4xy, 4xz, 4yz
    rows = torch.stack([torch.stack(r, -1) for r in ((squares[:, 0], a, b, c), (a, squares[:, 1], d, e),
                                                     (b, d, squares[:, 2], f), (c, e, f, squares[:, 3]))], 1)  # [B, 4, 4]: row k = 4·q_k·q
    best = squares.argmax(dim=-1)
    q = rows[torch.arange(len(m), device=m.device), best]  # ∝ q, by a factor 4·q_best > 0
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[:, :1] < 0, -q, q).reshape(*R.shape[:-2], 4)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Quaternions ``(w, x, y, z)`` ``[..., 4]`` (normalised here) to rotation matrices."""
    w, x, y, z = (q / q.norm(dim=-1, keepdim=True)).unbind(-1)
    rows = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices to rotation vectors ``axis·angle`` (radians, angle in ``[0, π]``), ``[..., 3]``."""
    q = matrix_to_quaternion(R)
    n = q[..., 1:].norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(n, q[..., :1])
    # angle / sin(angle/2), -> 2 / w at 0; both branches finite (w = 0 at 180°), so gradients are too
    scale = torch.where(n > 1e-12, angle / n.clamp_min(1e-12), 2.0 / q[..., :1].clamp_min(1e-12))
    return q[..., 1:] * scale


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rotation vectors ``axis·angle`` (radians) ``[..., 3]`` to rotation matrices."""
    angle = rotvec.norm(dim=-1, keepdim=True)
    half = 0.5 * torch.sinc(angle / (2 * math.pi))  # sin(angle/2) / angle, smooth through 0
    return quaternion_to_matrix(torch.cat([torch.cos(angle / 2), rotvec * half], dim=-1))


def _special_procrustes(M: torch.Tensor, gradient_eps: float = 1e-5) -> torch.Tensor:
    """The rotation ``R`` maximising ``tr(Rᵀ M)`` for ``M`` ``[B, 3, 3]``: ``U diag(1, 1, det(U Vᵀ)) Vᵀ``.

    Under autograd, roma's solver (the same SVD forward, its backward damped by ``gradient_eps`` where
    singular values are close); otherwise the SVD here, without importing roma.
    """
    if torch.is_grad_enabled() and M.requires_grad:
        import roma  # noqa: PLC0415 (imports torch._dynamo: ~2 s, only where gradients are needed)

        return roma.special_procrustes(M, gradient_eps=gradient_eps, method="svd")
    U, _, Vh = torch.linalg.svd(M)
    flip = torch.linalg.det(U) * torch.linalg.det(Vh) < 0
    U = torch.cat([U[..., :2], torch.where(flip[:, None, None], -U[..., 2:], U[..., 2:])], dim=-1)
    return U @ Vh


def kabsch(
    source: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None = None,
    *,
    center: bool = True,
    precision: torch.dtype | None = torch.float64,
    gradient_eps: float = 1e-5,
) -> Alignment:
    """Weighted Kabsch/Horn: the rotation and translation minimising ``Σ w_i ‖R s_i + t − t_i‖²``.

    Args:
        source: ``[..., M, 3]`` rows (points, or Vector Neuron features ``Q``).
        target: ``[..., M, 3]`` rows matched to ``source`` row by row.
        weights: optional ``[..., M]`` non-negative weights.
        center: subtract the weighted centroids first (points); ``False`` for features, which are aligned
            about the origin (the translation is then zero).
        precision: dtype of the solve (float64 by default, also under float32 inputs); ``None`` keeps the input's.
        gradient_eps: damping of the backward pass where singular values (pairwise sums) vanish, so that
            gradients stay finite for ill-conditioned inputs.

    The determinant correction makes the result a proper rotation (never a reflection). The function is
    differentiable; use :func:`check_cloud_rank` or the returned singular values to detect rank < 2,
    where the rotation is not unique.

    >>> g = torch.Generator().manual_seed(0)
    >>> P = torch.randn(10, 3, generator=g, dtype=torch.float64)
    >>> R = uniform_rotation(1, generator=g)[0]
    >>> est = kabsch(P, P @ R.T + 1.0)
    >>> bool(rotation_error_deg(est.rotation, R) < 1e-9), bool(torch.allclose(est.translation, torch.ones(3, dtype=P.dtype)))
    (True, True)
    """
    if source.shape != target.shape or source.shape[-1] != 3 or source.dim() < 2:
        raise ValueError(f"kabsch expects matching [..., M, 3] inputs, got {tuple(source.shape)} and {tuple(target.shape)}")
    out_dtype = source.dtype
    if precision is not None:
        source, target = source.to(precision), target.to(precision)
    if weights is None:
        w = torch.full(source.shape[:-1], 1.0 / source.shape[-2], dtype=source.dtype, device=source.device)
    else:
        if weights.shape != source.shape[:-1]:
            raise ValueError(f"weights must be {tuple(source.shape[:-1])}, got {tuple(weights.shape)}")
        w = weights.to(source.dtype)
        w = w / w.sum(dim=-1, keepdim=True).clamp_min(torch.finfo(w.dtype).tiny)
    w = w.unsqueeze(-1)  # [..., M, 1]
    if center:
        mu_s = (w * source).sum(dim=-2)  # [..., 3]
        mu_t = (w * target).sum(dim=-2)
        source, target = source - mu_s.unsqueeze(-2), target - mu_t.unsqueeze(-2)
    cov = target.transpose(-1, -2) @ (w * source)  # [..., 3, 3] = Σ w t sᵀ, R = argmax tr(Rᵀ cov)
    batch = cov.shape[:-2]
    R = _special_procrustes(cov.reshape(-1, 3, 3), gradient_eps).reshape(*batch, 3, 3)
    with torch.no_grad():
        sv = torch.linalg.svdvals(cov)
    if center:
        t = mu_t - (R @ mu_s.unsqueeze(-1)).squeeze(-1)
    else:
        t = torch.zeros(*batch, 3, dtype=R.dtype, device=R.device)
    return Alignment(R.to(out_dtype), t.to(out_dtype), sv.to(out_dtype))


def cloud_singular_values(points: torch.Tensor) -> torch.Tensor:
    """Singular values ``[..., 3]`` (descending) of a centred cloud ``[..., N, 3]``, divided by ``√N``."""
    centred = points - points.mean(dim=-2, keepdim=True)
    return torch.linalg.svdvals(centred.to(torch.float64)) / math.sqrt(points.shape[-2])


#: A cloud whose RMS spread is within this many float64 rounding steps of its largest coordinate is
#: taken as coincident (1e4 ulps: far above the rounding of a centroid, far below any real extent).
COINCIDENT_ULPS = 1e4


def check_cloud_rank(points: torch.Tensor, *, rtol: float = 1e-6, name: str = "point cloud") -> None:
    """Raise :class:`DegenerateInputError` if a cloud ``[N, 3]`` is coincident or collinear (rank < 2).

    Collinear: the second singular value of the centred cloud is below ``rtol`` times the first.

    >>> check_cloud_rank(torch.tensor([[0.0, 0, 0], [1, 1, 1], [2, 2, 2]]))
    Traceback (most recent call last):
    ...
    equivreg.errors.DegenerateInputError: point cloud: all points are collinear (rank 1): the rotation about that line is undetermined
    """
    s = cloud_singular_values(points)
    # Coincident means: spread no larger than the rounding of the coordinates themselves. The cloud's own
    # extent is what matters, so georeferenced clouds (offsets of 1e6-1e7, spreads of metres) pass.
    magnitude = float(points.to(torch.float64).abs().max()) if points.numel() else 0.0
    if float(s[0]) <= max(COINCIDENT_ULPS * torch.finfo(torch.float64).eps * magnitude, 1e-300):
        raise DegenerateInputError(f"{name}: all points coincide: no orientation can be estimated")
    if float(s[1]) <= rtol * float(s[0]):
        raise DegenerateInputError(
            f"{name}: all points are collinear (rank 1): the rotation about that line is undetermined"
        )
