import numpy as np
import pytest
import torch

from equivreg import InputError, register
from equivreg.geometry import random_rotation, rotation_error_deg
from equivreg.hypotheses import (
    MIN_GAP,
    alignment_score,
    axes_rotations,
    feature_signed_axes,
    principal_frames,
    relative_gap,
    select,
)

from .conftest import asymmetric_cloud


def _rotation(seed: int) -> np.ndarray:
    return random_rotation(1, 180.0, generator=torch.Generator().manual_seed(seed))[0].double().numpy()


def _err(R_est, R) -> float:
    return float(rotation_error_deg(torch.as_tensor(R_est), torch.as_tensor(R)))


def test_principal_frames_are_proper_and_rotate_with_the_cloud():
    P = asymmetric_cloud(500, seed=0)
    R = _rotation(1)
    vals, axes = principal_frames(P)
    vals_r, axes_r = principal_frames(P @ R.T + 3.0)
    assert np.all(np.diff(vals) < 0) and np.allclose(vals, vals_r, rtol=1e-10)
    assert np.isclose(np.linalg.det(axes), 1.0) and np.isclose(np.linalg.det(axes_r), 1.0)
    assert np.allclose(np.abs(axes_r.T @ (R @ axes)), np.eye(3), atol=1e-9)  # the same axes, up to sign


