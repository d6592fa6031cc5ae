import json

import numpy as np
import pytest
import torch

import equivreg
from equivreg import InputError, RegistrationResult, register, register_many
from equivreg.cloud import principal_frames
from equivreg.data import procedural_points
from equivreg.demo import DEMO_ANGLES
from equivreg.geometry import matrix_to_quaternion, random_rotation, rotation_error_deg
from equivreg.registration import frames_spun

from ..conftest import asymmetric_cloud

TINY = "init:tiny"


def rotated_copy(pts, max_angle, seed):
    R = random_rotation(1, float(max_angle), generator=torch.Generator().manual_seed(seed))[0].numpy()
    rng = np.random.default_rng(seed)
    t = rng.uniform(-2, 2, size=3)
    return (pts @ R.T + t)[rng.permutation(len(pts))], R, t


def err_deg(R_est, R):
    return float(rotation_error_deg(torch.as_tensor(R_est), torch.as_tensor(R)))


def test_rotated_copies_register_exactly_at_every_angle():
    """The untrained, seeded encoder: mean error <= 0.001° at every max angle, translations to 1e-4."""
    shapes = [procedural_points(f, seed=s, n=1024) for s, f in enumerate(["blob", "superellipsoid", "rounded-box"])]
    pairs, truth = [], []
    for angle in DEMO_ANGLES:
        for i, P in enumerate(shapes):
            Q, R, t = rotated_copy(P, angle, seed=100 * angle + i)
            pairs.append((P, Q))
            truth.append((angle, R, t))
    results = register_many(pairs, model="init:small")
    for angle in DEMO_ANGLES:
        errs = [err_deg(r.rotation, R) for r, (a, R, _) in zip(results, truth) if a == angle]
        assert np.mean(errs) <= 1e-3, (angle, errs)
    assert max(np.abs(r.translation - t).max() for r, (_, _, t) in zip(results, truth)) <= 1e-4


def test_float32_encoder_is_accurate_for_rotated_copies():
    P = procedural_points("blob", seed=4, n=1024)
    Q, R, _ = rotated_copy(P, 180, seed=5)
    assert err_deg(register(P, Q, model=TINY, precision="float32").rotation, R) < 0.01


def test_subsampling_keeps_rotated_copies_exact():
    P = asymmetric_cloud(3000, seed=1)
    Q, R, t = rotated_copy(P, 180, seed=2)
    res = register(P, Q, model=TINY, points=512)
    assert res.diagnostics.points == (512, 512)
    assert err_deg(res.rotation, R) < 1e-6
    assert np.abs(res.translation - t).max() < 1e-9  # centroids of every point, not of the subsample
    # random subsets differ, so do their features (the principal axes, of every point, would not)
    rand = register(P, Q, model=TINY, points=512, sampling="random", align="features", refine="none")
    assert err_deg(rand.rotation, R) > 1e-3


def test_fit_of_a_dense_pair_is_measured_on_its_dense_samples():
    """Inputs denser than the scored 1024 points: fitness and inlier RMSE on their DESCRIPTOR_POINTS
    farthest-point samples (an even spacing), not on the scored sample."""
    from equivreg.cloud import point_spacing
    from equivreg.registration import defaults
    from equivreg.registration.encode import described_on
    from equivreg.registration.inputs import Cloud
    from equivreg.registration.options import Sampling

    P = asymmetric_cloud(6000, seed=3)
    Q, R, _ = rotated_copy(P, 90, seed=4)
    res = register(P, Q, model=TINY, points=256, features="always")
    dense = described_on(Cloud(Q, None), Sampling.FPS, 0).points
    assert len(dense) == defaults.DESCRIPTOR_POINTS
    assert res.inlier_threshold == pytest.approx(defaults.INLIER_THRESHOLD * point_spacing(dense))
    small = register(P[:500], Q[:500], model=TINY, points=256)  # all of a smaller cloud
    assert small.inlier_threshold == pytest.approx(defaults.INLIER_THRESHOLD * point_spacing(Q[:500]))


