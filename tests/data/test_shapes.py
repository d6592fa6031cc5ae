import numpy as np
import pytest

from equivreg.data.shapes import SHAPE_FAMILIES, procedural_points, procedural_shape


@pytest.mark.parametrize("family", sorted(SHAPE_FAMILIES))
def test_family_is_watertight_normalised_and_its_inside_test_matches_the_mesh(family):
    import open3d as o3d

    shape = procedural_shape(family, seed=5)
    mesh = shape.mesh
    assert mesh.is_watertight
    lo, hi = mesh.bounds
    assert np.allclose((lo + hi) / 2, 0, atol=1e-9) and (hi - lo).max() == pytest.approx(1.0)
    q = np.random.default_rng(0).uniform(-0.55, 0.55, size=(20000, 3))
    exact = shape.contains(q)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    by_mesh = scene.compute_occupancy(o3d.core.Tensor(q.astype(np.float32)), nsamples=3).numpy() > 0.5
    assert (exact & by_mesh).sum() / (exact | by_mesh).sum() > 0.98  # differ by tessellation only
    assert 0.02 < exact.mean() < 0.6


def test_shapes_are_deterministic_and_vary_with_the_seed():
    a, b, c = procedural_points("mug", 3, 200), procedural_points("mug", 3, 200), procedural_points("mug", 4, 200)
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_symmetric_families_are_marked():
    assert {f for f, fam in SHAPE_FAMILIES.items() if fam.symmetric} == {"sphere", "cylinder"}
    assert sum(not fam.symmetric for fam in SHAPE_FAMILIES.values()) >= 8


def test_surface_normals_point_outwards():
    shape = procedural_shape("blob", seed=2)
    pts, normals = shape.surface(500, np.random.default_rng(0))
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert not shape.contains(pts + 0.01 * normals).any()  # a step outwards leaves the solid
    assert shape.contains(pts - 0.01 * normals).mean() > 0.95


def test_unknown_family():
    with pytest.raises(ValueError, match="unknown shape family"):
        procedural_shape("teapot")
