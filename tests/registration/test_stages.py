import numpy as np
import pytest
import torch

from equivreg import InputError, register
from equivreg.cloud import estimate_normals, point_spacing, principal_frames, relative_gap
from equivreg.registration import defaults, pipeline, scoring, verification
from equivreg.geometry import random_rotation, rotation_error_deg
from equivreg.registration import Proposal, descriptor_poses
from equivreg.registration import alignment_score, feature_signed_axes, frame_rotations, polish, search_rotations, select, verify
from equivreg.registration.defaults import MIN_GAP, SPIN_GAP, SPINS
from equivreg.registration.hypotheses import axes_rotations
from scipy.spatial.transform import Rotation

from ..conftest import asymmetric_cloud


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


def test_frame_rotations_are_the_four_sign_choices_where_the_variances_differ():
    P = asymmetric_cloud(500, seed=2)
    (vs, As), (vt, At) = principal_frames(P), principal_frames(P @ _rotation(3).T)
    assert relative_gap(vs) > SPIN_GAP and np.allclose(frame_rotations(vs, As, vt, At), axes_rotations(As, At))


def _round_surface(n: int, seed: int) -> np.ndarray:
    """Samples of one surface without symmetry whose two smaller variances are equal (a linear map of
    its cross-sections makes them so): the axes in that plane are set by the sampling."""
    def sample(m, rng):
        z, phi = rng.uniform(-1.0, 1.0, m), rng.uniform(0.0, 2 * np.pi, m)
        r = 0.5 + 0.15 * z + 0.08 * np.cos(phi) + 0.06 * np.sin(2 * phi)
        return np.c_[r * np.cos(phi), r * np.sin(phi), 1.5 * z]

    w, v = np.linalg.eigh(np.cov(sample(200_000, np.random.default_rng(0))[:, :2].T))
    P = sample(n, np.random.default_rng(seed))
    P[:, :2] = P[:, :2] @ (v @ np.diag(np.sqrt(w.mean() / w)) @ v.T)
    return P


@pytest.mark.parametrize("vals, axis", [([1.0, 0.95, 0.3], 2), ([1.0, 0.3, 0.29], 0)])
def test_frames_spin_about_the_distinct_axis(vals, axis):
    spun = frame_rotations(np.array(vals), np.eye(3), np.array(vals), np.eye(3))  # frame coordinates
    rotvec = Rotation.from_matrix(spun[:SPINS]).as_rotvec()  # the turns (the rest are flipped)
    assert np.allclose(np.delete(rotvec, axis, axis=1), 0.0, atol=1e-12)
    assert sorted(np.round(np.degrees(np.abs(rotvec[:, axis])))) == sorted(min(k, 12 - k) * 30.0 for k in range(12))
    with pytest.raises(ValueError, match="even"):
        frame_rotations(np.array(vals), np.eye(3), np.array(vals), np.eye(3), spins=11)


def test_frame_spins_find_what_the_four_sign_choices_miss():
    """Two samplings of a shape with two nearly equal variances: their axes in that plane disagree
    (by far more than polishing recovers), the spun frames do not."""
    R = _rotation(2)
    src, tgt = _round_surface(1024, 5), _round_surface(1024, 6) @ R.T
    (vs, As), (vt, At) = principal_frames(src), principal_frames(tgt)
    spun = frame_rotations(vs, As, vt, At)
    assert spun.shape == (2 * SPINS, 3, 3) and np.allclose(np.linalg.det(spun), 1.0)
    assert all(np.abs(spun - C).max(axis=(1, 2)).min() < 1e-12 for C in axes_rotations(As, At))  # the four among them
    four, spins = verify(src, tgt, axes_rotations(As, At)), verify(src, tgt, spun)
    assert _err(four.rotations[four.best], R) > 30.0 and _err(spins.rotations[spins.best], R) < 1.0


def test_search_rotations_cover_every_rotation():
    """128 rotations between the frames; every rotation lies within 46° of one of them (polishing
    converges from there), whatever the frames."""
    A = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    A[:, 2] *= np.linalg.det(A)
    S = search_rotations(A, np.eye(3))
    assert S.shape == (128, 3, 3) and np.allclose(S @ S.transpose(0, 2, 1), np.eye(3), atol=1e-12) and np.allclose(np.linalg.det(S), 1.0)
    probes = random_rotation(500, 180.0, generator=torch.Generator().manual_seed(1)).double().numpy()
    cos = (np.einsum("pij,kij->pk", probes, S) - 1.0) / 2.0  # [P, K] cos of the angle between each pair
    nearest = np.degrees(np.arccos(np.clip(cos.max(axis=1), -1.0, 1.0)))
    assert max(nearest) < 47.0 and np.median(nearest) < 30.0