def test_a_dense_inputs_scored_sample_is_the_start_of_its_descriptor_sample():
    """An input of more than DESCRIPTOR_POINTS is farthest-point sampled once: its scored points are the
    first of its descriptor sample — where both pick from every point, plain FPS of that count."""
    from equivreg.cloud import farthest_point_sample
    from equivreg.registration import RegistrationOptions, defaults
    from equivreg.registration.encode import described_on, sample
    from equivreg.registration.inputs import Cloud
    from equivreg.registration.options import Sampling

    for size in (6000, 2 * defaults.DESCRIPTOR_POOL + 1000):  # every point / every second one pooled
        P = asymmetric_cloud(size, seed=5)
        got = sample([Cloud(P)], [(0, 0)], [("s", "t")], RegistrationOptions(points=1024), np.random.default_rng(0))
        dense = described_on(Cloud(P), Sampling.FPS, 0).points
        assert np.array_equal(got.described[0].points, dense) and len(dense) == defaults.DESCRIPTOR_POINTS
        assert np.array_equal(got.verified_on[0].points, dense[:1024])
        assert np.array_equal(dense[:1024], farthest_point_sample(P, 1024)) == (size < 2 * defaults.DESCRIPTOR_POOL)
    few = sample([Cloud(P[:3000])], [(0, 0)], [("s", "t")], RegistrationOptions(points=1024), np.random.default_rng(0))
    assert few.described == {} and np.array_equal(few.verified_on[0].points, farthest_point_sample(P[:3000], 1024))


def test_result_object():
    P = asymmetric_cloud(400)
    Q, R, t = rotated_copy(P, 120, seed=3)
    res = register(P, Q, model=TINY)
    assert isinstance(res, RegistrationResult)
    assert res.transformation.shape == (4, 4) and np.allclose(res.transformation[3], [0, 0, 0, 1])
    assert np.allclose(res.apply(P), P @ R.T + t, atol=1e-6)
    assert np.allclose(res.quaternion, matrix_to_quaternion(torch.from_numpy(R)).numpy(), atol=1e-6)
    assert res.angle_deg == pytest.approx(err_deg(R, np.eye(3)), abs=1e-5)
    d = res.to_dict()
    assert set(d) >= {"source", "target", "transformation", "rotation", "translation", "quaternion", "fitness", "inlier_rmse", "seconds"}
    assert d["source"] == "source" and d["target"] == "target" and np.allclose(d["transformation"], res.transformation)
    assert res.seconds > 0 and res.fitness == 1.0 and res.inlier_rmse < 1e-6 and res.inlier_threshold > 0  # a rotated copy overlaps whole
    # well-defined principal frames: the features are not computed, and the result says so
    assert not res.diagnostics.encoded and res.feature_conditioning is None and res.residual is None and res.singular_values is None
    assert d["encoded"] is False and d["singular_values"] is None and json.loads(json.dumps(d))["residual"] is None
    always = register(P, Q, model=TINY, features="always")
    assert always.diagnostics.encoded and 0.0 < always.feature_conditioning <= 1.0 and always.residual < 1e-8
    assert always.to_dict()["encoded"] is True and len(always.to_dict()["singular_values"]) == 3
    assert err_deg(always.rotation, R) < 1e-6


def test_features_computed_for_the_pairs_whose_frames_are_spun():
    """Features auto: the encoder runs for the pairs that need it (spun frames; align features / axes),
    and a pair's answer does not depend on which other pairs were encoded with it."""
    P, round_ = asymmetric_cloud(300, seed=1), np.random.default_rng(2).normal(size=(300, 3)) * [1.0, 1.0, 0.4]
    round_[:, 0] += 0.5 * round_[:, 2] ** 2  # two near-equal variances, no symmetry
    assert frames_spun(principal_frames(round_)[0], principal_frames(round_)[0]) and not frames_spun(principal_frames(P)[0], principal_frames(P)[0])
    Q, R, _ = rotated_copy(P, 150, seed=5)
    Q2, R2, _ = rotated_copy(round_, 150, seed=6)
    batch = register_many([(P, Q), (round_, Q2)], model=TINY)
    assert [r.diagnostics.encoded for r in batch] == [False, True]
    assert err_deg(batch[0].rotation, R) < 1e-6 and err_deg(batch[1].rotation, R2) < 1e-6
    assert np.allclose(batch[1].rotation, register(round_, Q2, model=TINY).rotation, atol=1e-12)
    for align in ("features", "axes"):
        assert register(P, Q, model=TINY, align=align, refine="none").diagnostics.encoded
    with pytest.raises(InputError, match="features must be one of"):
        register(P, Q, model=TINY, features="never")


