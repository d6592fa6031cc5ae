"""What register accepts: arrays with normals, trimesh and Open3D objects; options and evaluation."""

import numpy as np
import open3d as o3d
import pytest
import trimesh

from equivreg import InputError, register
from equivreg.cloud import estimate_normals
from equivreg.data import procedural_mesh
from equivreg.registration import Align, RegistrationOptions, Refine, as_cloud, evaluate, pipeline

from ..conftest import asymmetric_cloud, rotated

TINY = "init:tiny"


def test_n_by_6_arrays_bring_their_normals_to_verification(monkeypatch):
    P = asymmetric_cloud(400, seed=1)
    normals = estimate_normals(P)
    cloud = as_cloud(np.c_[P, 3.0 * normals], "with normals")
    assert np.allclose(cloud.points, P) and np.allclose(cloud.normals, normals)  # normalised to unit length
    seen, real = [], pipeline.verify
    monkeypatch.setattr(pipeline, "verify", lambda *a, **kw: seen.append(kw["normals"]) or real(*a, **kw))
    Q, R, _ = rotated(P, seed=2)
    res = register(np.c_[P, normals], Q, model=TINY)
    assert seen[0][0] is not None and seen[0][1] is None  # the target's are estimated
    assert res.fitness > 0.99
    assert as_cloud(np.c_[P, np.zeros_like(P)], "zero normals").normals is None  # unusable: estimated instead


MESHES = ("trimesh-mesh", "trimesh-scene", "o3d-mesh", "o3d-tensor-mesh")


@pytest.mark.parametrize("kind", ["trimesh-cloud", "o3d-tensor", "o3d-legacy", *MESHES])
def test_library_objects_are_clouds(kind, tmp_path):
    mesh = procedural_mesh("blob", seed=3)
    pts = np.asarray(trimesh.sample.sample_surface(mesh, 600, seed=0)[0])
    legacy_mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices)),
                                            o3d.utility.Vector3iVector(np.asarray(mesh.faces)))
    obj = {
        "trimesh-mesh": lambda: mesh,
        "trimesh-scene": lambda: trimesh.Scene(mesh),
        "trimesh-cloud": lambda: trimesh.PointCloud(pts),
        "o3d-tensor": lambda: o3d.t.geometry.PointCloud(o3d.core.Tensor(pts)),
        "o3d-legacy": lambda: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)),
        "o3d-mesh": lambda: legacy_mesh,
        "o3d-tensor-mesh": lambda: o3d.t.geometry.TriangleMesh.from_legacy(legacy_mesh),
    }[kind]()
    cloud = as_cloud(obj, kind, seed=5)
    assert cloud.points.shape[1] == 3 and np.isfinite(cloud.points).all() and cloud.normals is None
    if kind in MESHES:  # sampled on the surface exactly as the same mesh in a file
        mesh.export(tmp_path / "m.off")
        assert np.allclose(cloud.points, as_cloud(str(tmp_path / "m.off"), "file", seed=5).points)
    else:
        assert np.allclose(cloud.points, pts)
    res = register(obj, obj, model=TINY)
    assert res.angle_deg < 1e-6  # the same object is read once: the identity


def test_broken_library_meshes_are_input_errors():
    mesh = procedural_mesh("blob", seed=3)
    faces = np.asarray(mesh.faces).copy()
    faces[0, 0] = 10 * len(mesh.vertices)  # a face naming a missing vertex
    broken = trimesh.Trimesh(np.asarray(mesh.vertices), faces, process=False, validate=False)
    with pytest.raises(InputError, match="refers to vertex"):
        as_cloud(broken, "broken")
    with pytest.raises(InputError, match="no geometry"):
        as_cloud(trimesh.Scene(), "empty scene")


def test_options_are_validated_once_and_shared():
    opts = RegistrationOptions(align="search", refine="icp", points=2048)
    assert opts.align is Align.SEARCH and opts.refine is Refine.ICP and opts.replace(points=512).points == 512
    with pytest.raises(InputError, match="align must be one of"):
        RegistrationOptions(align="pca")
    with pytest.raises(InputError, match="unknown registration option"):
        opts.replace(aling="verify")
    with pytest.raises(InputError, match="unknown registration option"):
        register(asymmetric_cloud(100), asymmetric_cloud(100), model=TINY, aling="verify")
    with pytest.raises(AttributeError):
        opts.points = 3  # frozen


def test_evaluate_counts_inliers_as_open3d_does():
    P = asymmetric_cloud(500, seed=4)
    Q, R, t = rotated(P, seed=5)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    right, wrong = evaluate(P, Q, T), evaluate(P, Q, np.eye(4))
    assert right.fitness == 1.0 and right.inlier_rmse < 1e-9 and right.inliers == 500
    assert wrong.fitness < 0.2
    half = evaluate(P, Q[np.argsort(Q[:, 0])[250:]], T, threshold=1e-6)  # half of the target missing
    pc_s, pc_t = (o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x)) for x in (P, Q[np.argsort(Q[:, 0])[250:]]))
    ref = o3d.pipelines.registration.evaluate_registration(pc_s, pc_t, 1e-6, T)
    assert half.fitness == pytest.approx(ref.fitness) and 0.3 < half.fitness < 0.7
    with pytest.raises(InputError, match=r"\[4, 4\]"):
        evaluate(P, Q, np.eye(3))
