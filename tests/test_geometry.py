import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from equivreg.errors import DegenerateInputError
from equivreg.geometry import (
    axis_angle_to_matrix,
    check_cloud_rank,
    chordal_distance,
    kabsch,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    quaternion_to_matrix,
    random_rotation,
    rotation_error_deg,
    uniform_rotation,
)

F64 = torch.float64


def _is_rotation(R: torch.Tensor) -> bool:
    eye = torch.eye(3, dtype=R.dtype).expand_as(R)
    return bool(torch.allclose(R @ R.transpose(-1, -2), eye, atol=1e-12)) and bool(torch.allclose(torch.det(R), torch.ones(R.shape[:-2], dtype=R.dtype)))


@pytest.mark.parametrize("max_angle", [0.0, 30.0, 90.0, 180.0])
def test_random_rotation_follows_protocol(max_angle):
    R = random_rotation(4000, max_angle, generator=torch.Generator().manual_seed(1))
    assert _is_rotation(R)
    angle = rotation_error_deg(R, torch.eye(3, dtype=F64))
    assert float(angle.max()) <= max_angle + 1e-9
    # angle uniform on [0, max]: mean max/2, std max/sqrt(12)
    assert abs(float(angle.mean()) - max_angle / 2) <= 0.02 * max_angle + 1e-9
    if max_angle > 0:
        axis = matrix_to_axis_angle(R)
        axis = axis / axis.norm(dim=-1, keepdim=True)
        assert float(axis.mean(dim=0).norm()) < 0.06  # isotropic axes


def test_random_rotation_rejects_bad_angle():
    with pytest.raises(ValueError, match="max_angle_deg"):
        random_rotation(1, 181.0)


def test_uniform_rotation_is_haar():
    R = uniform_rotation(20000, generator=torch.Generator().manual_seed(2))
    assert _is_rotation(R)
    assert float(R.mean(dim=0).abs().max()) < 0.02  # E[R] = 0 under the Haar measure
    # angle density of Haar: (1 - cos θ)/π, mean angle = π/2 + 2/π
    mean_angle = float(torch.deg2rad(rotation_error_deg(R, torch.eye(3, dtype=F64))).mean())
    assert abs(mean_angle - (math.pi / 2 + 2 / math.pi)) < 0.02


@pytest.mark.parametrize("theta", [0.0, 1e-9, 1e-6, 0.3, 2.0, math.pi - 1e-6, math.pi - 1e-9, math.pi])
def test_rotation_error_is_accurate_near_0_and_pi(theta):
    axis = torch.tensor([0.3, -0.5, 0.8], dtype=F64)
    R = axis_angle_to_matrix(axis / axis.norm() * theta)
    R0 = uniform_rotation(1, generator=torch.Generator().manual_seed(3))[0]
    err = float(rotation_error_deg(R0 @ R, R0))
    assert err == pytest.approx(math.degrees(theta), rel=1e-6, abs=1e-9)


def test_chordal_distance_matches_angle():
    R = random_rotation(50, 180.0, generator=torch.Generator().manual_seed(4))
    theta = torch.deg2rad(rotation_error_deg(R, torch.eye(3, dtype=F64)))
    expected = 8 * torch.sin(theta / 2) ** 2
    assert torch.allclose(chordal_distance(R, torch.eye(3, dtype=F64)), expected, atol=1e-12)
    assert torch.allclose(chordal_distance(R, torch.eye(3, dtype=F64), squared=False), expected.sqrt(), atol=1e-12)


def test_conversions_round_trip_and_conventions():
    R = uniform_rotation(100, generator=torch.Generator().manual_seed(5))
    q = matrix_to_quaternion(R)
    assert bool((q[:, 0] >= 0).all())
    assert torch.allclose(quaternion_to_matrix(q), R, atol=1e-12)
    assert torch.allclose(axis_angle_to_matrix(matrix_to_axis_angle(R)), R, atol=1e-10)
    # 90° about z is (w, x, y, z) = (cos 45°, 0, 0, sin 45°) and maps x to y
    Rz = axis_angle_to_matrix(torch.tensor([0, 0, math.pi / 2], dtype=F64))
    s = math.sqrt(0.5)
    assert torch.allclose(matrix_to_quaternion(Rz), torch.tensor([s, 0, 0, s], dtype=F64), atol=1e-12)
    assert torch.allclose(Rz @ torch.tensor([1.0, 0, 0], dtype=F64), torch.tensor([0, 1.0, 0], dtype=F64), atol=1e-12)