def test_accepts_numpy_torch_open3d_and_paths(tmp_path):
    import open3d as o3d

    P = asymmetric_cloud(300)
    Q, R, _ = rotated_copy(P, 90, seed=4)
    np.save(tmp_path / "p.npy", P)
    variants = [
        (P, Q),
        (torch.from_numpy(P).float(), torch.from_numpy(Q)),
        (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P)), Q),
        (tmp_path / "p.npy", Q),
        (str(tmp_path / "p.npy"), Q.tolist()),
    ]
    for src, tgt in variants:
        assert err_deg(register(src, tgt, model=TINY).rotation, R) < 1e-4
    assert register(tmp_path / "p.npy", Q, model=TINY).source == str(tmp_path / "p.npy")


def test_batched_equals_one_by_one_and_keeps_order():
    P1, P2 = asymmetric_cloud(300, seed=1), asymmetric_cloud(250, seed=2)
    Q1, R1, _ = rotated_copy(P1, 60, seed=5)
    Q2, R2, _ = rotated_copy(P2, 170, seed=6)
    batch = register_many([(P1, Q1), (P2, Q2), (P1, Q1)], model=TINY, batch_size=2)
    assert len(batch) == 3
    for res, R, single in zip(batch, [R1, R2, R1], [register(P1, Q1, model=TINY), register(P2, Q2, model=TINY), None]):
        assert err_deg(res.rotation, R) < 1e-6
        if single is not None:
            assert np.allclose(res.rotation, single.rotation, atol=1e-10)
    assert batch[0].source == "source #0" and batch[1].target == "target #1"
    assert register_many([], model=TINY) == []


def test_symmetric_shapes_get_low_feature_conditioning():
    # 64-fold rotational symmetry about z: equivariant features must lie on the axis (rank 1)
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    prism = np.concatenate([ring * r + [0, 0, z] for r, z in [(1.0, -0.5), (0.7, 0.0), (0.4, 0.6)]])
    Q, _, _ = rotated_copy(prism, 180, seed=7)
    symmetric = register(prism, Q, model=TINY, points=None)
    P = asymmetric_cloud(192)
    asym = register(P, rotated_copy(P, 180, seed=8)[0], model=TINY, features="always")
    assert symmetric.feature_conditioning < 1e-3 < 0.05 < asym.feature_conditioning


@pytest.mark.parametrize(
    "cloud,match",
    [
        (np.zeros((100, 2)), r"expected points of shape \[N, 3\]"),
        (np.zeros((4, 100, 3)), r"expected points of shape \[N, 3\]"),
        (np.r_[asymmetric_cloud(50), [[np.nan, 0, 0]]], "1 of 51 points contain NaN or Inf"),
        (np.r_[asymmetric_cloud(50), [[np.inf, 0, 0]]], "NaN or Inf"),
        (asymmetric_cloud(20), "20 points; the encoder needs at least 21"),
        (np.outer(np.arange(50.0), [1, 2, 3]), "collinear"),
        (np.ones((50, 3)), "coincide"),
        ("not-a-file.ply", "no such file"),
        (object(), "cannot use a object as a point cloud"),
    ],
)
def test_bad_input_raises_input_error(cloud, match):
    with pytest.raises(InputError, match=match):
        register(cloud, asymmetric_cloud(100), model=TINY)


def test_bad_options():
    P = asymmetric_cloud(100)
    with pytest.raises(InputError, match="sampling"):
        register(P, P, model=TINY, sampling="grid", points=50)
    with pytest.raises(InputError, match="precision"):
        register(P, P, model=TINY, precision="float16")
    for kwargs, match in [
        ({"points": 0}, "points must be an integer >= 1"),
        ({"points": 5}, "points must be at least 21"),
        ({"batch_size": 0}, "batch_size must be an integer >= 1"),
        ({"seed": -1}, "seed must be an integer >= 0"),
        ({"votes": 1.5}, "votes must be an integer >= 1"),
        ({"device": "cuda:0"} if not torch.cuda.is_available() else {"device": "nonsense"}, "device"),
        ({"device": "nonsense"}, "is not a torch device"),
    ]:
        with pytest.raises(InputError, match=match):
            register(P, P, model=TINY, **kwargs)