def test_search_is_equivariant_and_keeps_the_best_fit():
    """``align="search"``: the verify hypotheses plus the spread; the result rotates with the target
    (to the resolution of the polish's nearest-neighbour matching: a match that flips between two
    near-equidistant points moves the pose by ~0.01°)."""
    src, tgt, R = _noisy_pair(14)
    S = _rotation(15)
    res = register(src, tgt, model="init:tiny", align="search")
    turned = register(src, tgt @ S.T, model="init:tiny", align="search")
    assert res.diagnostics.align == "search" and res.diagnostics.hypothesis in ("features", "axes", "search")
    assert _err(res.rotation, R) < 1.0 and _err(turned.rotation, S @ res.rotation) < 0.05
    assert not register(src, tgt, model="init:tiny").diagnostics.searched  # the default's fit is good: no search


def _terrain_crops(seed: int, source_below: float = 0.4, target_above: float = -0.4):
    """Two overlapping crops (by default 60 % of each: ``x < source_below`` and ``x > target_above``) of
    one bumpy surface, independently sampled; the target turned by a rotation at up to 180°."""
    bumps, heights = np.random.default_rng(99).uniform(-1, 1, (12, 2)), np.random.default_rng(98).uniform(0.1, 0.4, 12)

    def sample(rng):
        xy = rng.uniform(-1.0, 1.0, (3000, 2))
        z = (heights * np.exp(-((xy[:, None] - bumps) ** 2).sum(axis=2) / 0.08)).sum(axis=1)
        return np.c_[xy, z]

    R = _rotation(seed)
    S, T = sample(np.random.default_rng(2 * seed + 10)), sample(np.random.default_rng(2 * seed + 11))
    return S[S[:, 0] < source_below], T[T[:, 0] > target_above] @ R.T + 0.3, R


def test_a_poor_fit_widens_to_descriptor_poses_that_find_a_partial_overlap(monkeypatch):
    """The crops' frames differ, and the kept fit of the frames' and features' hypotheses is poor:
    ``verify`` (the default) then adds FPFH-RANSAC poses; ``align="search"`` its 128 rotations as well."""
    src, tgt, R = _terrain_crops(5)
    default, search = register(src, tgt, model="init:tiny"), register(src, tgt, model="init:tiny", align="search")
    assert default.diagnostics.searched and default.diagnostics.hypothesis == "descriptors" and _err(default.rotation, R) < 2.0
    assert _err(np.array(default.diagnostics.global_rotation), R) < 30.0  # started from the matches' pose, polished from there
    assert search.diagnostics.searched and search.diagnostics.hypothesis in ("search", "descriptors") and _err(search.rotation, R) < 7.0
    spread = search_rotations(principal_frames(src)[1], principal_frames(tgt)[1])
    if search.diagnostics.hypothesis == "search":  # started from one of the spread rotations
        assert min(_err(np.array(search.diagnostics.global_rotation), S) for S in spread) < 1e-9
    for kwargs in ({"refine": "none"}, {"align": "features"}, {"align": "axes"}):  # only refined verify widens
        assert not register(src, tgt, model="init:tiny", **kwargs).diagnostics.searched
    assert register(src, tgt, model="init:tiny").to_dict()["searched"] is True
    monkeypatch.setattr(defaults, "SEARCH_FIT", np.inf)  # never widen: the frames and features keep a pose 130° off
    frames = register(src, tgt, model="init:tiny", features="always")
    assert not frames.diagnostics.searched and _err(frames.rotation, R) > 30.0