def test_kabsch_known_answer_weighted_and_batched():
    g = torch.Generator().manual_seed(6)
    P = torch.randn(3, 40, 3, generator=g, dtype=F64)
    R = uniform_rotation(3, generator=g)
    t = torch.randn(3, 3, generator=g, dtype=F64)
    Q = P @ R.transpose(-1, -2) + t[:, None]
    # corrupt 10 points, give them zero weight
    Q_bad = Q.clone()
    Q_bad[:, :10] += 5.0
    w = torch.ones(3, 40, dtype=F64)
    w[:, :10] = 0.0
    est = kabsch(P, Q_bad, w)
    assert float(rotation_error_deg(est.rotation, R).max()) < 1e-9
    assert torch.allclose(est.translation, t, atol=1e-10)
    assert float(rotation_error_deg(kabsch(P, Q_bad).rotation, R).max()) > 1.0  # unweighted is pulled off


def test_kabsch_float32_input_solves_in_float64():
    g = torch.Generator().manual_seed(7)
    P = torch.randn(100, 3, generator=g, dtype=F64)
    R = uniform_rotation(1, generator=g)[0]
    est = kabsch(P.float(), (P @ R.T).float())
    assert est.rotation.dtype == torch.float32
    assert float(rotation_error_deg(est.rotation.double(), R)) < 1e-4


def test_kabsch_reflection_case_returns_a_proper_rotation():
    # principal axes exactly along x, y, z (extents 3 > 2 > 0.5)
    P = torch.cat([torch.diag(torch.tensor([3.0, 2.0, 0.5], dtype=F64)), -torch.diag(torch.tensor([3.0, 2.0, 0.5], dtype=F64))])
    mirror = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=F64))
    est = kabsch(P, P @ mirror)
    assert _is_rotation(est.rotation)
    # the best proper rotation for a mirror across the thinnest axis is the identity
    assert float(rotation_error_deg(est.rotation, torch.eye(3, dtype=F64))) < 1e-9


def test_kabsch_without_centering_for_features():
    g = torch.Generator().manual_seed(9)
    Qs = torch.randn(2, 16, 3, generator=g, dtype=F64)
    R = uniform_rotation(2, generator=g)
    est = kabsch(Qs, Qs @ R.transpose(-1, -2), center=False)
    assert float(rotation_error_deg(est.rotation, R).max()) < 1e-9
    assert float(est.translation.abs().max()) == 0.0
    assert bool((est.singular_values[:, :-1] >= est.singular_values[:, 1:]).all())


@pytest.mark.parametrize("case", ["generic", "close_singular_values", "rank_one"])
def test_chordal_loss_gradient_through_svd_is_finite(case):
    g = torch.Generator().manual_seed(10)
    if case == "generic":
        Qs = torch.randn(4, 8, 3, generator=g, dtype=F64)
    elif case == "close_singular_values":
        base = torch.linalg.qr(torch.randn(8, 3, generator=g, dtype=F64))[0]  # orthonormal columns: s1=s2=s3
        Qs = (base + 1e-9 * torch.randn(4, 8, 3, generator=g, dtype=F64))
    else:
        v = torch.randn(4, 1, 3, generator=g, dtype=F64)
        Qs = torch.randn(4, 8, 1, generator=g, dtype=F64) * v  # every row parallel: rank 1
    Qs.requires_grad_(True)
    R_gt = uniform_rotation(4, generator=g)
    Qt = (Qs.detach() @ R_gt.transpose(-1, -2) + 0.01 * torch.randn(4, 8, 3, generator=g, dtype=F64)).requires_grad_(True)
    loss = chordal_distance(kabsch(Qs, Qt, center=False).rotation, R_gt).mean()
    loss.backward()
    assert torch.isfinite(loss)
    assert bool(torch.isfinite(Qs.grad).all()) and bool(torch.isfinite(Qt.grad).all())


