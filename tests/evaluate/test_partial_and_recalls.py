"""The partial-overlap suite, the asymmetric option, the Chamfer recall and 3DMatch's registration recall."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from equivreg.data.occnet import ShapeRecord
from equivreg.data.perturb import aligned_pair, clipped_noise, fragment_pair, partial_pair
from equivreg.data.scans import FragmentPair
from equivreg.errors import InputError
from equivreg.evaluate import benchmark, make_cases
from equivreg.evaluate.metrics import registration_recall, summarize_registration, transformation_rmse
from equivreg.evaluate.report import format_suite


def sphere(n, seed=0):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def lumpy(n, seed=0):
    """An asymmetric closed surface: an ellipsoid, bent."""
    p = sphere(n, seed) * [1.0, 0.6, 0.35]
    p[:, 0] += 0.5 * p[:, 1] ** 2
    return p


def homogeneous(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_clipped_noise_is_clipped_per_coordinate():
    p = np.zeros((4000, 3))
    jitter = clipped_noise(0.01, 0.05)(p, np.random.default_rng(0))
    assert np.std(jitter) == pytest.approx(0.01, rel=0.05) and np.abs(jitter).max() <= 0.05
    assert np.abs(clipped_noise(1.0, 0.05)(p, np.random.default_rng(0))).max() == pytest.approx(0.05)
    with pytest.raises(InputError):
        clipped_noise(0.01, -1.0)


def test_partial_pair_crops_independent_samples_by_their_own_planes():
    s = lumpy(6000)
    pair = partial_pair(s, np.random.default_rng(2), 180.0, sigma=0.0)
    back = (pair.target - pair.translation) @ pair.rotation  # the target in the source frame
    assert len(pair.source) == len(pair.target) == 717  # 70 % of 1024
    tree = cKDTree(s)
    assert tree.query(pair.source)[0].max() < 1e-9 and tree.query(back)[0].max() < 1e-9  # samples of the surface
    assert cKDTree(pair.source).query(back)[0].min() > 1e-9  # disjoint: independent samples
    # each crop moves its cloud's centroid away from its own plane: two planes, two directions
    shifts = [c.mean(axis=0) - s.mean(axis=0) for c in (pair.source, back)]
    cos = shifts[0] @ shifts[1] / np.linalg.norm(shifts[0]) / np.linalg.norm(shifts[1])
    assert cos < np.cos(np.radians(10))


def test_modelnet_partial_cases_are_70_percent_crops_of_independent_samples(shared_data):
    cases, label = make_cases("modelnet-partial", (90.0,), limit=3, seed=1)
    assert len(cases) == 3 and "ModelNet40" in label
    for c in cases:
        p = c.pair
        back = (p.target - p.translation) @ p.rotation
        assert len(p.source) == len(p.target) == 717 and c.condition == "partial"
        assert np.degrees(np.arccos((np.trace(p.rotation) - 1) / 2)) <= 90.0 + 1e-9 and np.linalg.norm(p.translation) > 0
        clean = cKDTree(c.clean_source)  # the full clean surface in the source frame
        assert len(c.clean_source) == benchmark._CHAMFER_POINTS
        assert np.median(clean.query(p.source)[0]) < 0.05 and np.median(clean.query(back)[0]) < 0.05  # noisy samples of it
        # own crops: a good share of each cloud lies where the other was cut away
        far = cKDTree(p.source).query(back)[0] > 0.1
        assert far.mean() > 0.05


class _Shapes:
    """A stand-in dataset: one lumpy shape per class name."""

    def __init__(self, categories):
        self.categories = categories

    def __len__(self):
        return len(self.categories)

    def __getitem__(self, i):
        return ShapeRecord(f"s{i}", lumpy(3000, seed=i), category=self.categories[i])


def test_asymmetric_drops_geotransformers_symmetric_classes(monkeypatch):
    classes = ["airplane", "bottle", "bowl", "chair", "vase", "lamp", "sofa", "tent"]
    monkeypatch.setattr(benchmark, "_shape_dataset", lambda dataset: (_Shapes(classes), "fake"))
    every, _ = make_cases("modelnet-noise", (60.0,))
    cases, label = make_cases("modelnet-noise", (60.0,), asymmetric=True)
    assert {c.category for c in every} == set(classes)
    assert [c.category for c in cases] == ["airplane", "chair", "sofa"]
    assert "symmetric classes dropped" in label and "3 shapes left" in label
    assert len(make_cases("modelnet-noise", (60.0,), asymmetric=True, limit=2)[0]) == 2
    with pytest.raises(InputError, match="ModelNet suites only"):
        make_cases("7scenes-resample", (60.0,), asymmetric=True)


def _case(points, seed, shape_rng=0):
    pair = benchmark._shift(partial_pair(points, np.random.default_rng(seed), 180.0, sigma=0.0, keep=1.0), np.random.default_rng(shape_rng))
    return benchmark.Case(pair, 180.0, None, points[:2048], "partial")


def test_chamfer_recall_forgives_symmetric_equivalents_only():
    def scores(points, turn_deg):
        case = _case(points, seed=3)
        p = case.pair
        D = Rotation.from_rotvec(np.radians(turn_deg) * np.array([0.0, 0.6, 0.8])).as_matrix()
        T = homogeneous(p.rotation @ D, p.translation)  # the truth after turning the shape about its centre (the origin)
        truth = homogeneous(p.rotation, p.translation)
        return benchmark._evaluate([case, case], [T, truth], np.random.default_rng(0))

    turned_sphere, exact = scores(sphere(4000), 90.0)
    assert turned_sphere["rot"] == pytest.approx(90.0) and turned_sphere["chamfer_ok"] and exact["chamfer_ok"]
    assert not scores(lumpy(4000), 90.0)[0]["chamfer_ok"] and not scores(lumpy(4000), 20.0)[0]["chamfer_ok"]
    assert scores(lumpy(4000), 3.0)[0]["chamfer_ok"]


def _gauss_newton_information(points):
    """``Σ_p Jᵀ J`` of the residual ``t + ω × p`` in ``(t, ω)``: the layout of 3DMatch's ``gt.info``."""
    info = np.zeros((6, 6))
    for p in points:
        J = np.hstack([np.eye(3), -np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])])
        info += J.T @ J
    return info


