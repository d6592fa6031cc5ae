"""Seeded fuzz test of :func:`equivreg.io.read_points`: random truncations, bit flips and header lies.

Property: a mutated file gives one single-line :class:`InputError` naming it, or a correct cloud.
A header lie (a changed point, vertex or face count) must be refused. A truncated PLY/PCD/NPY/NPZ,
whose header counts its points, gives exactly the file's points or an error; truncated headerless
text gives the file's rows but for a cut last one; anything else ``[N, 3]`` float64, finite, N no
more than the file held (meshes: finite samples). CI runs ``CI_CASES`` cases;
``benchmarks/fuzz_readers.py`` runs as many as asked.
"""

from __future__ import annotations

import io
import re
import struct
import tracemalloc
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from equivreg.errors import InputError, InvalidPointsWarning
from equivreg.io import read_points, write_ply

N_POINTS = 120  # small files: one case reads in about a millisecond
MESH_SAMPLES = 64
HUGE = 10**12  # a count no file here can hold, nor any memory
CI_CASES, CI_SEED = 300, 0  # about 20 cases per format, well under a second


def fuzz_cloud() -> np.ndarray:
    """The cloud every point file of the fuzz holds: ``[N_POINTS, 3]``."""
    return np.random.default_rng(7).normal(size=(N_POINTS, 3))


def _open3d(path: Path, pts: np.ndarray, **options) -> None:
    import open3d as o3d

    assert o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)), **options)


def _icosphere(path: Path, pts: np.ndarray, **options) -> None:
    import trimesh

    trimesh.creation.icosphere(subdivisions=1).export(path, **options)  # 42 vertices, 80 faces


WRITERS: dict[str, tuple[str, Callable[[Path, np.ndarray], None]]] = {
    "ply-ascii": (".ply", lambda p, x: _open3d(p, x, write_ascii=True)),
    "ply-binary": (".ply", write_ply),
    "pcd-ascii": (".pcd", lambda p, x: _open3d(p, x, write_ascii=True)),
    "pcd-binary": (".pcd", lambda p, x: _open3d(p, x, write_ascii=False)),
    "pcd-compressed": (".pcd", lambda p, x: _open3d(p, x, write_ascii=False, compressed=True)),
    "xyz": (".xyz", lambda p, x: np.savetxt(p, x, fmt="%.17g")),
    "csv": (".csv", lambda p, x: np.savetxt(p, x, delimiter=",", header="x,y,z", comments="", fmt="%.17g")),
    "npy": (".npy", np.save),
    "npz": (".npz", lambda p, x: np.savez(p, points=x, normals=np.zeros_like(x))),
    "ply-mesh-ascii": (".ply", lambda p, x: _icosphere(p, x, encoding="ascii")),
    "ply-mesh-binary": (".ply", _icosphere),
    "off": (".off", _icosphere),
    "obj": (".obj", _icosphere),
    "stl": (".stl", _icosphere),
}
MESHES = ("ply-mesh-ascii", "ply-mesh-binary", "off", "obj", "stl")
TEXT = ("xyz", "csv")
LIES = ("ply-ascii", "ply-binary", "pcd-ascii", "pcd-binary", "pcd-compressed", "npy", "npz", "ply-mesh-ascii", "ply-mesh-binary", "off", "stl")


def _sub_count(data: bytes, prefix: bytes, n: int) -> bytes:
    """``data`` with the number after the first ``prefix`` replaced by ``n``."""
    return re.sub(re.escape(prefix) + rb"\d+", prefix + str(n).encode(), data, count=1)


def _npy_lie(data: bytes, n: int) -> bytes:
    """An NPY file whose header claims ``n`` rows, its header length (and the data) unchanged."""
    end = 10 + struct.unpack("<H", data[8:10])[0]  # version 1.0: magic, version, 2-byte header length
    head = re.sub(rb"'shape': \(\d+,", b"'shape': (%d," % n, data[: end - 1]).rstrip(b" ")
    assert len(head) < end, "no room in the NPY header padding"
    return head.ljust(end - 1) + b"\n" + data[end:]