def test_widening_polishes_each_hypothesis_once_and_refines_the_best(monkeypatch):
    """A poor fit widens inside ``verify``: the first hypotheses are polished once, then only the
    extra ones (the search rotations and the proposed poses); all are ranked together, the best few
    refined once, and the kept one is named in input order. A good fit polishes nothing more."""
    src, tgt, R = _terrain_crops(5)
    frames = frame_rotations(*principal_frames(src), *principal_frames(tgt))
    spread = search_rotations(principal_frames(src)[1], principal_frames(tgt)[1])
    f, m = len(frames), len(spread)
    polished, refined, proposed, real = [], [], [], verification._polish
    monkeypatch.setattr(verification, "_polish", lambda s, t, rots, **kw: polished.append(len(rots)) or real(s, t, rots, **kw))
    truth = np.eye(4)
    truth[:3, :3], truth[:3, 3] = R, 0.3

    def propose(s, t, normals):  # one full pose, the truth: it must win and be named after the search
        proposed.append(len(s))
        return Proposal(truth[None])

    def refine(poses):
        refined.append(len(poses))
        return poses

    v = verify(src, tgt, frames, refine=refine, widen=spread, propose=propose)
    assert v.widened and polished == [f, m + 1] and proposed and v.proposed == 1
    assert len(refined) == 1 and 1 < refined[0] <= defaults.ICP_POSES and len(v.rotations) == refined[0]
    assert v.hypothesis == f + m and np.allclose(v.start, truth) and _err(v.rotations[v.best], R) < 1.0
    polished.clear(), refined.clear(), proposed.clear()
    a, b, _ = _noisy_pair(14)  # a good fit
    frames = frame_rotations(*principal_frames(a), *principal_frames(b))
    v = verify(a, b, frames, refine=refine, widen=spread, propose=propose)
    assert not v.widened and polished == [len(frames)] and refined and not proposed and v.proposed == 0
    for kwargs in ({"widen": spread}, {"propose": propose}, {"refine": refine}):
        with pytest.raises(ValueError, match="polished"):
            verify(src, tgt, frames, steps=0, **kwargs)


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
    """Noisy copies, closed forms (no refinement): the untrained encoder's features drift, the
    principal axes barely move."""
    src, tgt, R = _noisy_pair(10)
    feats = register(src, tgt, model="init:tiny", align="features", refine="none")
    axes = register(src, tgt, model="init:tiny", align="axes", refine="none")
    verified = register(src, tgt, model="init:tiny", refine=None)
    assert feats.diagnostics.hypothesis == "features" and axes.diagnostics.hypothesis == "axes"
    assert verified.diagnostics.align == "verify" and verified.diagnostics.hypothesis == "axes"
    assert verified.diagnostics.refine == "none" and verified.diagnostics.global_rotation is None
    assert _err(axes.rotation, R) < 1.0 and _err(verified.rotation, R) < 1.0
    assert _err(feats.rotation, R) > 2.0 * _err(verified.rotation, R)
    sigma = 0.02 * np.sqrt((src**2).sum(axis=1).mean())
    assert 0.0 < verified.diagnostics.fit < 20 * sigma and feats.diagnostics.fit > verified.diagnostics.fit  # input units
    assert verified.to_dict()["hypothesis"] == "axes"


def test_fast_refinement_polishes_every_hypothesis_before_the_choice():
    """The default: each hypothesis converges locally first, so the untrained encoder's drifted
    feature rotation lands on the truth; the other poses (flips) stay distinct and fit far worse."""
    src, tgt, R = _noisy_pair(10)
    tgt = tgt + [0.5, -0.2, 0.1]
    closed = register(src, tgt, model="init:tiny", align="features", refine="none")
    polished = register(src, tgt, model="init:tiny", align="features")
    assert polished.diagnostics.refine == "fast" and polished.diagnostics.runner_up is None  # one pose only
    assert _err(closed.rotation, R) > 1.0 and _err(polished.rotation, R) < 0.2
    assert np.allclose(polished.diagnostics.global_rotation, closed.rotation)  # the hypothesis before polishing
    fast = register(src, tgt, model="init:tiny")
    assert _err(fast.rotation, R) < 0.2 and np.abs(fast.translation - [0.5, -0.2, 0.1]).max() < 0.02
    runner = fast.diagnostics.runner_up  # an asymmetric shape: the other poses fit far worse (or were pruned)
    assert runner is None or (runner.angle_deg > 90.0 and runner.fit_ratio < 0.5)
    assert fast.to_dict()["runner_up"] == (None if runner is None else {"fit_ratio": runner.fit_ratio, "angle_deg": runner.angle_deg})