def test_one_of_the_four_axis_rotations_is_exact():
    P = asymmetric_cloud(500, seed=2)
    R = _rotation(3)
    cands = axes_rotations(principal_frames(P)[1], principal_frames(P @ R.T)[1])
    assert cands.shape == (4, 3, 3)
    assert np.allclose(np.linalg.det(cands), 1.0) and np.allclose(cands @ cands.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    errs = sorted(_err(C, R) for C in cands)
    assert errs[0] < 1e-8 and errs[1] > 90.0  # exactly one is right; the others flip two axes (180° off)


def test_features_choose_the_signs():
    P = asymmetric_cloud(500, seed=4)
    R = _rotation(5)
    q_src = np.random.default_rng(6).normal(size=(16, 3))
    R_est = feature_signed_axes(q_src, q_src @ R.T, principal_frames(P)[1], principal_frames(P @ R.T)[1])
    assert _err(R_est, R) < 1e-8


def test_relative_gap():
    assert relative_gap(np.array([4.0, 2.0, 1.0])) == pytest.approx(0.5)
    assert relative_gap(np.array([1.0, 1.0, 0.5])) == 0.0


def test_select_prefers_the_rotation_that_overlays_the_clouds():
    P = asymmetric_cloud(400, seed=7)
    R = _rotation(8)
    best, scores = select(P, P @ R.T + 1.0, [np.eye(3), R, R.T])
    assert best == 1 and scores[1] < 1e-9 < min(scores[0], scores[2])


def _noisy_pair(seed: int):
    rng = np.random.default_rng(seed)
    P = asymmetric_cloud(1024, seed=seed)
    R = _rotation(seed + 1)
    sigma = 0.02 * np.sqrt((P**2).sum(axis=1).mean())
    return P + sigma * rng.normal(size=P.shape), (P + sigma * rng.normal(size=P.shape)) @ R.T, R


def test_verify_and_axes_beat_untrained_features_under_noise():
    """Noisy copies: the untrained encoder's features drift, the principal axes barely move."""
    src, tgt, R = _noisy_pair(10)
    feats = register(src, tgt, model="init:tiny", align="features")
    axes = register(src, tgt, model="init:tiny", align="axes")
    verified = register(src, tgt, model="init:tiny")
    assert feats.diagnostics["hypothesis"] == "features" and axes.diagnostics["hypothesis"] == "axes"
    assert verified.diagnostics["align"] == "verify" and verified.diagnostics["hypothesis"] == "axes"
    assert _err(axes.rotation, R) < 1.0 and _err(verified.rotation, R) < 1.0
    assert _err(feats.rotation, R) > 2.0 * _err(verified.rotation, R)
    sigma = 0.02 * np.sqrt((src**2).sum(axis=1).mean())
    assert 0.0 < verified.diagnostics["fit"] < 20 * sigma and feats.diagnostics["fit"] is None  # input units
    assert verified.to_dict()["hypothesis"] == "axes"


def test_axes_fall_back_to_features_when_variances_tie():
    rng = np.random.default_rng(11)
    P = rng.normal(size=(600, 3))
    c = P - P.mean(axis=0)
    P = c @ np.linalg.inv(np.linalg.cholesky(c.T @ c / len(c))).T  # whitened: equal variances
    P[:, 0] += 0.3 * P[:, 1] ** 2 - 0.3 * (P[:, 1] ** 2).mean()  # asymmetric, variances still nearly tied
    assert relative_gap(principal_frames(P)[0]) < MIN_GAP
    R = _rotation(12)
    res = register(P, P @ R.T, model="init:tiny", align="axes")
    assert res.diagnostics["hypothesis"] == "features" and _err(res.rotation, R) < 1e-6


def test_align_is_checked():
    P = asymmetric_cloud(300, seed=13)
    with pytest.raises(InputError, match="align"):
        register(P, P, model="init:tiny", align="pca")


def test_refine_keeps_the_best_refined_hypothesis(monkeypatch):
    """Every hypothesis is refined; the one that fits best after refinement is returned, and the
    diagnostics' global estimate is that hypothesis before refinement."""
    from equivreg import refine

    runs = []

    def recording_icp(source, target, transform):
        out = real(source, target, transform)
        runs.extend(zip(np.reshape(transform, (-1, 4, 4)).copy(), np.reshape(out, (-1, 4, 4))))
        return out

    real = refine.refine_icp
    monkeypatch.setattr(refine, "refine_icp", recording_icp)
    src, tgt, R = _noisy_pair(14)
    tgt = tgt + [0.5, -0.2, 0.1]
    res = register(src, tgt, model="init:tiny", refine="icp")
    assert len(runs) == 5 and res.diagnostics["refine"] == "icp"
    normals = (refine.estimate_normals(src), refine.estimate_normals(tgt))  # refined poses: point-to-plane
    fits = [alignment_score(src, tgt, T[:3, :3], T[:3, 3], normals=normals) for _, T in runs]
    kept = int(np.argmin(fits))
    assert np.allclose(res.rotation, runs[kept][1][:3, :3]) and res.diagnostics["fit"] == pytest.approx(fits[kept])
    assert np.allclose(res.diagnostics["global_rotation"], runs[kept][0][:3, :3])
    assert res.diagnostics["hypothesis"] == ("features" if kept == 0 else "axes")
    assert _err(res.rotation, R) < 0.5 and np.abs(res.translation - [0.5, -0.2, 0.1]).max() < 0.02
    assert max(fits) > 2 * min(fits)  # the other sign choices converged elsewhere (noise floor: min)


def test_point_to_plane_score_ignores_sliding_along_the_surface():
    """On a plane sampled twice, point distances keep a sampling floor; point-to-plane ones do not."""
    rng = np.random.default_rng(17)
    a, b = (np.c_[rng.uniform(-1, 1, size=(800, 2)), np.zeros(800)] for _ in range(2))
    n = np.tile([0.0, 0.0, 1.0], (800, 1))
    assert alignment_score(a, b, np.eye(3), np.zeros(3)) > 0.01
    assert alignment_score(a, b, np.eye(3), np.zeros(3), normals=(n, n)) < 1e-12
    assert alignment_score(a, b, np.eye(3), np.array([0, 0, 0.1]), normals=(n, n)) == pytest.approx(0.1)


def test_select_scores_big_clouds_on_a_subset(monkeypatch):
    from equivreg import hypotheses

    sizes = []
    real = hypotheses.cKDTree
    monkeypatch.setattr(hypotheses, "cKDTree", lambda pts: sizes.append(len(pts)) or real(pts))
    P = asymmetric_cloud(9000, seed=15)
    R = _rotation(16)
    best, scores = select(P, P @ R.T, [np.eye(3), R], max_points=1000)  # every 9th point
    assert sizes == [1000, 1000] and best == 1 and scores[1] < 1e-9 < scores[0]