def _npz_lie(data: bytes, n: int) -> bytes:
    """An NPZ whose points member claims ``n`` rows (a consistent zip: only the NPY header lies)."""
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    members["points.npy"] = _npy_lie(members["points.npy"], n)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as zf:
        for name, content in members.items():
            zf.writestr(name, content)
    return out.getvalue()


def lie(kind: str, data: bytes, n: int, rng: np.random.Generator) -> bytes:
    """``data`` of format ``kind`` with its header's point (vertex, face) count replaced by ``n``."""
    if kind.startswith("ply"):  # a mesh's vertices or faces (42 and 80: every lie differs from both)
        return _sub_count(data, b"element face " if "mesh" in kind and rng.random() < 0.5 else b"element vertex ", n)
    if kind.startswith("pcd"):  # POINTS alone, or POINTS and WIDTH: a consistent header lie
        data = _sub_count(data, b"POINTS ", n)
        return _sub_count(data, b"WIDTH ", n) if rng.random() < 0.5 else data
    if kind == "npy":
        return _npy_lie(data, n)
    if kind == "npz":
        return _npz_lie(data, n)
    if kind == "off":  # "OFF\n<vertices> <faces> <edges>\n...": lie about the vertices or the faces
        head, counts, rest = data.split(b"\n", 2)
        values = counts.split()
        values[int(rng.integers(2))] = str(n).encode()
        return b"\n".join([head, b" ".join(values), rest])
    if kind == "stl":  # binary STL: 80-byte header, uint32 triangle count
        return data[:80] + struct.pack("<I", min(n, 2**32 - 1)) + data[84:]
    raise ValueError(kind)


def true_count(kind: str) -> int:
    """The count a header of format ``kind`` holds before a lie (points; OFF vertices; STL faces)."""
    return 80 if kind == "stl" else 42 if kind in MESHES else N_POINTS