@pytest.mark.parametrize(
    "pairs,match",
    [
        ("a.ply", "pairs must be a list of"),
        (np.zeros((2, 10, 3)), "pairs must be a list of"),
        ([asymmetric_cloud(50)], r"pairs\[0\] must be a \(source, target\) tuple"),
        ([("a.ply",)], r"pairs\[0\] must be a \(source, target\) tuple"),
    ],
)
def test_register_many_misuse_is_an_input_error(pairs, match):
    with pytest.raises(InputError, match=match):
        register_many(pairs, model=TINY)
    with pytest.raises(InputError, match="one .source, target. label per pair"):
        register_many([(asymmetric_cloud(50), asymmetric_cloud(50))], model=TINY, names=[])


def test_views_with_any_strides_and_integer_arrays_are_accepted():
    P = asymmetric_cloud(200)
    Q, R, _ = rotated_copy(P, 90, seed=3)
    res = register(P[::-1], Q[:, ::1], model=TINY)
    assert err_deg(res.rotation, R) < 1e-3
    with pytest.raises(InputError, match="complex"):
        register(P.astype(complex), Q, model=TINY)
    with pytest.raises(InputError, match=r"transposed"):
        register(P.T, Q, model=TINY)


def test_georeferenced_clouds_register():
    """Survey and LiDAR data: metres of extent at offsets of 1e6-1e7 (the rank check must not call them coincident)."""
    P = asymmetric_cloud(400, seed=5) * 10.0
    Q, R, t = rotated_copy(P, 180, seed=6)
    offset = np.array([5e6, 4e6, 300.0])
    res = register(P + offset, Q + offset, model=TINY)
    assert err_deg(res.rotation, R) < 1e-3
    assert np.abs(res.apply(P + offset) - (P @ R.T + t + offset)).max() < 1e-3


def test_coordinates_too_large_to_square_are_refused():
    with pytest.raises(InputError, match="rescale"):
        register(asymmetric_cloud(100) * 1e300, asymmetric_cloud(100), model=TINY)


def test_clouds_too_large_to_encode_whole_are_refused(monkeypatch):
    from equivreg.registration import defaults

    monkeypatch.setattr(defaults, "MAX_ENCODED_POINTS", 150)
    P = asymmetric_cloud(200)
    with pytest.raises(InputError, match="200 points to encode whole"):
        register(P, P, model=TINY, points=None)
    assert register(P, P, model=TINY, points=100).diagnostics.points == (100, 100)


def test_public_api_surface():
    for name in equivreg.__all__:
        assert hasattr(equivreg, name)


def test_votes_average_subset_features():
    P = procedural_points("mug", seed=2, n=3000)
    Q, R, _ = rotated_copy(P, 180, seed=3)
    one = register(P, Q, model=TINY, points=256, features="always")
    assert err_deg(one.rotation, R) < 1e-6 and one.diagnostics.votes == (1, 1)
    many = register(P, Q, model=TINY, points=256, votes=4, align="features")
    again = register(P, Q, model=TINY, points=256, votes=4, align="features")
    assert many.diagnostics.votes == (4, 4) and np.array_equal(many.rotation, again.rotation)  # seeded
    assert not np.allclose(many.rotation, one.rotation)  # other subsets entered the average
    small = register(P[:200], Q[:200], model=TINY, points=256, votes=4)  # nothing to subsample: one vote
    assert small.diagnostics.votes == (1, 1)
    with pytest.raises(InputError, match="votes"):
        register(P, Q, model=TINY, votes=0)


def test_match_points_samples_both_clouds_to_one_count():
    P = procedural_points("box-stack", seed=4, n=1024)
    Q, R, _ = rotated_copy(P, 120, seed=5)
    sparse = Q[np.random.default_rng(0).permutation(len(Q))[:300]]
    matched = register_many([(P, sparse), (P, Q)], model=TINY, points=512)
    assert matched[0].diagnostics.points == (300, 300)  # the denser cloud is sampled to the sparser's count
    assert matched[1].diagnostics.points == (512, 512)
    assert err_deg(matched[1].rotation, R) < 1e-6  # rotated copies stay exact
    plain = register(P, sparse, model=TINY, points=512, match_points=False)
    assert plain.diagnostics.points == (512, 300)


