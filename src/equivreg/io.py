"""Reading and writing point clouds and meshes.

Point files: PLY (vertex-only), PCD, XYZ/TXT/CSV/PTS (first three columns), NPY/NPZ (``[N, ≥3]``).
Meshes: OFF, OBJ, STL, GLB/GLTF and PLY with faces, sampled uniformly on their surface.

Every bad file gives a correct cloud or one :class:`~equivreg.errors.InputError` naming the file and
the problem. The point readers parse PLY, PCD and NPY headers themselves and check the count a header
claims against the data the file holds *before* reading (a truncated file is refused, never padded),
and against :data:`MAX_POINTS`. Text is parsed as a stream with a running count and a bound on the
line length. Rows with NaN or Inf coordinates are dropped with an
:class:`~equivreg.errors.InvalidPointsWarning`. numpy decodes PLY, PCD ascii/binary and NPY/NPZ;
Open3D decodes binary_compressed PCD and trimesh reads meshes, both imported lazily so that
``import equivreg`` stays fast.
"""

from __future__ import annotations

import io
import itertools
import os
import warnings
import zipfile
from array import array
from pathlib import Path
from typing import BinaryIO, Iterable, Iterator, NamedTuple, TextIO

import numpy as np

from ._files import atomic_path
from .errors import InputError, InvalidPointsWarning

__all__ = ["MAX_POINTS", "POINT_SUFFIXES", "MESH_SUFFIXES", "check_readable", "read_points", "write_ply", "write_moved", "is_mesh_file", "sample_mesh"]

POINT_SUFFIXES = (".ply", ".pcd", ".xyz", ".txt", ".csv", ".pts", ".npy", ".npz")
MESH_SUFFIXES = (".off", ".obj", ".stl", ".glb", ".gltf", ".ply")
_TEXT_SUFFIXES = (".xyz", ".txt", ".csv", ".pts")
DEFAULT_MESH_SAMPLES = 10_000
# The most points (or mesh vertices, or faces) a file may hold: 20M x 3 float64 is 480 MB, so a read
# with its transient buffers stays under ~1.5 GB peak. Raise it per call: read_points(..., max_points=...).
MAX_POINTS = 20_000_000
# PLY and PCD headers are a few hundred bytes; a longer one is binary data or a damaged file.
_MAX_HEADER_BYTES = 1 << 16
# A text row of even hundreds of columns is a few kB; a longer "line" is binary data or a sparse file,
# refused before it is read whole.
_MAX_LINE_CHARS = 1 << 16
# Binary point data are decoded in blocks of this many bytes, keeping only x, y, z: the transient
# buffer stays small next to the MAX_POINTS result.
_READ_BLOCK_BYTES = 1 << 24
# A binary STL's 80-byte header and triangle count, and the start of an ASCII STL's first facet
_STL_HEAD_BYTES = 84 + 256
_NPZ_KEYS = ("points", "xyz", "pointcloud", "pc")
# PLY property types (both spellings) and PCD (TYPE, SIZE) pairs -> numpy dtype codes
_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4", "float": "f4", "double": "f8"}
_PLY_TYPES |= {np.dtype(code).name: code for code in _PLY_TYPES.values()}  # int8, uint8, ..., float32, float64
_PLY_BYTE_ORDERS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
_PCD_TYPES = {("F", "4"): "f4", ("F", "8"): "f8"} | {(t, s): f"{t.lower()}{s}" for t in "IU" for s in "1248"}
_PCD_DATA = ("ascii", "binary", "binary_compressed")


class _PlyElement(NamedTuple):
    """One ``element`` of a PLY header: its scalar properties (name, dtype code) and list properties
    (count dtype code, item dtype code)."""

    name: str
    count: int
    scalars: list[tuple[str, str]]
    lists: list[tuple[str, str]]


def is_mesh_file(path: str | os.PathLike[str]) -> bool:
    """True for suffixes that can only hold meshes (PLY may hold either)."""
    return Path(path).suffix.lower() in MESH_SUFFIXES and Path(path).suffix.lower() != ".ply"