def test_polish_is_equivariant():
    """Rotating and shifting both clouds conjugates the polished poses (float64, to ~1e-9)."""
    src, tgt, _ = _noisy_pair(20)
    starts = axes_rotations(principal_frames(src)[1], principal_frames(tgt)[1])
    G, g, h = _rotation(21), np.array([1.0, -2.0, 0.5]), np.array([-0.3, 0.2, 2.0])
    R, t = polish(src, tgt, starts, target_normals=estimate_normals(tgt))
    # source' = src G^T + g, target' = tgt G^T + h: the pose becomes G R G^T, t' = G t + h - G R G^T g
    R2, t2 = polish(src @ G.T + g, tgt @ G.T + h, G @ starts @ G.T, target_normals=estimate_normals(tgt) @ G.T)
    assert np.allclose(R2, G @ R @ G.T, atol=1e-9)
    assert np.allclose(t2, t @ G.T + h - np.einsum("kij,j->ki", R2, g), atol=1e-9)



def test_a_polish_goes_on_as_one_polish_of_all_its_steps():
    """``first_step``: 5 steps and then 10 more from step 5 give one 15-step polish's poses (the steps after
    the prune see every point, capped), not a second polish started afresh on the prune's subsample."""
    from equivreg.registration.refine import _polish

    src, tgt, _ = _noisy_pair(24)
    starts = axes_rotations(principal_frames(src)[1], principal_frames(tgt)[1])
    kw = dict(target_normals=estimate_normals(tgt), spacing=point_spacing(tgt), prune=False)
    R15, t15, _ = _polish(src, tgt, starts, translations=None, steps=15, **kw)
    R5, t5, _ = _polish(src, tgt, starts, translations=None, steps=5, **kw)
    R, t, _ = _polish(src, tgt, R5, translations=t5, steps=10, first_step=5, **kw)
    assert np.allclose(R, R15, atol=1e-9) and np.allclose(t, t15, atol=1e-9)
    R_fresh, _, _ = _polish(src, tgt, R5, translations=t5, steps=10, **kw)  # afresh: its first steps differ
    assert not np.allclose(R_fresh, R15, atol=1e-9)

def test_verify_flags_a_symmetric_shape_as_ambiguous():
    """An ellipsoid resampled twice: its 180° turns fit as well as the truth (runner-up ratio ≈ 1)."""
    rng = np.random.default_rng(22)
    R = _rotation(23)

    def ellipsoid(n):
        d = rng.normal(size=(n, 3))
        return d / np.linalg.norm(d, axis=1, keepdims=True) * [3.0, 2.0, 1.0]

    src, tgt = ellipsoid(1000), ellipsoid(1000) @ R.T
    v = verify(src, tgt, axes_rotations(principal_frames(src)[1], principal_frames(tgt)[1]))
    assert v.runner_up is not None and v.runner_up[0] > 0.9 and v.runner_up[1] > 170.0
    assert min(_err(Rk, R) for Rk in v.rotations) < 1.0 and sorted(_err(Rk, R) for Rk in v.rotations)[1] > 170.0


def test_axes_fall_back_to_features_when_variances_tie():
    rng = np.random.default_rng(11)
    P = rng.normal(size=(600, 3))
    c = P - P.mean(axis=0)
    P = c @ np.linalg.inv(np.linalg.cholesky(c.T @ c / len(c))).T  # whitened: equal variances
    P[:, 0] += 0.3 * P[:, 1] ** 2 - 0.3 * (P[:, 1] ** 2).mean()  # asymmetric, variances still nearly tied
    assert relative_gap(principal_frames(P)[0]) < MIN_GAP
    R = _rotation(12)
    res = register(P, P @ R.T, model="init:tiny", align="axes")
    assert res.diagnostics.hypothesis == "features" and _err(res.rotation, R) < 1e-6


def test_align_is_checked():
    P = asymmetric_cloud(300, seed=13)
    with pytest.raises(InputError, match="align"):
        register(P, P, model="init:tiny", align="pca")