def test_verification_sees_the_denser_cloud_at_its_own_count(monkeypatch):
    """The encoder sees both clouds at the sparser one's count; the verification of the hypotheses
    sees each at up to ``points`` points (the denser keeps its resolution)."""
    from equivreg.registration import pipeline

    sizes, verify = [], pipeline.verify

    def spy(source, target, rotations, **kwargs):
        sizes.append((len(source), len(target)))
        return verify(source, target, rotations, **kwargs)

    monkeypatch.setattr(pipeline, "verify", spy)
    P = procedural_points("box-stack", seed=4, n=1024)
    Q, R, _ = rotated_copy(P, 120, seed=5)
    sparse = Q[np.random.default_rng(0).permutation(len(Q))[:300]]
    results = register_many([(P, sparse), (P, Q)], model=TINY, points=512)
    assert [r.diagnostics.points for r in results] == [(300, 300), (512, 512)]
    assert sorted(sizes) == [(512, 300), (512, 512)]  # pairs are verified in threads: any order
    assert err_deg(results[1].rotation, R) < 1e-6 and err_deg(results[0].rotation, R) < 2.0
    sizes.clear()  # alone, the denser cloud's 512 points are sampled for the verification only
    alone = register(P, sparse, model=TINY, points=512)
    assert sizes == [(512, 300)] and np.allclose(alone.rotation, results[0].rotation, atol=1e-9)


def test_reliable_needs_an_unambiguous_tight_fit_with_overlap():
    import dataclasses

    from equivreg.registration import RunnerUp, defaults

    P = asymmetric_cloud(400)
    res = register(P, rotated_copy(P, 120, seed=3)[0], model=TINY)
    assert res.reliable and res.to_dict()["reliable"] is True
    little = dataclasses.replace(res, fitness=0.9 * defaults.RELIABLE_FITNESS)
    loose = dataclasses.replace(res, inlier_rmse=1.1 * defaults.RELIABLE_RMSE * res.inlier_threshold)
    runner = RunnerUp(fit_ratio=defaults.AMBIGUOUS_RATIO, angle_deg=90.0)  # (here none: every other pose was pruned)
    ambiguous = dataclasses.replace(res, diagnostics=dataclasses.replace(res.diagnostics, runner_up=runner))
    assert not little.reliable and not loose.reliable and ambiguous.ambiguous and not ambiguous.reliable


def test_an_icp_fit_on_dense_samples_is_judged_by_the_surface_limit():
    """With ICP on every point and the fit measured on denser samples than the scored ones, a tighter
    RMSE limit applies (RELIABLE_RMSE_SURFACE); on the scored sample, or without ICP, RELIABLE_RMSE."""
    import dataclasses

    from equivreg.registration import defaults

    P = asymmetric_cloud(6000, seed=5)
    Q, _, _ = rotated_copy(P, 60, seed=6)
    icp = register(P, Q, model=TINY, points=256, refine="icp")
    polished = register(P, Q, model=TINY, points=256, refine="none")
    assert icp.diagnostics.fit_points == (defaults.DESCRIPTOR_POINTS,) * 2 and icp.diagnostics.surface_fit
    assert not polished.diagnostics.surface_fit and icp.to_dict()["fit_points"] == [defaults.DESCRIPTOR_POINTS] * 2
    between = 0.5 * (defaults.RELIABLE_RMSE_SURFACE + defaults.RELIABLE_RMSE)
    loose = [dataclasses.replace(r, inlier_rmse=between * r.inlier_threshold) for r in (icp, polished)]
    assert icp.reliable and not loose[0].reliable and loose[1].reliable


def test_the_default_finishes_dense_inputs_by_icp_on_every_point():
    """Where both inputs have more than FINISH_POINTS, the default refines the kept pose by ICP on every
    point: on dense independent noisy samples closer to the truth than the same pipeline on 1024 of
    their points (where nothing is finished), and judged by the surface limit."""
    from equivreg.registration import defaults

    rot, shift, flags = [], [], []
    for seed in range(3):
        A, B = np.split(procedural_points("superellipsoid", seed=seed, n=12_000), 2)  # two independent samples
        rng = np.random.default_rng(seed)
        P, Q = (X + rng.normal(scale=0.005, size=X.shape) for X in (A, B))
        Q, R, t = rotated_copy(Q, 180, seed=seed)
        dense, sparse = (register(S, T, model=TINY) for S, T in ((P, Q), (P[:1024], Q[:1024])))
        rot.append([err_deg(r.rotation, R) for r in (dense, sparse)])
        shift.append([np.abs(r.translation - t).max() for r in (dense, sparse)])
        flags.append([r.diagnostics.icp_on_every_point for r in (dense, sparse)] + [dense.diagnostics.surface_fit])
    assert len(P) > defaults.FINISH_POINTS >= 1024 and flags == [[True, False, True]] * 3
    assert np.mean(rot, axis=0)[0] < np.mean(rot, axis=0)[1] and np.max(shift, axis=0)[0] < np.max(shift, axis=0)[1], (rot, shift)
    assert dense.to_dict()["icp_on_every_point"] is True