def _mismatch(path: Path, claimed: int, held: int, what: str = "points") -> InputError:
    """The error for a file that holds less (truncated) or more data than its header says."""
    kind = "truncated" if held < claimed else "the data do not match the header"
    return InputError(f"{path}: {kind}: header says {claimed} {what}, the file holds {held}")


def _too_many(path: Path, count: str, max_points: int, what: str = "points") -> InputError:
    """The error for a file above the point limit, naming the limit and how to raise it."""
    return InputError(
        f"{path}: the file holds {count} {what}, more than the limit of {max_points} (equivreg.io.MAX_POINTS); "
        "pass a larger max_points to read_points to read it"
    )


def _check_count(path: Path, n: int, max_points: int, what: str = "points") -> None:
    """Refuse ``n`` points (or vertices, faces) above ``max_points``."""
    if n > max_points:
        raise _too_many(path, str(n), max_points, what)


def _lines(f: TextIO, path: Path, first: int, counted: bool = False) -> Iterator[tuple[int, str]]:
    """Number (from ``first``) and strip the non-blank lines of ``f``; refuse one longer than _MAX_LINE_CHARS.

    ``counted``: the rows are those a header counts (PLY, PCD), so a last row without a line break is a
    file cut inside that row, refused (headerless text may simply lack the final line break).
    """
    for number in itertools.count(first):
        line = f.readline(_MAX_LINE_CHARS)
        if not line:
            return
        if len(line) == _MAX_LINE_CHARS and not line.endswith("\n"):
            raise InputError(f"{path}: line {number} is longer than {_MAX_LINE_CHARS} characters (binary data?)")
        if counted and line.strip() and not line.endswith("\n"):
            raise InputError(f"{path}: truncated: the last row (line {number}) ends without a line break")
        if line.strip():
            yield number, line.strip()


def _parse_rows(rows: Iterable[tuple[int, str]], path: Path, columns: tuple[int, ...], sep: str | None, stop: int) -> np.ndarray:
    """x, y, z from ``columns`` of at most ``stop`` numbered text rows: ``[k, 3]`` float64."""
    values, need = array("d"), max(columns) + 1
    for number, line in itertools.islice(rows, stop):
        parts = line.split(sep)
        if len(parts) < need:
            raise InputError(f"{path}: line {number} has {len(parts)} column(s); need {need} (x y z)")
        try:
            values.extend([float(parts[c]) for c in columns])
        except ValueError:
            raise InputError(f"{path}: line {number} is not numeric: {line[:60]!r}") from None
    return np.frombuffer(values, dtype=np.float64).reshape(-1, 3)


def _is_number(text: str) -> bool:
    """True if ``text`` parses as a float."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_text(path: Path, max_points: int) -> np.ndarray:
    """XYZ/TXT/CSV/PTS: x, y, z in the first three columns; ``#`` comments and one header row are skipped."""
    with open(path, encoding="utf-8-sig", errors="strict") as f:
        rows = ((n, ln) for n, ln in _lines(f, path, 1) if not ln.startswith("#"))
        first = next(rows, None)
        if first is None:
            raise InputError(f"{path}: the file holds no points")
        sep = "," if "," in first[1] else None
        if any(_is_number(v) for v in first[1].split(sep)):  # else a header such as "x,y,z"
            rows = itertools.chain([first], rows)
        pts = _parse_rows(rows, path, (0, 1, 2), sep, max_points + 1)
    if len(pts) > max_points:
        raise _too_many(path, f"over {max_points}", max_points)
    return pts


def _header_lines(f: BinaryIO, path: Path, fmt: str, last: str) -> list[str]:
    """The stripped header lines of ``f`` up to the one that starts with the word ``last``; ``f`` is left after it."""
    lines: list[str] = []
    size = 0
    while size < _MAX_HEADER_BYTES and (raw := f.readline(_MAX_HEADER_BYTES - size)):
        size += len(raw)
        lines.append(raw.decode("latin-1").strip())
        if lines[-1].split(maxsplit=1)[:1] == [last]:
            return lines
    raise InputError(f"{path}: cannot read {fmt} file (no {last} line in its first {_MAX_HEADER_BYTES} bytes)")