def test_transformation_rmse_follows_the_toolbox():
    pts = np.random.default_rng(0).normal(size=(200, 3)) + [0, 0, 2]
    info = _gauss_newton_information(pts)
    assert info[0, 0] == pytest.approx(200.0)
    t = np.array([0.03, -0.04, 0.12])
    assert transformation_rmse(homogeneous(np.eye(3), t), info) == pytest.approx(0.13)  # a translation: exact
    assert transformation_rmse(np.eye(4), info) == 0.0
    R = Rotation.from_rotvec([0.0, 0.02, 0.0]).as_matrix()
    exact = np.sqrt(((pts @ R.T - pts) ** 2).sum(axis=1).mean())
    # the toolbox's ξ holds q_xyz ≈ ω / 2 against Σ's ω: a rotation counts half its RMSE
    assert transformation_rmse(homogeneous(R, np.zeros(3)), info) == pytest.approx(exact / 2, rel=0.02)


def test_registration_recall_per_scene_on_non_consecutive_pairs():
    right = [True, False, True, False, True]
    scenes = ["a", "a", "a", "b", "b"]
    fragments = [(0, 2), (1, 5), (3, 4), (0, 7), (2, 3)]  # (3, 4) and (2, 3) are consecutive: not counted
    assert registration_recall(right, scenes, fragments) == pytest.approx((1 / 2 + 0 / 1) / 2)
    assert registration_recall([True], ["a"], [(4, 5)]) is None
    rec = summarize_registration([0.1, 0.3], [3.0, 3.0], [0.1, 0.35], ["a", "a"], [(0, 5), (0, 9)])
    assert rec == {"registration_recall": 0.5, "recall_re15_te30": 0.5, "median_te_m": pytest.approx(0.225), "rmse": [0.1, 0.3]}


class _Scene:
    """Two synthetic fragments in their own frames: ``i`` a patch of a surface, ``j`` another patch seen
    from a camera moved by ``transform`` (which maps ``j`` into ``i``)."""

    def __init__(self, transform):
        world = lumpy(6000, seed=4) * 2.0
        self.points = {0: world[world[:, 0] < 0.5], 2: (world[world[:, 0] > -0.5] - transform[:3, 3]) @ transform[:3, :3]}

    def fragment(self, k):
        return self.points[k]


def test_3dmatch_metrics_are_in_the_fragments_frames():
    T_gt = homogeneous(Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix(), np.array([0.4, 1.0, -0.2]))
    scene = _Scene(T_gt)
    gt = FragmentPair(0, 2, T_gt, n=3, information=np.diag([500.0, 500, 500, 1, 1, 1]))
    pair = fragment_pair(scene, gt, np.random.default_rng(5), max_angle_deg=180.0)
    same = aligned_pair(gt.apply(scene.fragment(2)), scene.fragment(0), np.random.default_rng(5), max_angle_deg=180.0)
    assert np.array_equal(pair.source, same.source) and np.array_equal(pair.target, same.target)  # the suite's pairs, unchanged
    M = pair.meta["source_from_fragment"]
    assert cKDTree(scene.fragment(2) @ M[:3, :3].T + M[:3, 3]).query(pair.source)[0].max() < 1e-9
    case = benchmark.Case(benchmark._shift(pair, np.random.default_rng(6)), 180.0, "scene", pair.source, "3dmatch")
    p = case.pair
    truth = homogeneous(p.rotation, p.translation)
    delta = np.array([0.0, 0.3, -0.4])
    off = homogeneous(p.rotation, p.translation + delta)  # right rotation, target off by 0.5 m
    origin = M[:3, 3]  # fragment j's origin in the source frame
    D = Rotation.from_rotvec([0.0, 0.0, np.radians(20)]).as_matrix()
    about_origin = truth @ homogeneous(D, origin - D @ origin)  # turned about fragment j's origin: no translation error
    exact, shifted, turned = benchmark._evaluate([case] * 3, [truth, off, about_origin], np.random.default_rng(0))
    assert exact["rmse"] == pytest.approx(0.0, abs=1e-9) and exact["te"] == pytest.approx(0.0, abs=1e-9)
    assert shifted["rmse"] == pytest.approx(0.5) and shifted["te"] == pytest.approx(0.5)
    assert turned["te"] == pytest.approx(0.0, abs=1e-9) and turned["rot"] == pytest.approx(20.0)
    assert np.allclose(T_gt @ benchmark.fragment_error(case, truth), T_gt)  # the estimate, back in fragment frames
    rec = benchmark._record([case] * 3, [exact, shifted, turned], [0, 1, 2])
    assert rec["registration_recall"] == pytest.approx(2 / 3) and rec["recall_re15_te30"] == pytest.approx(1 / 3)
    table = format_suite({"suite": "3dmatch", "dataset": "synthetic", "per_class": {},
                          "results": [{"method": "m", "max_angle": 180.0, "condition": "3dmatch", **rec, "seconds_per_pair": 0.1}]})
    assert "| registration recall | RE<15° & TE<30cm | median RMSE (m) |" in table and "| m | 0.67 |" in table