def test_kabsch_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="matching"):
        kabsch(torch.zeros(5, 3), torch.zeros(4, 3))


def test_check_cloud_rank():
    rng = np.random.default_rng(0)
    planar = torch.from_numpy(np.c_[rng.normal(size=(50, 2)), np.zeros(50)])
    check_cloud_rank(planar)  # rank 2 is enough for a unique rotation
    line = torch.from_numpy(np.outer(rng.normal(size=50), [1.0, 2.0, 3.0]) + 7.0)
    with pytest.raises(DegenerateInputError, match="collinear"):
        check_cloud_rank(line, name="x.ply")
    with pytest.raises(DegenerateInputError, match="coincide"):
        check_cloud_rank(torch.full((20, 3), 3.0, dtype=F64))



def test_closed_forms_match_roma():
    """The conversions written here agree with roma's (the library they replace on the inference path)."""
    roma = pytest.importorskip("roma")
    g = torch.Generator().manual_seed(3)
    q = torch.randn(2000, 4, generator=g, dtype=F64)
    q = q / q.norm(dim=-1, keepdim=True)  # xyzw, as roma reads it
    R = roma.unitquat_to_rotmat(q)
    assert torch.allclose(quaternion_to_matrix(roma.quat_xyzw_to_wxyz(q)), R, atol=1e-14)
    ref = roma.quat_xyzw_to_wxyz(roma.rotmat_to_unitquat(R))
    assert torch.allclose(matrix_to_quaternion(R), torch.where(ref[:, :1] < 0, -ref, ref), atol=1e-14)
    rotvec = roma.rotmat_to_rotvec(R)
    assert torch.allclose(matrix_to_axis_angle(R), rotvec, atol=1e-12)
    assert torch.allclose(axis_angle_to_matrix(rotvec), R, atol=1e-12)
    draws = torch.randn(50, 4, generator=torch.Generator().manual_seed(4), dtype=F64)
    assert torch.allclose(uniform_rotation(50, generator=torch.Generator().manual_seed(4)),
                          roma.unitquat_to_rotmat(draws / draws.norm(dim=-1, keepdim=True)), atol=1e-14)  # same draws as before


def test_matrix_to_quaternion_at_180_degrees_and_axis_angle_near_0():
    for axis in torch.eye(3, dtype=F64):  # 180° about each axis: only the x, y or z branch is well conditioned
        R = 2 * torch.outer(axis, axis) - torch.eye(3, dtype=F64)
        assert torch.allclose(matrix_to_quaternion(R), torch.cat([torch.zeros(1, dtype=F64), axis]), atol=1e-15)
    v = torch.tensor([3e-7, -1e-7, 2e-7], dtype=F64)
    assert torch.allclose(matrix_to_axis_angle(axis_angle_to_matrix(v)), v, rtol=1e-9, atol=0)
    assert torch.allclose(matrix_to_axis_angle(torch.eye(3, dtype=F64)), torch.zeros(3, dtype=F64))


def test_kabsch_without_gradients_matches_roma_and_does_not_import_it():
    roma = pytest.importorskip("roma")
    M = torch.randn(300, 3, 3, generator=torch.Generator().manual_seed(5), dtype=F64)  # about half of them reflections
    from equivreg.geometry import _special_procrustes

    assert torch.equal(_special_procrustes(M), roma.special_procrustes(M, method="svd"))
    code = ("import sys, numpy as np; from equivreg import register; p = np.random.default_rng(0).normal(size=(300, 3)) * [3, 2, 1]; "
            "register(p, p @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]).T, model='init:tiny', points=256); "
            "print('roma' in sys.modules, 'torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]  # importing roma imports torch._dynamo: ~2 s of every CLI call


def test_axis_angle_gradient_is_finite_at_180_degrees():
    R = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=F64)).requires_grad_()
    matrix_to_axis_angle(R).sum().backward()
    assert bool(torch.isfinite(R.grad).all())