def _xyz_record(formats: list, offsets: list[int], itemsize: int, path: Path) -> np.dtype:
    """A record of ``itemsize`` bytes with fields x, y, z at ``offsets``; refuse one too large for a read block."""
    if itemsize > _READ_BLOCK_BYTES:
        raise InputError(f"{path}: one point takes {itemsize} bytes, more than the {_READ_BLOCK_BYTES} read at once")
    return np.dtype({"names": ["x", "y", "z"], "formats": formats, "offsets": offsets, "itemsize": itemsize})


def _record(props: list[tuple[str, str, int]], path: Path, fmt: str, order: str) -> tuple[np.dtype, tuple[int, ...]]:
    """From (name, dtype code, count) properties: the binary record of x, y, z and their text columns."""
    found: dict[str, tuple[int, str, int]] = {}
    offset = column = 0
    for name, code, count in props:
        if name in ("x", "y", "z") and name not in found:
            found[name] = (offset, order + code, column)
        offset += np.dtype(code).itemsize * count
        column += count
    missing = [a for a in "xyz" if a not in found]
    if missing:
        raise InputError(f"{path}: cannot read {fmt} file (no {' '.join(missing)} field in the header)")
    xyz = [found[a] for a in "xyz"]
    return _xyz_record([c for _, c, _ in xyz], [o for o, _, _ in xyz], offset, path), tuple(c for _, _, c in xyz)