def test_refine_icp_of_dense_clouds_is_coarse_to_fine(monkeypatch):
    """Inputs over ``DESCRIPTOR_POINTS``: the best poses are refined on the dense samples, the kept one
    then on every point, both within the threshold of every point's spacing; that last pose is returned."""
    from equivreg.cloud import point_spacing

    runs = []

    def recording_icp(source, target, transform, threshold=None):
        out = real(source, target, transform, threshold)
        runs.append((len(source), len(target), len(np.asarray(transform).reshape(-1, 4, 4)), threshold, out.copy()))
        return out

    real = pipeline.refine_icp
    monkeypatch.setattr(pipeline, "refine_icp", recording_icp)
    rng = np.random.default_rng(3)
    P = asymmetric_cloud(6000, seed=3)
    R = _rotation(4)
    sigma = 0.01 * np.sqrt((P**2).sum(axis=1).mean())
    src, tgt = P + sigma * rng.normal(size=P.shape), (P + sigma * rng.normal(size=P.shape)) @ R.T + 0.3
    res = register(src, tgt, model="init:tiny", refine="icp")
    (n1, m1, k1, thr1, _), (n2, m2, k2, thr2, last) = runs
    assert (n1, m1) == (defaults.DESCRIPTOR_POINTS, defaults.DESCRIPTOR_POINTS) and k1 >= 1
    assert (n2, m2, k2) == (6000, 6000, 1) and thr1 == thr2 == pytest.approx(defaults.ICP_THRESHOLD * point_spacing(tgt))
    assert np.allclose(res.transformation, last) and _err(res.rotation, R) < 0.5


def test_refine_icp_refines_the_best_distinct_polished_poses_and_keeps_the_best(monkeypatch):
    """``refine="icp"``: one ICP call on the whole clouds for the ``ICP_POSES`` best distinct polished
    poses (the default's answer first); the best fit of the refined poses is returned."""
    runs = []

    def recording_icp(source, target, transform, threshold=None):
        out = real(source, target, transform, threshold)
        runs.append((np.asarray(transform).copy(), out.copy()))
        return out

    real = pipeline.refine_icp
    monkeypatch.setattr(pipeline, "refine_icp", recording_icp)
    src, tgt, R = _noisy_pair(14)
    tgt = tgt + [0.5, -0.2, 0.1]
    fast = register(src, tgt, model="init:tiny")
    res = register(src, tgt, model="init:tiny", refine="icp")
    assert len(runs) == 1 and 1 < len(runs[0][0]) <= defaults.ICP_POSES and res.diagnostics.refine == "icp"
    starts, refined = runs[0]
    assert np.allclose(starts[0, :3, :3], fast.rotation) and np.allclose(starts[0, :3, 3], fast.translation)  # the best first
    assert min(rotation_error_deg(torch.from_numpy(starts[1:, :3, :3]),
                                  torch.from_numpy(starts[0, :3, :3]).expand(len(starts) - 1, 3, 3))) >= defaults.DISTINCT_DEG
    normals = (estimate_normals(src), estimate_normals(tgt))
    fits = [alignment_score(src, tgt, T[:3, :3], T[:3, 3], normals=normals) for T in refined]
    kept = next(k for k, T in enumerate(refined) if np.allclose(T[:3, :3], res.rotation) and np.allclose(T[:3, 3], res.translation))
    assert fits[kept] <= min(fits) / 0.97 and res.diagnostics.fit == pytest.approx(fits[kept])  # best, up to the tie rule
    assert _err(res.rotation, R) < 0.5 and np.abs(res.translation - [0.5, -0.2, 0.1]).max() < 0.02
    assert max(fits) > 2 * min(fits)  # the other starts converged elsewhere


def test_refine_is_checked():
    P = asymmetric_cloud(300, seed=13)
    with pytest.raises(InputError, match="refine"):
        register(P, P, model="init:tiny", refine="gicp")


def test_point_to_plane_score_ignores_sliding_along_the_surface():
    """On a plane sampled twice, point distances keep a sampling floor; point-to-plane ones do not."""
    rng = np.random.default_rng(17)
    a, b = (np.c_[rng.uniform(-1, 1, size=(800, 2)), np.zeros(800)] for _ in range(2))
    n = np.tile([0.0, 0.0, 1.0], (800, 1))
    assert alignment_score(a, b, np.eye(3), np.zeros(3)) > 0.01
    assert alignment_score(a, b, np.eye(3), np.zeros(3), normals=(n, n)) < 1e-12
    assert alignment_score(a, b, np.eye(3), np.array([0, 0, 0.1]), normals=(n, n)) == pytest.approx(0.1)


