import numpy as np
import pytest
import open3d as o3d

from equivreg.data import procedural_mesh
from equivreg.errors import InputError
from equivreg.io import read_points, write_ply

from .conftest import asymmetric_cloud


def write_points(path, pts):
    """Write ``pts`` in the format that ``path``'s suffix names (the formats equivreg reads)."""
    suffix = path.suffix.lower()
    if suffix == ".ply":
        write_ply(path, pts)
    elif suffix == ".pcd":
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        assert o3d.io.write_point_cloud(str(path), pc, write_ascii=False)
    elif suffix == ".csv":
        np.savetxt(path, pts, delimiter=",", header="x,y,z", comments="", fmt="%.17g")
    elif suffix in (".xyz", ".txt", ".pts"):
        np.savetxt(path, np.c_[pts, np.zeros_like(pts)], fmt="%.17g")  # extra columns (normals) are ignored
    elif suffix == ".npy":
        np.save(path, pts)
    elif suffix == ".npz":
        np.savez(path, points=pts, normals=np.zeros_like(pts))
    else:
        raise ValueError(suffix)
    return path


POINT_FORMATS = [".ply", ".pcd", ".xyz", ".txt", ".csv", ".npy", ".npz"]


@pytest.mark.parametrize("suffix", POINT_FORMATS)
def test_point_formats_round_trip(tmp_path, suffix):
    pts = asymmetric_cloud(100)
    back = read_points(write_points(tmp_path / f"c{suffix}", pts))
    tol = 1e-6 if suffix == ".pcd" else 1e-12  # the test writes PCD in float32
    assert back.shape == (100, 3) and back.dtype == np.float64
    assert np.allclose(back, pts, atol=tol)


@pytest.mark.parametrize("suffix", [".off", ".obj", ".stl", ".ply", ".glb"])
def test_meshes_are_sampled_on_their_surface(tmp_path, suffix):
    mesh = procedural_mesh("blob", seed=1)
    path = tmp_path / f"m{suffix}"
    mesh.export(path)
    pts = read_points(path, mesh_samples=500, seed=3)
    assert pts.shape == (500, 3)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32))
    )
    dist = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    assert float(dist.max()) < 1e-5
    assert np.array_equal(pts, read_points(path, mesh_samples=500, seed=3))  # seeded


def test_npz_without_points_key_lists_the_keys(tmp_path):
    np.savez(tmp_path / "a.npz", foo=np.zeros((5, 3)), bar=np.zeros(2))
    with pytest.raises(InputError, match=r"no 'points' array among \['foo', 'bar'\]"):
        read_points(tmp_path / "a.npz")


@pytest.mark.parametrize(
    "name,content,match",
    [
        ("missing.ply", None, "no such file"),
        ("empty.xyz", b"", "the file is empty"),
        ("garbage.ply", b"ply\nthis is not a ply header\x00\x01", "cannot read PLY"),
        ("garbage.pcd", b"\x00\x01\x02 not a pcd", "the file holds no points|cannot read PCD"),
        ("text.xyz", b"1 2 3\n4 five 6\n", "line 2 is not numeric"),
        ("narrow.csv", b"1,2\n3,4\n", "line 1 has 2 column"),
        ("comments.txt", b"# only a comment\n", "holds no points"),
        ("cloud.abc", b"1 2 3", "unsupported file type .abc"),
        ("flat.npy", None, r"shape \[N, 3\]"),
    ],
)
def test_bad_files_raise_input_errors_naming_the_file(tmp_path, name, content, match):
    path = tmp_path / name
    if name == "flat.npy":
        np.save(path, np.zeros((10, 2)))
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError, match=match) as info:
        read_points(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_write_ply_checks_its_input(tmp_path):
    with pytest.raises(InputError, match="must be"):
        write_ply(tmp_path / "x.ply", np.zeros((4, 2)))
    with pytest.raises(InputError, match="does not exist"):
        write_ply(tmp_path / "nope" / "x.ply", np.zeros((4, 3)))