def _read_records(f: BinaryIO, path: Path, row: np.dtype, n: int) -> np.ndarray:
    """Read ``n`` records ``row`` from ``f`` in bounded blocks, keeping fields x, y, z: ``[n, 3]`` float64."""
    out = np.empty((n, 3))
    step = max(1, _READ_BLOCK_BYTES // row.itemsize)
    for start in range(0, n, step):
        want = min(step, n - start) * row.itemsize
        block = f.read(want)
        if len(block) < want:
            raise _mismatch(path, n, start + len(block) // row.itemsize)
        rec = np.frombuffer(block, dtype=row)
        with np.errstate(invalid="ignore"):  # a signalling NaN (damaged float32) sets the flag; dropped later
            for j, name in enumerate("xyz"):
                out[start : start + len(rec), j] = rec[name]
    return out


def _remaining_bytes(f: BinaryIO) -> int:
    """Bytes of the file ``f`` after its current position."""
    return os.fstat(f.fileno()).st_size - f.tell()


def _read_point_data(
    f: BinaryIO, path: Path, n: int, row: np.dtype, columns: tuple[int, ...], binary: bool, first_line: int, max_points: int
) -> np.ndarray:
    """The ``n`` points a PLY/PCD header announces, from its binary or text data; refuse any other count."""
    if binary:
        held = _remaining_bytes(f) // row.itemsize  # a few trailing bytes (less than one point) are tolerated
        if held != n:
            raise _mismatch(path, n, held)
        _check_count(path, n, max_points)
        return _read_records(f, path, row, n)
    with io.TextIOWrapper(f, encoding="latin-1") as text:
        rows = _lines(text, path, first_line, counted=True)
        if n > max_points:
            held = sum(1 for _ in rows)
            raise _mismatch(path, n, held) if held != n else _too_many(path, str(n), max_points)
        pts = _parse_rows(rows, path, columns, None, n)
        held = len(pts) + sum(1 for _ in rows)
    if held != n:
        raise _mismatch(path, n, held)
    return pts


def _pcd_int(keys: dict[str, list[str]], name: str, path: Path) -> int:
    """The single non-negative integer of PCD header line ``name``."""
    values = keys[name]
    if len(values) != 1 or not values[0].isdigit():
        raise InputError(f"{path}: cannot read PCD file (bad header line {name} {' '.join(values)[:40]})")
    return int(values[0])


def _pcd_header(lines: list[str], path: Path) -> tuple[int, list[tuple[str, str, int]], str]:
    """(POINTS, (name, dtype code, count) per field, DATA kind) of a PCD header."""
    keys = {ln.split()[0]: ln.split()[1:] for ln in lines if ln and not ln.startswith("#")}
    fields, sizes, types = keys.get("FIELDS", []), keys.get("SIZE", []), keys.get("TYPE", [])
    counts = keys.get("COUNT", ["1"] * len(fields))
    if not fields or not len(fields) == len(sizes) == len(types) == len(counts):
        raise InputError(f"{path}: cannot read PCD file (FIELDS, SIZE, TYPE and COUNT do not match)")
    props = []
    for name, size, kind, count in zip(fields, sizes, types, counts):
        if (kind, size) not in _PCD_TYPES or not count.isdigit() or int(count) < 1:
            raise InputError(f"{path}: cannot read PCD file (field {name[:20]} has SIZE {size}, TYPE {kind}, COUNT {count})")
        props.append((name, _PCD_TYPES[kind, size], int(count)))
    if "POINTS" not in keys and "WIDTH" not in keys:
        raise InputError(f"{path}: cannot read PCD file (no POINTS line)")
    width = _pcd_int(keys, "WIDTH", path) if "WIDTH" in keys else None
    height = _pcd_int(keys, "HEIGHT", path) if "HEIGHT" in keys else 1
    points = _pcd_int(keys, "POINTS", path) if "POINTS" in keys else width * height
    if width is not None and width * height != points:
        raise InputError(f"{path}: cannot read PCD file (WIDTH {width} x HEIGHT {height} is not POINTS {points})")
    data = " ".join(keys["DATA"])
    if data not in _PCD_DATA:
        raise InputError(f"{path}: cannot read PCD file (DATA {data[:40]!r}; expected one of {', '.join(_PCD_DATA)})")
    return points, props, data


def _check_pcd_compressed(f: BinaryIO, path: Path, n: int, row: np.dtype, max_points: int) -> None:
    """Check a binary_compressed block's (compressed, uncompressed) sizes against the header's ``n`` points."""
    available = _remaining_bytes(f)
    if available < 8:
        raise InputError(f"{path}: truncated: no compressed data after the header")
    compressed, uncompressed = (int(v) for v in np.frombuffer(f.read(8), dtype="<u4"))
    held, rest = divmod(uncompressed, row.itemsize)
    if rest:
        raise _mismatch(path, n * row.itemsize, uncompressed, "bytes of point data")
    if held != n:
        raise _mismatch(path, n, held)
    if available - 8 < compressed:
        raise _mismatch(path, compressed, available - 8, "compressed bytes")
    _check_count(path, n, max_points)


def _read_pcd_open3d(path: Path, n: int) -> np.ndarray:
    """Decode a (checked) binary_compressed PCD with Open3D, which must return its ``n`` points."""
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cloud = o3d.io.read_point_cloud(str(path), format="pcd", remove_nan_points=False, remove_infinite_points=False)
    pts = np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3)
    if len(pts) != n:
        raise InputError(f"{path}: cannot read PCD file (Open3D decoded {len(pts)} of its {n} points)")
    return pts


def _read_pcd(path: Path, max_points: int) -> np.ndarray:
    """PCD (DATA ascii, binary or binary_compressed), its header checked against its data."""
    with open(path, "rb") as f:
        lines = _header_lines(f, path, "PCD", "DATA")
        n, props, data = _pcd_header(lines, path)
        row, columns = _record(props, path, "PCD", "<")
        if data != "binary_compressed":
            return _read_point_data(f, path, n, row, columns, data == "binary", len(lines) + 1, max_points)
        _check_pcd_compressed(f, path, n, row, max_points)
    return _read_pcd_open3d(path, n)


def _ply_header(lines: list[str], path: Path) -> tuple[str, list[_PlyElement]]:
    """(byte order: "" for ascii, "<" or ">"; elements) of a PLY header."""
    if lines[0] != "ply":
        raise InputError(f"{path}: cannot read PLY file (it does not start with 'ply')")
    order, elements = None, []
    for line in lines[1:-1]:
        word, *rest = line.split() or [""]
        try:
            if word == "format" and rest[0] in _PLY_BYTE_ORDERS:
                order = _PLY_BYTE_ORDERS[rest[0]]
            elif word == "element" and len(rest) == 2 and rest[1].isdigit():
                elements.append(_PlyElement(rest[0], int(rest[1]), [], []))
            elif word == "property" and rest[0] == "list":
                elements[-1].lists.append((_PLY_TYPES[rest[1]], _PLY_TYPES[rest[2]]))
            elif word == "property":
                elements[-1].scalars.append((rest[1], _PLY_TYPES[rest[0]]))
            elif word not in ("comment", "obj_info", ""):
                raise ValueError(word)
        except (IndexError, KeyError, ValueError):
            raise InputError(f"{path}: cannot read PLY file (bad header line {line[:60]!r})") from None
    if order is None:
        raise InputError(f"{path}: cannot read PLY file (no format line)")
    return order, elements


def _check_ply_mesh(f: BinaryIO, path: Path, order: str, elements: list[_PlyElement], first_line: int, max_points: int) -> None:
    """Refuse a PLY mesh whose data are shorter than its header says, or with more vertices or faces than ``max_points``."""
    if order:  # binary: a list holds at least its count
        sizes = [sum(np.dtype(c).itemsize for _, c in e.scalars) + sum(np.dtype(c).itemsize for c, _ in e.lists) for e in elements]
        need = sum(e.count * size for e, size in zip(elements, sizes))
        if _remaining_bytes(f) < need:
            raise _mismatch(path, need, _remaining_bytes(f), "bytes of data (at least)")
    else:
        with io.TextIOWrapper(f, encoding="latin-1") as text:
            held = sum(1 for _ in _lines(text, path, first_line, counted=True))
        if held != sum(e.count for e in elements):
            raise _mismatch(path, sum(e.count for e in elements), held, "rows")
    for e in elements:
        if e.name in ("vertex", "face"):
            _check_count(path, e.count, max_points, "vertices" if e.name == "vertex" else "faces")


def _read_ply(path: Path, mesh_samples: int, seed: int, max_points: int) -> np.ndarray:
    """A vertex-only PLY read with numpy; a PLY with faces (checked first) sampled through trimesh."""
    with open(path, "rb") as f:
        lines = _header_lines(f, path, "PLY", "end_header")
        order, elements = _ply_header(lines, path)
        vertex = next((e for e in elements if e.name == "vertex"), None)
        if vertex is None:
            raise InputError(f"{path}: cannot read PLY file (no vertex element)")
        if not vertex.lists and all(e.count == 0 for e in elements if e is not vertex):
            row, columns = _record([(name, code, 1) for name, code in vertex.scalars], path, "PLY", order)
            return _read_point_data(f, path, vertex.count, row, columns, order != "", len(lines) + 1, max_points)
        _check_ply_mesh(f, path, order, elements, len(lines) + 1, max_points)
    return _read_trimesh(path, mesh_samples, seed, max_points)


def _npy_header(f: BinaryIO, path: Path, fmt: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran order, dtype) from the NPY header at ``f``, without reading the data."""
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(f)
    if version == (2, 0):
        return np.lib.format.read_array_header_2_0(f)
    raise InputError(f"{path}: cannot read {fmt} file (NPY format version {version[0]}.{version[1]} is not supported)")


def _check_array(shape: tuple[int, ...], dtype: np.dtype, path: Path) -> None:
    """Refuse arrays that are not real-valued ``[N, ≥3]`` point rows."""
    if dtype.kind not in "iuf":  # signed, unsigned integers, floats
        what = "complex numbers" if dtype.kind == "c" else f"values of type {dtype}"
        raise InputError(f"{path}: the array holds {what}, not real coordinates")
    if len(shape) != 2 or shape[1] < 3 or (shape[0] == 3 and shape[1] > 3):
        hint = " (transposed? pass points as rows)" if len(shape) == 2 and shape[0] == 3 else ""
        raise InputError(f"{path}: expected an array of shape [N, 3] (or more columns), got {list(shape)}{hint}")


def _read_array(
    f: BinaryIO, path: Path, header: tuple[tuple[int, ...], bool, np.dtype], available: int, max_points: int
) -> np.ndarray:
    """x, y, z columns of the checked ``[N, K]`` array whose ``available`` data bytes follow in ``f``."""
    (n, k), fortran, dtype = header
    held = max(available, 0) // (k * dtype.itemsize)  # a few trailing bytes (less than one row) are tolerated
    if held != n:
        raise _mismatch(path, n, held)
    _check_count(path, n, max_points)
    if fortran:  # column-major: x, y, z are the first 3 N values
        cols = np.frombuffer(f.read(3 * n * dtype.itemsize), dtype=dtype).reshape(3, n)
        with np.errstate(invalid="ignore"):  # as in _read_records
            return np.ascontiguousarray(cols.T, dtype=np.float64)
    s = dtype.itemsize
    return _read_records(f, path, _xyz_record([dtype] * 3, [0, s, 2 * s], k * s, path), n)


def _read_npy(path: Path, max_points: int) -> np.ndarray:
    """NPY ``[N, ≥3]``, its header checked before any data are read."""
    with open(path, "rb") as f:
        header = _npy_header(f, path, "NPY")
        _check_array(header[0], header[2], path)
        return _read_array(f, path, header, _remaining_bytes(f), max_points)


def _read_npz(path: Path, max_points: int) -> np.ndarray:
    """The ``points`` (or ``xyz``, ``pointcloud``, ``pc``, or only) array of an NPZ, checked from its header first."""
    with zipfile.ZipFile(path) as zf:
        members = {(m[:-4] if m.endswith(".npy") else m): m for m in zf.namelist()}
        keys = list(members)
        key = next((k for k in _NPZ_KEYS if k in members), keys[0] if len(keys) == 1 else None)
        if key is None:
            raise InputError(f"{path}: no 'points' array among {keys}")
        info = zf.getinfo(members[key])
        with zf.open(info) as member:
            header = _npy_header(member, path, "NPZ")
            _check_array(header[0], header[2], path)
            return _read_array(member, path, header, info.file_size - member.tell(), max_points)


def _check_mesh(mesh, path: Path, max_points: int) -> None:
    """Refuse a mesh with more vertices or faces than ``max_points``, faces naming missing vertices, or NaN/Inf corners."""
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    _check_count(path, len(vertices), max_points, "vertices")
    _check_count(path, len(faces), max_points, "faces")
    bad = faces[(faces < 0) | (faces >= len(vertices))]
    if len(bad):
        raise InputError(f"{path}: a face refers to vertex {bad[0]}, but the mesh has {len(vertices)} vertices")
    if not np.isfinite(vertices).all(axis=1)[faces].all():
        raise InputError(f"{path}: the mesh has faces with NaN or Inf vertices")


def _check_off(path: Path, max_points: int) -> None:
    """Refuse an OFF file whose rows are not the vertices and faces its header counts, or too many of them."""
    with open(path, encoding="latin-1") as f:
        rows = (ln for _, ln in _lines(f, path, 1, counted=True) if not ln.startswith("#"))
        words = next(rows, "").split()
        if len(words) == 1 and words[0].endswith("OFF"):  # the counts on the next line
            words += next(rows, "").split()
        if len(words) < 3 or not words[0].endswith("OFF") or not (words[1].isdigit() and words[2].isdigit()):
            raise InputError(f"{path}: cannot read OFF file (no OFF line with vertex and face counts)")
        vertices, faces = int(words[1]), int(words[2])
        held = sum(1 for _ in rows)
    if held != vertices + faces:
        raise _mismatch(path, vertices + faces, held, "rows of vertices and faces")
    _check_count(path, vertices, max_points, "vertices")
    _check_count(path, faces, max_points, "faces")


def _check_stl(path: Path, max_points: int) -> None:
    """Refuse a binary STL whose triangle count is not the 50-byte triangles it holds (ASCII STL: trimesh's)."""
    with open(path, "rb") as f:
        head = f.read(_STL_HEAD_BYTES)
    if len(head) < 84 or (head.lstrip().startswith(b"solid") and b"facet" in head):  # ASCII: no count to check
        return
    count, held = int.from_bytes(head[80:84], "little"), (path.stat().st_size - 84) // 50
    if held != count:
        raise _mismatch(path, count, held, "triangles")
    _check_count(path, count, max_points, "faces")


def _sample_mesh(mesh, path: Path, n: int, seed: int) -> np.ndarray:
    """``n`` points sampled uniformly on the surface of a checked mesh."""
    import trimesh

    area = float(mesh.area)
    if not np.isfinite(area):
        raise InputError(f"{path}: the mesh's area is not finite (coordinates too large)")
    if area <= 0.0:
        raise InputError(f"{path}: the mesh has no surface (no faces or zero area)")
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64)


def sample_mesh(vertices: np.ndarray, faces: np.ndarray, name: str, *, n: int = DEFAULT_MESH_SAMPLES, seed: int = 0,
                max_points: int = MAX_POINTS) -> np.ndarray:
    """``n`` points ``[n, 3]`` sampled on a mesh given as arrays (as a mesh file is read: the same
    checks, the same seeded sampling); :class:`InputError` naming ``name`` for a broken mesh."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64).reshape(-1, 3), process=False)
    _check_mesh(mesh, Path(name), max_points)
    return _sample_mesh(mesh, Path(name), n, seed)


def _load_trimesh(path: Path):  # noqa: ANN202
    """What trimesh loads from ``path``, a scene's geometry joined into one mesh."""
    import trimesh

    loaded = trimesh.load(path, process=False)
    if isinstance(loaded, trimesh.Scene):
        if not loaded.geometry:
            raise InputError(f"{path}: the file holds no geometry")
        loaded = loaded.to_mesh() if hasattr(loaded, "to_mesh") else loaded.dump(concatenate=True)
    return loaded


def _read_trimesh(path: Path, mesh_samples: int, seed: int, max_points: int) -> np.ndarray:
    """A mesh (sampled on its surface) or a point cloud, through trimesh."""
    import trimesh

    check = {".off": _check_off, ".stl": _check_stl}.get(path.suffix.lower())
    if check is not None:
        check(path, max_points)
    loaded = _load_trimesh(path)
    if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) > 0:
        _check_mesh(loaded, path, max_points)
        return _sample_mesh(loaded, path, mesh_samples, seed)
    if is_mesh_file(path):
        raise InputError(f"{path}: the mesh has no faces")
    vertices = getattr(loaded, "vertices", None)
    if vertices is None:
        raise InputError(f"{path}: no points or mesh found")
    return np.asarray(vertices, dtype=np.float64).reshape(-1, 3)