def test_select_scores_big_clouds_on_a_subset(monkeypatch):
    sizes = []
    real = scoring.NearestNeighbours
    monkeypatch.setattr(scoring, "NearestNeighbours", lambda pts: sizes.append(len(pts)) or real(pts))
    P = asymmetric_cloud(9000, seed=15)
    R = _rotation(16)
    best, scores = select(P, P @ R.T, [np.eye(3), R], max_points=1000)  # every 9th point
    assert sizes == [1000, 1000] and best == 1 and scores[1] < 1e-9 < scores[0]


def test_point_distances_break_a_tie_of_surfaces(monkeypatch):
    """Poses whose point-to-plane fits are within TIE_RATIO are decided by point distances."""
    calls = []

    def fake_select(source, target, rotations, translations=None, *, max_points=4096, normals=None):
        calls.append(normals is not None)
        scores = [1.00, 1.02, 2.00] if normals is not None else [0.5, 0.3][: len(rotations)]
        return int(np.argmin(scores)), scores

    monkeypatch.setattr(scoring, "select", fake_select)
    real = verification._polish  # every pose polished to the end (none pruned), so all three are scored
    monkeypatch.setattr(verification, "_polish", lambda *a, **kw: (lambda R, t, done: (R, t, np.ones_like(done)))(*real(*a, **kw)))
    P = asymmetric_cloud(300, seed=41)
    v = verify(P, P, [np.eye(3), _rotation(42), _rotation(43)])
    assert calls == [True, False] and v.best == 1  # the first two tie on surfaces; the second fits the samples


def test_a_surface_of_revolution_is_reported_as_ambiguous():
    """Noisy copies of a surface of revolution: turned 180° about its axis it lies on itself (the
    point-to-plane fits tie within 2 %), but only the true pose puts each sample back near its own."""
    rng = np.random.default_rng(40)
    z = rng.uniform(-1.0, 1.0, 1500)
    phi = rng.uniform(0.0, 2 * np.pi, 1500)
    r = 0.4 + 0.2 * z + 0.1 * z**2  # a bottle-like profile, no symmetry top to bottom
    P = np.c_[r * np.cos(phi), r * np.sin(phi), 1.5 * z]
    turn = np.diag([-1.0, -1.0, 1.0])  # 180° about the axis of revolution
    src, tgt = (P + 0.02 * rng.normal(size=P.shape) for _ in range(2))
    v = verify(src, tgt, [turn, np.eye(3)])
    assert v.best == 1 and _err(v.rotations[1], np.eye(3)) < 2.0
    assert v.runner_up is not None and v.runner_up[0] > 0.97 and v.runner_up[1] > 170.0


def test_pruned_poses_stop_where_they_were_and_the_others_run_alone():
    """The batch's bookkeeping: a pose far worse after one step (here the middle one) keeps its
    one-step pose; every other pose ends where it would have been polished on its own."""
    src, tgt, _ = _noisy_pair(44)
    starts = axes_rotations(principal_frames(src)[1], principal_frames(tgt)[1])[[0, 1, 2]]
    normals = estimate_normals(tgt)
    one = [polish(src, tgt, starts[k : k + 1], target_normals=normals, steps=1) for k in range(3)]
    alone = [polish(src, tgt, starts[k : k + 1], target_normals=normals) for k in range(3)]
    R, t = polish(src, tgt, starts, target_normals=normals)
    moved = [np.linalg.norm(R[k] - alone[k][0][0]) < 1e-12 for k in range(3)]
    pruned = [np.linalg.norm(R[k] - one[k][0][0]) < 1e-12 and np.linalg.norm(t[k] - one[k][1][0]) < 1e-12 for k in range(3)]
    assert all(m or p for m, p in zip(moved, pruned)) and any(pruned) and moved.count(True) >= 1


def test_verify_uses_a_subset_of_big_clouds_and_stays_exact():
    P = asymmetric_cloud(9000, seed=45)
    R = _rotation(46)
    v = verify(P, P @ R.T + 2.0, axes_rotations(principal_frames(P)[1], principal_frames(P @ R.T)[1]), max_points=1000)
    assert _err(v.rotations[v.best], R) < 1e-6 and np.allclose(v.translations[v.best], 2.0)


def test_point_spacing_ignores_duplicated_points():
    P = asymmetric_cloud(500, seed=47)
    assert point_spacing(np.r_[P, P]) == pytest.approx(point_spacing(P), rel=0.3) and point_spacing(np.r_[P, P]) > 0


