import numpy as np
import pytest
import torch

from equivreg.data.perturb import CONDITIONS, compose, make_pair, noise, outliers, plane_crop, subsample
from equivreg.errors import InputError
from equivreg.geometry import rotation_error_deg


def surface(n=5000):
    p = np.random.default_rng(1).normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True) * [1.0, 0.7, 0.4]


def test_factories():
    rng = np.random.default_rng(0)
    p = surface(1000)
    assert np.std(noise(0.01)(p, rng) - p) == pytest.approx(0.01, rel=0.05)
    assert len(subsample(100)(p, rng)) == 100 and len(subsample(5000)(p, rng)) == 1000
    kept = plane_crop(0.6)(p, rng)
    assert len(kept) == pytest.approx(600, abs=2)
    assert len(outliers(0.1)(p, rng)) == 1100
    chain = compose(subsample(500), noise(0.0), plane_crop(0.5))
    assert len(chain(p, rng)) == pytest.approx(250, abs=2)
    for bad in (lambda: noise(-1), lambda: subsample(0), lambda: plane_crop(0.0), lambda: outliers(-0.1)):
        with pytest.raises(InputError):
            bad()


@pytest.mark.parametrize("condition", sorted(CONDITIONS))
def test_conditions_follow_the_protocol(condition):
    s = surface()
    errs = []
    for seed in range(20):
        pair = CONDITIONS[condition](s, np.random.default_rng(seed), 60.0)
        R = torch.from_numpy(pair.rotation)
        errs.append(float(rotation_error_deg(R, torch.eye(3, dtype=R.dtype))))
        assert pair.condition == condition
    assert max(errs) <= 60.0 + 1e-9 and np.mean(errs) > 15
    pair = CONDITIONS[condition](s, np.random.default_rng(0), 180.0)
    n_src, n_tgt = len(pair.source), len(pair.target)
    expected = {"copy": (1024, 1024), "noise": (1024, 1024), "density": (1024, 512), "resample": (1024, 1024), "outliers": (1024, 1126)}
    if condition in expected:
        assert (n_src, n_tgt) == expected[condition]
    if condition == "copy":  # the same points, rotated and permuted
        back = pair.target @ pair.rotation
        assert np.allclose(np.sort(back, axis=0), np.sort(pair.source, axis=0))


def test_make_pair_resample_is_disjoint_and_seeded():
    s = surface()
    a = make_pair(s, np.random.default_rng(3), n_source=100, translation=2.0)
    b = make_pair(s, np.random.default_rng(3), n_source=100, translation=2.0)
    assert np.array_equal(a.target, b.target) and np.linalg.norm(a.translation) == pytest.approx(2.0)
    from scipy.spatial import cKDTree

    back = (a.target - a.translation) @ a.rotation  # the target's points in the source frame
    assert cKDTree(a.source).query(back)[0].min() > 1e-9  # disjoint samples: no shared point
    copy = make_pair(s, np.random.default_rng(3), n_source=100, same_points=True)
    assert cKDTree(copy.source).query(copy.target @ copy.rotation)[0].max() < 1e-9  # a copy shares all
    with pytest.raises(InputError, match="disjoint"):
        make_pair(surface(100), np.random.default_rng(0), n_source=80)


def _rigid_residual(pair, rotation=None):
    """Median distance from the target, rotated back by ``rotation`` (default: the truth), to the source."""
    from scipy.spatial import cKDTree

    back = (pair.target - pair.translation) @ (pair.rotation if rotation is None else rotation)
    return float(np.median(cKDTree(pair.source).query(back)[0]))


def _off_by_90(pair):
    """The true rotation composed with 90° about z: a wrong answer, as a reference."""
    return pair.rotation @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])


def test_virtual_view_pair_overlaps_partially():
    from equivreg.data.perturb import virtual_view_pair
    from equivreg.data.shapes import procedural_shape

    mesh = procedural_shape("mug", seed=0).mesh
    pair = virtual_view_pair(mesh, np.random.default_rng(0), angle_deg=60.0, n=512)
    assert pair.source.shape == (512, 3) and pair.target.shape == (512, 3)
    assert pair.condition == "virtual-views" and pair.meta["view_angle_deg"] == 60.0
    # the overlap lines up under the ground truth (residual ~ the sampling spacing), not without it
    assert _rigid_residual(pair) < 0.5 * _rigid_residual(pair, _off_by_90(pair))
    far = virtual_view_pair(mesh, np.random.default_rng(0), angle_deg=180.0, n=512)
    assert _rigid_residual(far) > _rigid_residual(pair)  # opposite views share less


def test_adjacent_frames_pair(shared_data):
    from equivreg.data.perturb import adjacent_frames_pair
    from equivreg.data.scans import SevenScenesSequence

    seq = SevenScenesSequence(shared_data / "7scenes_redkitchen_seq01")
    pair = adjacent_frames_pair(seq, 8, 9, np.random.default_rng(0), max_angle_deg=90.0, n=1024, stride=4)
    assert pair.source.shape == (1024, 3) and pair.meta["frames"] == (8, 9)
    assert _rigid_residual(pair) < 0.5 * _rigid_residual(pair, _off_by_90(pair))  # the frames overlap under the truth