def _finite_rows(pts: np.ndarray, path: Path) -> np.ndarray:
    """``pts`` without rows holding NaN or Inf (with an InvalidPointsWarning); refuse a cloud with none left."""
    n = len(pts)
    if n == 0:
        raise InputError(f"{path}: the file holds no points")
    keep = np.isfinite(pts).all(axis=1)
    dropped = n - int(keep.sum())
    if dropped == n:
        raise InputError(f"{path}: all {n} points have NaN or Inf coordinates")
    if dropped:
        warnings.warn(
            f"{path}: dropped {dropped} of {n} points with NaN or Inf coordinates (an organised depth-camera cloud?)",
            InvalidPointsWarning,
            stacklevel=3,
        )
        pts = pts[keep]
    return pts


def check_readable(path: Path) -> None:
    """Raise :class:`~equivreg.errors.InputError` unless ``path`` is an existing, readable regular file."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a regular file")
    if not os.access(path, os.R_OK):
        raise InputError(f"{path}: permission denied")


def read_points(
    path: str | os.PathLike[str], *, mesh_samples: int = DEFAULT_MESH_SAMPLES, seed: int = 0, max_points: int = MAX_POINTS
) -> np.ndarray:
    """Read a point file, or sample ``mesh_samples`` points on a mesh's surface: ``[N, 3]`` float64.

    Raises :class:`~equivreg.errors.InputError` (one line, naming the file) for a missing, empty,
    unreadable, malformed or truncated file, for files without points, and for files holding more
    than ``max_points`` points (or mesh vertices, or faces). Rows with NaN or Inf coordinates are
    dropped with an :class:`~equivreg.errors.InvalidPointsWarning`.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    check_readable(path)
    if path.stat().st_size == 0:
        raise InputError(f"{path}: the file is empty")
    if suffix not in POINT_SUFFIXES + MESH_SUFFIXES:
        supported = " ".join(sorted(set(POINT_SUFFIXES + MESH_SUFFIXES)))
        raise InputError(f"{path}: unsupported file type {suffix or '(none)'}; supported: {supported}")
    try:
        if suffix in _TEXT_SUFFIXES:
            pts = _read_text(path, max_points)
        elif suffix == ".npy":
            pts = _read_npy(path, max_points)
        elif suffix == ".npz":
            pts = _read_npz(path, max_points)
        elif suffix == ".pcd":
            pts = _read_pcd(path, max_points)
        elif suffix == ".ply":
            pts = _read_ply(path, mesh_samples, seed, max_points)
        else:
            pts = _read_trimesh(path, mesh_samples, seed, max_points)
    except InputError:
        raise
    except Exception as exc:  # any parser failure: one line naming the file
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: cannot read {suffix[1:].upper()} file ({reason})") from None
    return _finite_rows(pts, path)


