"""The virtual depth scanner: geometry of scans of a unit sphere, resolution, overlap, seeding, errors."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from equivreg.data.scanner import VirtualScanner, look_at, view_pair, viewpoints
from equivreg.data.scans import depth_to_points
from equivreg.errors import InputError

SUBDIVISIONS = 4  # icosphere: 2562 vertices; flat faces sit at most ~1.5e-3 inside the unit sphere


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=SUBDIVISIONS, radius=1.0)


@pytest.fixture(scope="module")
def scanner(sphere) -> VirtualScanner:
    return VirtualScanner(sphere)


def test_sphere_scan_lies_on_the_visible_cap(scanner):
    eye = np.array([1.0, -2.0, 2.0])  # distance 3
    pts = scanner.scan(eye)
    assert pts.dtype == np.float64 and pts.ndim == 2 and pts.shape[1] == 3
    assert len(pts) > 1000
    norms = np.linalg.norm(pts, axis=1)
    assert norms.max() < 1.0 + 1e-5 and norms.min() > 1.0 - 3e-3  # tessellation accuracy
    # From distance d the visible cap is u·e >= r/d = 1/3 (e the unit eye direction).
    cos = (pts / norms[:, None]) @ (eye / np.linalg.norm(eye))
    assert cos.min() > 1.0 / 3.0 - 0.02 and cos.max() > 0.999
    assert np.all(np.linalg.norm(pts - eye, axis=1) < 3.0)  # the near side only


def test_point_count_grows_with_resolution(sphere):
    counts = [len(VirtualScanner(sphere, width=w, height=h).scan([0.0, 0.0, 3.0])) for w, h in [(32, 24), (64, 48), (160, 120)]]
    assert counts[0] < counts[1] < counts[2]
    assert 5.0 < counts[2] / counts[1] < 7.5  # ~ the ratio of pixel counts, 6.25
    # A narrower field of view puts the sphere on more pixels.
    assert len(VirtualScanner(sphere, width=64, height=48, fov_deg=45.0).scan([0.0, 0.0, 3.0])) > counts[1]


def test_opposite_views_share_few_points_and_close_views_many(scanner):
    rng = np.random.default_rng(0)
    spacing = 3.0 * np.tan(np.radians(30.0)) / 80  # ~ the pixel footprint at distance 2-3
    a, b = (scanner.scan(e) for e in view_pair(3.0, 180.0, rng))
    near = cKDTree(a).query(b, distance_upper_bound=2 * spacing)[0] < 2 * spacing
    assert near.mean() < 0.02  # the caps u·e >= 1/3 and u·(-e) >= 1/3 are disjoint
    c, d = (scanner.scan(e) for e in view_pair(3.0, 30.0, rng))
    near = cKDTree(c).query(d, distance_upper_bound=2 * spacing)[0] < 2 * spacing
    assert near.mean() > 0.6


def test_depth_image_back_projects_to_the_scan(scanner):
    eye, target = np.array([0.5, 2.5, -1.0]), np.array([0.1, 0.0, 0.2])
    depth = scanner.depth_image(eye, target)
    assert depth.shape == (120, 160) and (depth == 0).any() and (depth > 0).any()
    back = depth_to_points(depth, scanner.intrinsics, pose=scanner.camera_pose(eye, target), depth_scale=1.0)
    assert np.allclose(back, scanner.scan(eye, target), atol=1e-9)


def test_noise_is_seeded_and_along_rays(scanner):
    eye = [0.0, 3.0, 0.0]
    clean = scanner.scan(eye)
    a = scanner.scan(eye, noise=0.01, rng=np.random.default_rng(7))
    b = scanner.scan(eye, noise=0.01, rng=np.random.default_rng(7))
    c = scanner.scan(eye, noise=0.01, rng=8)
    assert np.array_equal(a, b) and not np.array_equal(a, c) and a.shape == clean.shape
    offset = a - clean
    along = np.einsum("ij,ij->i", offset, (clean - eye) / np.linalg.norm(clean - eye, axis=1, keepdims=True))
    assert np.allclose(np.linalg.norm(offset, axis=1), np.abs(along), atol=1e-9)  # displaced along the ray only
    assert 0.009 < along.std() < 0.011
    assert np.array_equal(scanner.scan(eye), clean)  # no noise: deterministic
    with pytest.raises(InputError, match="needs rng"):
        scanner.scan(eye, noise=0.01)


def test_viewpoints_and_view_pairs():
    eyes = viewpoints(4000, 2.5, np.random.default_rng(0), center=(1.0, 0.0, 0.0))
    assert eyes.shape == (4000, 3)
    assert np.allclose(np.linalg.norm(eyes - [1.0, 0.0, 0.0], axis=1), 2.5)
    assert np.abs((eyes - [1.0, 0.0, 0.0]).mean(axis=0)).max() < 0.1  # uniform: mean ~ 0 (std 2.5/sqrt(3n))
    assert np.array_equal(viewpoints(5, 1.0, 3), viewpoints(5, 1.0, np.random.default_rng(3)))
    for angle in (0.0, 45.0, 120.0, 180.0):
        a, b = view_pair(3.0, angle, np.random.default_rng(1))
        cos = np.clip(a @ b / 9.0, -1.0, 1.0)
        assert abs(np.degrees(np.arccos(cos)) - angle) < 1e-5 and np.isclose(np.linalg.norm(b), 3.0)
    with pytest.raises(InputError, match="angle_deg"):
        view_pair(3.0, 200.0, 0)
    with pytest.raises(InputError, match="rng"):
        viewpoints(3, 1.0, None)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="radius"):
        viewpoints(3, -1.0, 0)


def test_look_at_frame():
    T = look_at([0.3, -2.0, 1.0], target=[0.0, 0.5, 0.2], up=[0.0, 0.0, 1.0])
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    forward = np.array([-0.3, 2.5, -0.8]) / np.linalg.norm([-0.3, 2.5, -0.8])
    assert np.allclose(R[:, 2], forward) and R[2, 1] < 0  # z looks at the target; image y points down
    assert np.allclose(look_at([0.0, 0.0, 5.0])[:3, 2], [0.0, 0.0, -1.0])  # looking down z: fallback up
    with pytest.raises(InputError, match="parallel"):
        look_at([0.0, 0.0, 5.0], up=[0.0, 0.0, 1.0])
    with pytest.raises(InputError, match="coincide"):
        look_at([1.0, 1.0, 1.0], target=[1.0, 1.0, 1.0])


def test_out_of_view_and_bad_input(scanner, sphere):
    empty = scanner.scan([0.0, 0.0, 3.0], target=[0.0, 0.0, 6.0])  # looking away
    assert empty.shape == (0, 3)
    with pytest.raises(InputError, match="faces"):
        VirtualScanner(trimesh.Trimesh(vertices=np.eye(3), faces=np.zeros((0, 3), int)))
    with pytest.raises(InputError, match="vertices"):
        VirtualScanner(np.eye(3))
    with pytest.raises(InputError, match="face indices"):
        VirtualScanner(trimesh.Trimesh(vertices=np.eye(3), faces=[[0, 1, 5]], process=False))
    with pytest.raises(InputError, match="fov_deg"):
        VirtualScanner(sphere, fov_deg=180.0)
    with pytest.raises(InputError, match="width and height"):
        VirtualScanner(sphere, width=0)
    with pytest.raises(InputError, match="eye"):
        scanner.scan([0.0, 1.0])
    with pytest.raises(InputError, match="noise"):
        scanner.scan([0.0, 0.0, 3.0], noise=-1.0, rng=0)
