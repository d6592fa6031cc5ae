import tracemalloc

import numpy as np
import pytest
import open3d as o3d

from equivreg.data import procedural_mesh
from equivreg.errors import InputError, InvalidPointsWarning
from equivreg.io import MAX_POINTS, read_points, write_ply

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


def pcd_text(pts, points=None, data="ascii"):
    """An ASCII PCD of ``pts`` (float32 fields x y z) whose header claims ``points`` points (default: the truth)."""
    n = len(pts) if points is None else points
    head = f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA {data}\n"
    return head + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in pts.astype(np.float32).tolist())


def ply_text(pts, vertices=None):
    """An ASCII PLY of ``pts`` whose header claims ``vertices`` vertices (default: the truth)."""
    n = len(pts) if vertices is None else vertices
    head = f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
    return head + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in pts.tolist())


def raises_naming(path, match, **kwargs):
    """Assert ``read_points(path)`` raises one single-line InputError naming ``path`` and matching ``match``."""
    with pytest.raises(InputError, match=match) as info:
        read_points(path, **kwargs)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_truncated_ascii_pcd_is_refused_not_zero_filled(tmp_path):
    path = tmp_path / "cut.pcd"
    text = pcd_text(asymmetric_cloud(200))
    path.write_text(text[: text.index("\n", len(text) * 2 // 3) + 1])  # cut at a row end: every row left is whole
    raises_naming(path, r"truncated: header says 200 points, the file holds 1\d\d$")


@pytest.mark.parametrize("claimed,held", [(2000, 1000), (10**9, 2000)])
def test_ascii_ply_whose_header_claims_more_vertices_is_truncated(tmp_path, claimed, held):
    path = tmp_path / "cut.ply"
    path.write_text(ply_text(asymmetric_cloud(held), vertices=claimed))
    raises_naming(path, f"truncated: header says {claimed} points, the file holds {held}$")


@pytest.mark.parametrize("suffix,row_bytes", [(".pcd", 12), (".ply", 24), (".npy", 24)])
def test_truncated_binary_point_files_are_refused(tmp_path, suffix, row_bytes):
    path = write_points(tmp_path / f"c{suffix}", asymmetric_cloud(100))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 30 * row_bytes - 5])  # 30 rows and a part of one more cut off
    raises_naming(path, "truncated: header says 100 points, the file holds 69$")


@pytest.mark.parametrize("name,text", [("cut.pcd", pcd_text), ("cut.ply", ply_text)])
def test_a_cut_inside_the_last_row_is_refused(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text(asymmetric_cloud(10))[:-4])  # the last number loses its last digits
    raises_naming(path, r"truncated: the last row \(line \d+\) ends without a line break")


def test_header_lie_down_is_refused_not_read_in_part(tmp_path):
    (tmp_path / "a.pcd").write_text(pcd_text(asymmetric_cloud(100), points=50))
    raises_naming(tmp_path / "a.pcd", "header says 50 points, the file holds 100")
    (tmp_path / "a.ply").write_text(ply_text(asymmetric_cloud(100), vertices=50))
    raises_naming(tmp_path / "a.ply", "header says 50 points, the file holds 100")


def test_huge_pcd_header_is_refused_without_allocating(tmp_path):
    path = tmp_path / "lie.pcd"
    path.write_text(pcd_text(asymmetric_cloud(100), points=10**8))
    tracemalloc.start()
    try:
        raises_naming(path, r"truncated: header says 100000000 points, the file holds 100$")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2**20


def test_point_limit_is_checked_from_the_npz_header(tmp_path):
    path = tmp_path / "zeros.npz"
    np.savez_compressed(path, points=np.zeros((10**5, 3)))  # 2.4 MB of data in a few kB
    tracemalloc.start()
    try:
        raises_naming(path, r"100000 points, more than the limit of 10000 .*max_points", max_points=10**4)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2**20  # the array (2.4 MB) was never decompressed
    assert read_points(path, max_points=10**5).shape == (10**5, 3)
    assert MAX_POINTS == 20_000_000


@pytest.mark.parametrize("suffix", [".xyz", ".pcd", ".ply", ".npy"])
def test_point_limit_applies_to_every_point_format(tmp_path, suffix):
    path = write_points(tmp_path / f"c{suffix}", asymmetric_cloud(101))
    raises_naming(path, r"holds (101|over 100) points, more than the limit of 100 .*max_points", max_points=100)
    assert read_points(path, max_points=101).shape == (101, 3)


def test_text_without_line_breaks_is_refused_before_it_is_read_whole(tmp_path):
    path = tmp_path / "sparse.xyz"
    with open(path, "wb") as f:
        f.write(b"1 2 3\n")
        f.truncate(2**28)  # a sparse file: 256 MB of NUL bytes after one good line
    tracemalloc.start()
    try:
        raises_naming(path, "line 2 is longer than")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2**23


def test_non_finite_rows_are_dropped_with_a_warning(tmp_path):
    pts = asymmetric_cloud(100)
    pts[::4] = np.nan  # an organised depth-camera cloud: invalid pixels are NaN
    pts[1, 2] = np.inf
    for suffix in (".pcd", ".npy", ".xyz"):
        path = write_points(tmp_path / f"c{suffix}", pts)
        with pytest.warns(InvalidPointsWarning, match=r"dropped 26 of 100 points with NaN or Inf") as record:
            back = read_points(path)
        assert str(path) in str(record[0].message)
        keep = np.isfinite(pts).all(axis=1)
        assert back.shape == (74, 3) and np.allclose(back, pts[keep], atol=1e-6)


def test_a_cloud_with_no_finite_point_is_refused(tmp_path):
    np.save(tmp_path / "nan.npy", np.full((10, 3), np.nan))
    raises_naming(tmp_path / "nan.npy", "all 10 points have NaN or Inf coordinates")


@pytest.mark.parametrize(
    "array,match",
    [
        (np.ones((10, 3), dtype=complex), "complex"),
        (np.ones((10, 3), dtype=bool), "bool"),
        (np.full((10, 3), "1.0"), "<U3"),
        (np.zeros((3, 1000)), r"expected an array of shape \[N, 3\] .*, got \[3, 1000\] \(transposed\? pass points as rows\)$"),
        (np.zeros(30), r"expected an array of shape \[N, 3\] .*, got \[30\]$"),
    ],
)
def test_arrays_that_are_not_real_point_rows_are_refused(tmp_path, array, match):
    np.save(tmp_path / "a.npy", array)
    raises_naming(tmp_path / "a.npy", match)
    np.savez(tmp_path / "a.npz", points=array)
    raises_naming(tmp_path / "a.npz", match)


def test_fortran_order_and_integer_arrays_are_read(tmp_path):
    pts = asymmetric_cloud(50)
    np.save(tmp_path / "f.npy", np.asfortranarray(np.c_[pts, pts]))
    assert np.array_equal(read_points(tmp_path / "f.npy"), pts)
    np.save(tmp_path / "i.npy", np.arange(30, dtype=np.int16).reshape(10, 3))
    assert np.array_equal(read_points(tmp_path / "i.npy"), np.arange(30.0).reshape(10, 3))


def test_text_with_bom_comments_and_blank_lines(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes("\ufeff1,2,3\n# a comment\n\n4,5,6\n".encode())
    assert np.array_equal(read_points(path), [[1, 2, 3], [4, 5, 6]])
    path.write_text("1 2 3\n# a comment\n\n4 five 6\n")
    raises_naming(path, "line 4 is not numeric")
    path.write_text("x y z\n1 2 3\n\n4 5\n")
    raises_naming(path, "line 4 has 2 column")


def test_binary_compressed_pcd_is_read_and_checked(tmp_path):
    pts = asymmetric_cloud(100)
    path = tmp_path / "c.pcd"
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    assert o3d.io.write_point_cloud(str(path), pc, write_ascii=False, compressed=True)
    assert np.allclose(read_points(path), pts, atol=1e-6)
    data = path.read_bytes()
    path.write_bytes(data[:-10])
    raises_naming(path, "truncated")
    path.write_bytes(data.replace(b"POINTS 100", b"POINTS 200").replace(b"WIDTH 100", b"WIDTH 200"))
    raises_naming(path, "header says 200 points, the file holds 100")


@pytest.mark.parametrize("suffix,match", [(".off", "truncated: header says 122 rows"), (".stl", "truncated: header says 80 triangles"), (".ply", "truncated")])
def test_truncated_meshes_are_refused(tmp_path, suffix, match):
    import trimesh

    path = tmp_path / f"m{suffix}"
    trimesh.creation.icosphere(subdivisions=1).export(path)  # 42 vertices, 80 faces
    data = path.read_bytes()
    cut = len(data) * 3 // 4
    path.write_bytes(data[: data.rindex(b"\n", 0, cut) + 1 if suffix == ".off" else cut])  # OFF: cut at a row end
    raises_naming(path, match)


@pytest.mark.parametrize("suffix", [".off", ".stl", ".ply", ".obj"])
def test_point_limit_applies_to_mesh_vertices_and_faces(tmp_path, suffix):
    import trimesh

    path = tmp_path / f"m{suffix}"
    trimesh.creation.icosphere(subdivisions=1).export(path)
    raises_naming(path, r"holds (42 vertices|80 faces), more than the limit of 41", max_points=41)
    assert read_points(path, mesh_samples=100, max_points=240).shape == (100, 3)  # STL: 3 vertices per face