def mutate(kind: str, data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """One random mutation of ``data``: ("truncate" | "flip" | "lie", mutated bytes)."""
    mutation = str(rng.choice(["truncate", "flip", "lie"] if kind in LIES else ["truncate", "flip"]))
    if mutation == "truncate":
        return mutation, data[: int(rng.integers(1, len(data)))]
    if mutation == "flip":  # 1 to 3 bits anywhere, header included
        out = bytearray(data)
        for pos, bit in zip(rng.integers(0, len(data), rng.integers(1, 4)), rng.integers(0, 8, 3)):
            out[pos] ^= 1 << int(bit)
        return mutation, bytes(out)
    t = true_count(kind)
    return mutation, lie(kind, data, int(rng.choice([t + 1, t - 1, 2 * t, t // 2, 0, HUGE])), rng)


def write_originals(folder: Path) -> dict[str, tuple[bytes, np.ndarray]]:
    """Each format's pristine file (bytes) and what read_points returns for it."""
    cloud = fuzz_cloud()
    originals = {}
    for kind, (suffix, write) in WRITERS.items():
        path = folder / f"{kind}{suffix}"
        write(path, cloud)
        originals[kind] = (path.read_bytes(), read_points(path, mesh_samples=MESH_SAMPLES))
    return originals


def judge(path: Path, kind: str, mutation: str, reference: np.ndarray) -> str:
    """'refused' or 'read' for an outcome that obeys the property; AssertionError naming the breach otherwise."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            pts = read_points(path, mesh_samples=MESH_SAMPLES)
    except InputError as exc:
        if str(path) not in str(exc) or "\n" in str(exc):
            raise AssertionError(f"message not one line naming the file: {str(exc)!r}") from None
        return "refused"
    except Exception as exc:  # any other exception (MemoryError included) breaks the property
        raise AssertionError(f"raised {type(exc).__name__}: {str(exc)[:200]}") from exc
    stray = [w for w in caught if not issubclass(w.category, InvalidPointsWarning)]
    if stray:
        raise AssertionError(f"warned {stray[0].category.__name__}: {str(stray[0].message)[:200]}")
    if not (pts.dtype == np.float64 and pts.ndim == 2 and pts.shape[1] == 3 and np.isfinite(pts).all()):
        raise AssertionError(f"returned {pts.dtype} {list(pts.shape)} that is not finite [N, 3] float64")
    if mutation == "lie":  # the header's count no longer matches the data: nothing can be read right
        raise AssertionError(f"read {len(pts)} points from a file whose header lies about its count")
    if len(pts) > len(reference):
        raise AssertionError(f"returned {len(pts)} points from a file of {len(reference)}")
    if kind not in MESHES + TEXT and mutation == "truncate" and not np.array_equal(pts, reference):
        raise AssertionError(f"returned {len(pts)} points that are not the file's {len(reference)}")
    if kind in TEXT and mutation == "truncate" and not np.array_equal(pts[:-1], reference[: len(pts) - 1]):
        raise AssertionError("returned rows that are not the file's first rows")
    return "read"


def run_cases(originals: dict[str, tuple[bytes, np.ndarray]], folder: Path, cases: int, seed: int) -> list[tuple[str, str, str]]:
    """(format, mutation, outcome) of ``cases`` seeded mutations, formats in turn; outcome 'violation: ...' on a breach."""
    rng = np.random.default_rng(seed)
    kinds = list(WRITERS)
    results = []
    for i in range(cases):
        kind = kinds[i % len(kinds)]
        data, reference = originals[kind]
        mutation, mutated = mutate(kind, data, rng)
        path = folder / f"case{i}{WRITERS[kind][0]}"
        path.write_bytes(mutated)
        try:
            outcome = judge(path, kind, mutation, reference)
        except AssertionError as exc:
            outcome = f"violation: {exc}"
        results.append((kind, mutation, outcome))
        path.unlink()
    return results


@pytest.fixture(scope="module")
def originals(tmp_path_factory) -> dict[str, tuple[bytes, np.ndarray]]:
    return write_originals(tmp_path_factory.mktemp("originals"))


def test_pristine_files_read_back(originals):
    cloud = fuzz_cloud()
    for kind, (_, pts) in originals.items():
        if kind in MESHES:
            assert pts.shape == (MESH_SAMPLES, 3)
        else:  # Open3D writes PCD in float32 and ASCII PLY with 6 significant digits
            assert pts.shape == (N_POINTS, 3) and np.allclose(pts, cloud, atol=1e-4 if kind == "ply-ascii" else 1e-6), kind


def test_fuzzed_files_give_a_correct_cloud_or_one_clear_error(tmp_path, originals):
    results = run_cases(originals, tmp_path, CI_CASES, CI_SEED)
    violations = [f"{kind} {mutation}: {outcome}" for kind, mutation, outcome in results if outcome.startswith("violation")]
    assert not violations, "\n".join(violations)
    for mutation in ("truncate", "flip"):  # the cases reach both outcomes of each mutation
        assert {o for _, m, o in results if m == mutation} == {"refused", "read"}, mutation
    assert sum(m == "lie" for _, m, _ in results) > CI_CASES // 10


@pytest.mark.parametrize("kind", LIES)
def test_a_header_claiming_a_huge_count_is_refused_without_allocating(tmp_path, originals, kind):
    path = tmp_path / f"huge{WRITERS[kind][0]}"
    path.write_bytes(lie(kind, originals[kind][0], HUGE, np.random.default_rng(0)))
    tracemalloc.start()
    try:
        with pytest.raises(InputError) as info:
            read_points(path, mesh_samples=MESH_SAMPLES)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert str(path) in str(info.value)
    assert peak < 2**22, f"{kind}: {peak} bytes"  # the file is a few kB; a read of the claim would be terabytes
