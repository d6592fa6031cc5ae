import numpy as np
import pytest

from equivreg import InputError, register
from equivreg.cloud import estimate_normals, point_spacing
from equivreg.registration import RegistrationOptions, defaults, rank, verification, verify
from equivreg.registration.judge import FEATURES, Judge, PairGeometry, pose_features, shipped_judge

from ..conftest import asymmetric_cloud, rotated
from .test_stages import _terrain_crops


def _egg(n: int, seed: int) -> np.ndarray:
    """A surface without symmetry (an ellipsoid stretched on one side): normals well defined everywhere."""
    d = np.random.default_rng(seed).normal(size=(n, 3))
    egg = d / np.linalg.norm(d, axis=1, keepdims=True) * [3.0, 2.0, 1.0]
    egg[:, 0] *= np.where(egg[:, 0] > 0, 2.0, 1.0)
    return egg


def _geometry(src: np.ndarray, tgt: np.ndarray) -> PairGeometry:
    return PairGeometry.of(src, tgt, estimate_normals(src), estimate_normals(tgt), point_spacing(tgt))


def test_pose_features_do_not_depend_on_where_the_pair_lies():
    """Turning and shifting the target (each pose and the target's normals with it) leaves every feature
    as it was; with its normals estimated again (Open3D's are not exactly equivariant), nearly so."""
    src = _egg(400, seed=1)
    tgt, R, t = rotated(_egg(400, seed=2), seed=3)
    G, shift = rotated(np.eye(3), seed=4)[1], np.array([2.0, -1.0, 0.5])
    poses_R, poses_t = np.stack([R, np.eye(3)]), np.stack([t, np.zeros(3)])
    n_s, n_t = estimate_normals(src), estimate_normals(tgt)
    plain = pose_features(PairGeometry.of(src, tgt, n_s, n_t, point_spacing(tgt)), poses_R, poses_t)
    turned = PairGeometry.of(src, tgt @ G.T + shift, n_s, n_t @ G.T, point_spacing(tgt))
    assert plain.shape == (2, len(FEATURES))
    assert np.allclose(plain, pose_features(turned, G @ poses_R, poses_t @ G.T + shift), atol=1e-9)
    again = pose_features(_geometry(src, tgt @ G.T + shift), G @ poses_R, poses_t @ G.T + shift)
    assert np.abs(plain - again).max() < 0.03


def test_a_right_pose_matches_more_points_than_a_wrong_one():
    src = _egg(400, seed=5)
    tgt, R, t = rotated(src, seed=6)
    right, wrong = pose_features(_geometry(src, tgt), np.stack([R, np.eye(3)]), np.stack([t, np.zeros(3)]))
    within = FEATURES.index("forward distance ≤ 1")
    assert right[within] == 1.0 and wrong[within] < 0.5


def test_judge_round_trips_and_rank_keeps_its_choice(tmp_path):
    rng = np.random.default_rng(0)
    width = 2 * len(FEATURES)
    judge = Judge(((rng.normal(size=(width, 4)), rng.normal(size=4)), (rng.normal(size=(4, 1)), np.zeros(1))),
                  np.zeros(width), np.ones(width))
    judge.save(tmp_path / "j.npz", recipe="test")
    again = Judge.load(tmp_path / "j.npz")
    x = rng.normal(size=(5, len(FEATURES)))
    assert np.allclose(judge.scores(x), again.scores(x)) and again.scores(x).shape == (5,)
    src = asymmetric_cloud(300, seed=7)
    rots = np.stack([np.eye(3)] * 3)
    over = 2.0
    prefer = np.array([0.0, over + 1.0, 1.0])
    assert rank(src, src, rots, np.zeros((3, 3)), prefer=prefer, prefer_by=over).best == 1  # not the first of three equal fits
    within = np.array([0.0, over, 0.5])  # preferred, but not by more than prefer_by: the fit's choice stays
    kept = rank(src, src, rots, np.zeros((3, 3)), prefer=within, prefer_by=over)
    assert kept.best == 0 and not kept.judged and kept.runner_up is None  # the three poses are one
    nan = rank(src, src, rots, np.zeros((3, 3)), prefer=np.array([0.0, np.nan, 1.0]))
    assert nan.best == 2 and nan.judged  # NaN counts as the worst score


def test_verify_asks_the_judge_only_when_the_fit_is_poor():
    """An exact copy fits: the judge is never consulted. A poor fit that widens lets it choose."""
    asked, avoid = [], []

    class Recording:  # prefers any pose but the one in ``avoid``
        def scores(self, features: np.ndarray) -> np.ndarray:
            asked.append(len(features))
            return -10.0 * np.isin(np.arange(len(features)), avoid)

    src = asymmetric_cloud(300, seed=8)
    tgt, R, _ = rotated(src, seed=9)
    kept = verify(src, tgt, np.stack([np.eye(3), R]), judge=Recording(), propose=lambda s, t, n: _no_proposals())
    assert not kept.widened and not asked and kept.best == 1
    crop_s, crop_t, turn = _terrain_crops(5)  # every frame rotation fits poorly
    starts = np.stack([np.eye(3), turn])
    fit = verify(crop_s, crop_t, starts, propose=lambda s, t, n: _no_proposals())
    avoid.append(fit.best)
    judged = verify(crop_s, crop_t, starts, judge=Recording(), propose=lambda s, t, n: _no_proposals())
    assert judged.widened and asked == [2] and judged.best == 1 - fit.best