def test_refine_icp_refines_fewer_poses_of_dense_inputs(monkeypatch):
    """``refine="icp"`` refines ICP_POSES distinct polished poses, DENSE_ICP_POSES where both inputs have
    more than FINISH_POINTS (scans given whole)."""
    from equivreg.registration import defaults, pipeline

    counts = []
    real = pipeline.refine_icp
    monkeypatch.setattr(pipeline, "refine_icp", lambda s, t, T, **kw: counts.append(len(T)) or real(s, t, T, **kw))
    P = asymmetric_cloud(3000, seed=3)
    Q, _, _ = rotated_copy(P, 180, seed=4)
    for n in (3000, 800):
        counts.clear()
        register(P[:n], Q[:n], model=TINY, refine="icp")
        assert counts[0] == (defaults.DENSE_ICP_POSES if n > defaults.FINISH_POINTS else defaults.ICP_POSES), (n, counts)
    assert defaults.DENSE_ICP_POSES < defaults.ICP_POSES


def test_the_surface_limit_does_not_depend_on_points():
    """Clouds of 1024 < N <= 4096 points are fitted on every point whether ``points`` is the default or
    ``None``: the same limit applies (the flag must not change with how many points were scored)."""
    P = asymmetric_cloud(1500, seed=5)
    Q, _, _ = rotated_copy(P, 60, seed=6)
    for refine in ("icp", "fast"):  # the default finishes 1500-point inputs by ICP on every point too
        by_default, whole = (register(P, Q, model=TINY, refine=refine, points=n) for n in (1024, None))
        assert by_default.diagnostics.fit_points == whole.diagnostics.fit_points == (1500, 1500)
        assert by_default.diagnostics.surface_fit and whole.diagnostics.surface_fit
    small = register(P[:1000], Q[:1000], model=TINY, refine="icp", points=None)
    assert not small.diagnostics.surface_fit  # at most the default's points: the sampling's residual


def test_compile_gives_the_same_answers(monkeypatch):
    """``compile=True`` runs the encoder through torch.compile: the same features to float32 rounding,
    so the same poses (skipped where inductor cannot compile on this machine: the next test)."""
    import warnings

    from equivreg.models import load_model
    from equivreg.registration import encode

    monkeypatch.setattr(encode, "_COMPILED", [])
    model = load_model("tiny")
    P = asymmetric_cloud(300, seed=2)
    Q, _, _ = rotated_copy(P, 120, seed=4)
    plain = register(P, Q, model=model, points=256, features="always")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fast = register(P, Q, model=model, points=256, compile=True, features="always")
    if any("torch.compile failed" in str(w.message) for w in caught):
        pytest.skip(f"torch.compile cannot compile here: {caught[0].message}")
    assert len(encode._COMPILED) == 1 and encode._COMPILED[0] is not type(model).encode  # compiled, not fallen back
    assert np.allclose(fast.transformation, plain.transformation, atol=1e-4)
    assert np.allclose(fast.diagnostics.fit, plain.diagnostics.fit, rtol=1e-4)


def test_compile_falls_back_with_a_warning(monkeypatch):
    import warnings

    from equivreg.registration import encode

    def broken(fn, **kwargs):
        def call(*a):
            raise RuntimeError("no C++ compiler found\nmore detail")
        return call

    monkeypatch.setattr(encode, "_COMPILED", [])
    monkeypatch.setattr(torch, "compile", broken)
    P = asymmetric_cloud(300, seed=2)
    Q, _, _ = rotated_copy(P, 120, seed=4)
    plain = register(P, Q, model=TINY, points=256, features="always")
    with pytest.warns(RuntimeWarning, match="torch.compile failed .*no C\\+\\+ compiler found\\); encoding without it"):
        fallback = register(P, Q, model=TINY, points=256, compile=True, features="always")
    assert np.allclose(fallback.transformation, plain.transformation)
    with warnings.catch_warnings():  # not tried again: no second warning
        warnings.filterwarnings("error", message="compile=True")
        register(P, Q, model=TINY, points=256, compile=True, features="always")
    with pytest.raises(InputError, match="compile must be True or False"):
        register(P, Q, model=TINY, compile="no")

