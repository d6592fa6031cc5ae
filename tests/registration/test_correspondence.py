"""Descriptor matches: edge-consistent RANSAC triples, the support of a pose, and the choice by support."""

import numpy as np
import pytest

from equivreg.models import load_model
from equivreg.cloud import estimate_normals, point_spacing
from equivreg.registration import Proposal, defaults, descriptor_matches, descriptor_proposal, fpfh, pipeline, rank, verify
from equivreg.registration.encode import described_on
from equivreg.registration.inputs import Cloud
from equivreg.registration.options import Sampling
from equivreg.registration.refine import poses

from ..conftest import asymmetric_cloud
from .test_stages import _err, _rotation, _terrain_crops


def _truth(R: np.ndarray, shift: float = 0.3) -> np.ndarray:
    return poses(R[None], np.full((1, 3), shift))[0]


def test_estimated_normals_and_descriptors_turn_with_the_cloud():
    # Open3D signs estimated normals by the coordinate axes; oriented by the cloud, they turn with it
    P = _terrain_crops(5)[0]
    R = _rotation(4)
    n, n_turned = estimate_normals(P), estimate_normals(P @ R.T)
    assert np.mean(np.abs((n @ R.T * n_turned).sum(1)) > 0.999) > 0.99  # the same lines...
    assert np.mean((n @ R.T * n_turned).sum(1) > 0.999) > 0.99  # ...and the same signs
    d = point_spacing(P)
    f, f_turned = fpfh(P, d), fpfh(P @ R.T, d)
    same = np.abs(f - f_turned).sum(1) < 0.01 * np.abs(f).sum(1)  # with Open3D's signs: 0.2 % of points
    assert same.mean() > 0.95


def test_the_truth_explains_more_matches_than_a_slid_pose():
    src, tgt, R = _terrain_crops(5)
    matches = descriptor_matches(src, tgt)
    slid = _truth(R).copy()
    slid[:3, 3] += R @ np.array([0.4, 0.0, 0.0])  # along the terrain
    truth_support, slid_support = matches.support(np.stack([_truth(R), slid]))
    assert truth_support > 2 * slid_support and truth_support >= 10


def test_ransac_draws_only_triples_whose_triangles_agree():
    src, tgt, _ = _terrain_crops(5)
    m = descriptor_matches(src, tgt)
    picks = m._consistent_triples(500, seed=3)
    assert len(picks) == 500 and (picks == m._consistent_triples(500, seed=3)).all()  # seeded
    sides = [np.linalg.norm(x[picks] - np.roll(x[picks], 1, axis=1), axis=2) for x in (m.source.numpy(), m.target.numpy())]
    assert (np.minimum(*sides) >= defaults.EDGE_SIMILARITY * np.maximum(*sides) - 1e-12).all()


def test_rank_with_support_keeps_the_best_fit_among_the_best_supported():
    """On crops overlapping by about half a pose slid along the terrain fits the overlap better than the
    truth (the trimmed score favours more overlap); the matches' support does not."""
    src, tgt, R = _terrain_crops(5)
    rotations, translations = np.stack([R, R, R]), np.array([[0.3] * 3, [0.9, 0.3, 0.3], [0.4, 0.3, 0.3]])
    assert rank(src, tgt, rotations, translations).best == 2  # slid by 0.1: the better fit
    assert rank(src, tgt, rotations, translations, support=np.array([50, 10, 40])).best == 0  # 40 < 0.9 · 50
    assert rank(src, tgt, rotations, translations, support=np.array([10, 50, 48])).best == 2  # 1 and 2 compete on fit
    assert rank(src, tgt, rotations, translations, support=np.zeros(3, dtype=int)).best == 2  # no support anywhere: fit alone


def test_verify_decides_by_the_proposals_support_once_widened():
    """The support is counted on the polished poses and, once widened, decides before the fit: a
    support that favours every pose but the truth makes ``verify`` keep a worse-fitting pose."""
    src, tgt, R = _terrain_crops(5)
    slid = _truth(R).copy()
    slid[:3, 3] += R @ np.array([0.6, 0.0, 0.0])  # too far for the polish to slide back
    proposed, counted = np.stack([slid, _truth(R)]), []

    def not_the_truth(T):
        counted.append(len(T))
        return np.where(np.linalg.norm(T[:, :3, 3] - 0.3, axis=1) < 0.05, 1, 100)

    by_fit = verify(src, tgt, np.eye(3)[None], propose=lambda s, t, n: Proposal(proposed))
    by_support = verify(src, tgt, np.eye(3)[None], propose=lambda s, t, n: Proposal(proposed, not_the_truth))
    assert by_fit.widened and by_fit.hypothesis == 2 and _err(by_fit.rotations[by_fit.best], R) < 1.0
    assert by_support.widened and by_support.hypothesis != 2 and counted == [3]  # the 1 + 2 polished poses


def test_dense_inputs_are_described_on_more_points_and_decided_by_support(monkeypatch):
    """FPFH: an input denser than its scored sample is matched on up to DESCRIPTOR_POINTS of each cloud, and
    the matches' support decides; at the scored density the poses alone are proposed. Learned descriptors
    match the scored samples (their training density), poses alone."""
    big, small = asymmetric_cloud(6000, seed=1), asymmetric_cloud(800, seed=2)
    assert len(described_on(Cloud(big, None), Sampling.FPS, 0).points) == defaults.DESCRIPTOR_POINTS
    assert len(described_on(Cloud(small, None), Sampling.FPS, 0).points) == 800
    seen = []
    monkeypatch.setattr(pipeline, "descriptor_proposal", lambda s, t, **kw: seen.append(("support", len(s), len(t))) or Proposal(np.zeros((0, 4, 4))))
    monkeypatch.setattr(pipeline, "descriptor_poses", lambda s, t, **kw: seen.append(("poses", len(s), len(t))) or np.zeros((0, 4, 4)))
    monkeypatch.setattr(defaults, "SEARCH_FIT", -1.0)  # always widen
    pipeline.register(big, big[::-1] + 1.0, model="init:tiny", points=256, descriptors="fpfh")
    pipeline.register(small, small[::-1] + 1.0, model="init:tiny", points=800, descriptors="fpfh")
    pipeline.register(big, big[::-1] + 1.0, model="init:tiny", points=256)  # auto: FPFH for untrained weights
    pipeline.register(big, big[::-1] + 1.0, model="init:tiny", points=256, descriptors="learned")
    trained = load_model("init:tiny")
    trained.trained = True  # as if trained: auto takes its own descriptors
    pipeline.register(big, big[::-1] + 1.0, model=trained, points=256)
    points = defaults.DESCRIPTOR_POINTS
    assert seen == [("support", points, points), ("poses", 800, 800), ("support", points, points), ("poses", 256, 256), ("poses", 256, 256)]


def test_descriptor_proposal_poses_are_descriptor_poses():
    src, tgt, _ = _terrain_crops(6)
    from equivreg.registration import descriptor_poses

    proposal = descriptor_proposal(src, tgt, seed=4)
    assert np.allclose(proposal.poses, descriptor_poses(src, tgt, seed=4)) and proposal.support(proposal.poses[:2]).shape == (2,)