def write_ply(path: str | os.PathLike[str], points: np.ndarray) -> None:
    """Write ``points [N, 3]`` as a binary PLY point cloud in double precision (via Open3D).

    Double precision matters: a float32 copy of a cloud differs from it by rounding, which is
    enough to change which points farthest-point subsampling picks.
    """
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{path}: points to write must be [N, 3], got {list(pts.shape)}")
    path = Path(path)
    if not path.parent.exists():
        raise InputError(f"{path}: folder {path.parent} does not exist")
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    with atomic_path(path) as tmp:  # a killed write leaves the old file, never half of one
        if not o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=False):
            raise InputError(f"{path}: cannot write the file")


def write_moved(source: str | os.PathLike[str], points: np.ndarray, transformation: np.ndarray,
                path: str | os.PathLike[str]) -> None:
    """Write the ``source`` file moved by ``transformation`` ``[4, 4]`` to ``path``, atomically: for a
    mesh (faces kept) the moved mesh in the format of ``path``'s suffix, else ``points`` ``[N, 3]``
    (the cloud read from it) moved, as a PLY cloud."""
    T = np.asarray(transformation, dtype=np.float64)
    mesh = _mesh_of(Path(source))
    if mesh is None:
        if Path(path).suffix.lower() != ".ply":
            raise InputError(f"{path}: {source} is a point cloud, written as PLY: give a name ending in .ply")
        write_ply(path, np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3])
        return
    if Path(path).suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"{path}: a mesh is written with a mesh suffix ({' '.join(MESH_SUFFIXES)})")
    moved = mesh.copy()
    moved.apply_transform(T)
    with atomic_path(path) as tmp:
        moved.export(tmp)


def _mesh_of(path: Path):  # noqa: ANN202
    """The ``trimesh.Trimesh`` (with faces) in a mesh file, or ``None`` for a point file."""
    if path.suffix.lower() not in MESH_SUFFIXES:
        return None
    import trimesh

    try:
        loaded = _load_trimesh(path)
    except InputError:
        raise
    except Exception as exc:  # it was read once already; a second failure is still one line
        raise InputError(f"{path}: cannot read the mesh again to move it ({type(exc).__name__})") from None
    return loaded if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) else None