def test_polish_keeps_the_truth_of_partial_crops(monkeypatch):
    """Crops overlapping by about half: a trim of 0.9 alone pulls the true pose 3.7-4.8° off (the
    parts the other crop lacks are matched too); the cap on match distances keeps it."""
    src, tgt, R = _terrain_crops(6)
    normals = estimate_normals(tgt)
    kept = polish(src, tgt, R[None], translations=np.full((1, 3), 0.3), target_normals=normals)[0][0]
    monkeypatch.setattr(defaults, "CAP_AFTER", 10**6)
    drifted = polish(src, tgt, R[None], translations=np.full((1, 3), 0.3), target_normals=normals)[0][0]
    assert _err(kept, R) < 0.5 < 2.0 < _err(drifted, R)


def test_capped_poses_keep_the_truth_of_a_small_overlap():
    """Crops overlapping by 10-13 % of each: the two uncapped first steps pull the true pose 11-17° off,
    beyond recovery; a pose marked ``capped`` (a dense descriptor pose: on the overlap) keeps it."""
    from equivreg.registration.refine import _polish

    for seed in (5, 6):
        src, tgt, R = _terrain_crops(seed, source_below=0.0, target_above=-0.2)
        normals = estimate_normals(tgt)
        both = np.stack([R, R])
        Rk, _, refined = _polish(src, tgt, both, translations=np.full((2, 3), 0.3), target_normals=normals, steps=5,
                                 capped=np.array([False, True]))
        assert _err(Rk[1], R) < 0.5 < 5.0 < _err(Rk[0], R) and refined[1]


def test_descriptor_poses_find_a_partial_overlap_and_rotate_with_the_clouds():
    src, tgt, R = _terrain_crops(5)
    G = _rotation(21)
    T = descriptor_poses(src, tgt)
    T_turned = descriptor_poses(src @ G.T, tgt @ G.T)
    assert 1 <= len(T) <= defaults.DESCRIPTOR_POSES and _err(T[0, :3, :3], R) < 30.0
    assert _err(T_turned[0, :3, :3], G @ R @ G.T) < 30.0  # found again when both clouds turn (close, not exact: normals' signs)
    assert len(descriptor_poses(src[:2], tgt[:2])) == 0  # too few points for a pose


def test_farthest_point_sampling_picks_from_a_strided_pool(monkeypatch):
    """Clouds over FPS_POOL points are sampled from every ⌈N / FPS_POOL⌉-th point (FPS costs N · n)."""
    from equivreg.registration.encode import _sample
    from equivreg.registration.inputs import Cloud
    from equivreg.registration.options import Sampling

    P = asymmetric_cloud(1000, seed=3)
    monkeypatch.setattr(defaults, "FPS_POOL", 100)
    picked = _sample(Cloud(P, None), 50, Sampling.FPS, np.random.default_rng(0))
    assert len(picked.points) == 50
    rows = [int(np.flatnonzero((P == p).all(axis=1))[0]) for p in picked.points]
    assert all(r % 10 == 0 for r in rows) and len(set(rows)) == 50
    assert len(_sample(Cloud(P, None), 300, Sampling.FPS, np.random.default_rng(0)).points) == 300  # a pool of at least n


def test_widening_with_nothing_to_add_keeps_the_first_ranking():
    src, tgt, _ = _terrain_crops(5)
    frames = frame_rotations(*principal_frames(src), *principal_frames(tgt))
    plain = verify(src, tgt, frames)
    empty = verify(src, tgt, frames, widen=np.zeros((0, 3, 3)), propose=lambda s, t, n: Proposal(np.zeros((0, 4, 4))))
    assert empty.widened and empty.proposed == 0 and empty.best == plain.best and np.allclose(empty.rotations, plain.rotations)


def test_nearest_neighbours_refuse_what_small_gicp_would_get_wrong():
    from equivreg.cloud import NearestNeighbours

    with pytest.raises(ValueError, match="at least one point"):
        NearestNeighbours(np.zeros((0, 3)))  # small_gicp would crash the interpreter
    nn = NearestNeighbours(np.eye(3))
    with pytest.raises(ValueError, match="must lie in"):
        nn.query(np.zeros((2, 3)), k=4)  # small_gicp would pad with index 2**64 - 1
    d, i = nn.query(np.zeros((2, 3)), k=3)
    assert d.shape == i.shape == (2, 3) and bool(np.allclose(d, 1.0))