def test_only_poses_fitting_within_judged_ratio_are_polished_further_and_judged(monkeypatch):
    """Before the judge, the poses fitting within ``JUDGED_RATIO`` of the best go on ``JUDGED_STEPS`` steps
    (the polish going on from step ``POLISH_STEPS``); the others do not compete."""
    asked, continued = [], []

    class Recording:
        def scores(self, features: np.ndarray) -> np.ndarray:
            asked.append(len(features))
            return np.arange(len(features), dtype=float)  # the last competing pose

    real = verification._polish
    monkeypatch.setattr(verification, "_polish", lambda s, t, rots, **kw: (kw.get("first_step") and continued.append(len(rots)))
                        or real(s, t, rots, **kw))
    crop_s, crop_t, turn = _terrain_crops(5)  # every frame rotation fits poorly
    starts = np.stack([np.eye(3), turn])
    fit = verify(crop_s, crop_t, starts, propose=lambda s, t, n: _no_proposals())
    monkeypatch.setattr(defaults, "JUDGED_RATIO", 1.0)  # the best fit alone goes on
    alone = verify(crop_s, crop_t, starts, judge=Recording(), propose=lambda s, t, n: _no_proposals())
    assert asked == [1] and continued == [1] and alone.best == fit.best and np.isinf(alone.scores[1 - fit.best])
    monkeypatch.setattr(defaults, "JUDGED_RATIO", np.inf)
    both = verify(crop_s, crop_t, starts, judge=Recording(), propose=lambda s, t, n: _no_proposals())
    assert asked == [1, 2] and continued == [1, 2] and both.best == 1


def _no_proposals():
    from equivreg.registration import Proposal

    return Proposal(np.zeros((0, 4, 4)))


def test_the_shipped_judge_loads_and_judging_is_checked():
    judge = shipped_judge()
    assert judge.mean.shape == (2 * len(FEATURES),)
    assert RegistrationOptions(judging="fit").judging.value == "fit"
    with pytest.raises(InputError, match="judging"):
        RegistrationOptions(judging="vote")


def test_judging_fit_is_the_plain_fit_where_the_fit_is_good():
    src = asymmetric_cloud(400, seed=10)
    tgt, R, t = rotated(src, seed=11)
    learned, fit = register(src, tgt, model="init:tiny"), register(src, tgt, model="init:tiny", judging="fit")
    assert np.allclose(learned.transformation, fit.transformation)


def test_a_poor_fit_is_judged_and_the_result_says_so(monkeypatch):
    """The judge is asked where the fit is poor and no proposals' support judges; ``judged`` says where its
    choice replaced the best fit's (here forced: any lead replaces it)."""
    src, tgt, _ = _terrain_crops(5)
    monkeypatch.setattr(defaults, "JUDGE_OVERRIDE", -np.inf)
    dense = register(src, tgt, model="init:tiny")  # ~2000 points: the proposals' support judges, not the judge
    assert dense.diagnostics.searched and not dense.diagnostics.judged
    src, tgt = src[::3], tgt[::3]
    learned, fit = register(src, tgt, model="init:tiny"), register(src, tgt, model="init:tiny", judging="fit")
    assert learned.diagnostics.searched and learned.diagnostics.judged and learned.to_dict()["judged"] is True
    assert fit.diagnostics.searched and not fit.diagnostics.judged
    exact = register(src, src, model="init:tiny")
    assert not exact.diagnostics.searched and not exact.diagnostics.judged


def test_a_judged_result_is_ambiguous_by_the_judges_margin():
    """``verify``'s runner-up of a judged pair is the distinct pose the judge scores highest, with its
    margin; a result is ambiguous where that margin is below ``JUDGE_MARGIN``, whatever the fit ratio."""
    import dataclasses

    from equivreg.registration import RunnerUp

    class Ranked:  # scores each pose by its index: the last one is kept, the one before is the runner-up
        def scores(self, features: np.ndarray) -> np.ndarray:
            return 10.0 * np.arange(len(features))

    src, tgt, turn = _terrain_crops(5)
    starts = np.stack([np.eye(3), turn, turn @ rotated(np.eye(3), seed=12)[1]])
    v = verify(src, tgt, starts, judge=Ranked(), propose=lambda s, t, n: _no_proposals())
    assert v.judged and v.best == 2 and len(v.runner_up) == 3 and v.runner_up[2] > 0.0
    res = register(src, src, model="init:tiny")
    for margin, ambiguous in ((defaults.JUDGE_MARGIN / 2, True), (2 * defaults.JUDGE_MARGIN, False)):
        judged = dataclasses.replace(res, diagnostics=dataclasses.replace(res.diagnostics, runner_up=RunnerUp(0.1, 90.0, margin)))
        assert judged.ambiguous is ambiguous and judged.to_dict()["runner_up"]["judge_margin"] == margin
