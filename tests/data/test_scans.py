"""7-Scenes and 3DMatch loaders: synthetic files for exact checks and bad input, the shared data for conventions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from equivreg.data.scans import (
    SEVEN_SCENES_INTRINSICS,
    FragmentPair,
    Intrinsics,
    SevenScenesSequence,
    ThreeDMatchScene,
    depth_to_points,
    read_depth_frame,
    read_depth_image,
    read_info,
    read_intrinsics,
    read_log,
    read_pose,
)
from equivreg.errors import InputError
from equivreg.io import write_ply

SCENES_3DM = ["7-scenes-redkitchen", "sun3d-home_at-home_at_scan1_2013_jan_1"]


def _subfolder(root: Path, name: str) -> Path:
    path = root / name
    if not path.is_dir():
        pytest.skip(f"{name} not found in the shared data at {root}")
    return path


@pytest.fixture
def kitchen(shared_data) -> SevenScenesSequence:
    return SevenScenesSequence(_subfolder(shared_data, "7scenes_redkitchen_seq01"))


@pytest.fixture(params=SCENES_3DM)
def scene_3dm(shared_data, request) -> ThreeDMatchScene:
    return ThreeDMatchScene(_subfolder(shared_data / "3dmatch", request.param))


def _write_png(path: Path, array: np.ndarray) -> Path:
    assert o3d.io.write_image(str(path), o3d.geometry.Image(np.ascontiguousarray(array)))
    return path


def _write_matrix(path: Path, M: np.ndarray, header: str | None = None) -> Path:
    rows = [] if header is None else [header]
    rows += ["\t".join(f"{v:.17g}" for v in row) for row in np.atleast_2d(M)]
    path.write_text("\n".join(rows) + "\n")
    return path


def _rigid(seed: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


# ------------------------------------------------------------------------------ depth back-projection

K_SMALL = Intrinsics(fx=2.0, fy=4.0, cx=1.0, cy=0.5, width=3, height=2)  # dyadic numbers: exact arithmetic


def test_synthetic_depth_png_back_projects_exactly(tmp_path):
    depth = np.array([[2000, 0, 4000], [1000, 65535, 500]], dtype=np.uint16)  # mm; 0 and 65535 invalid
    png = _write_png(tmp_path / "d.png", depth)
    assert np.array_equal(read_depth_image(png), depth) and read_depth_image(png).dtype == np.uint16
    expected = np.array(
        [  # x = (u - cx) z / fx, y = (v - cy) z / fy, row-major over valid pixels
            [(0 - 1.0) * 2.0 / 2.0, (0 - 0.5) * 2.0 / 4.0, 2.0],
            [(2 - 1.0) * 4.0 / 2.0, (0 - 0.5) * 4.0 / 4.0, 4.0],
            [(0 - 1.0) * 1.0 / 2.0, (1 - 0.5) * 1.0 / 4.0, 1.0],
            [(2 - 1.0) * 0.5 / 2.0, (1 - 0.5) * 0.5 / 4.0, 0.5],
        ]
    )
    pts = read_depth_frame(png, K_SMALL)
    assert pts.dtype == np.float64 and np.array_equal(pts, expected)
    assert np.array_equal(read_depth_frame(png, K_SMALL, max_depth=2.0), expected[[0, 2, 3]])
    assert np.array_equal(read_depth_frame(png, K_SMALL, stride=2), expected[[0, 1]])  # rows 0, columns 0 and 2
    assert np.array_equal(read_depth_frame(png, K_SMALL, depth_scale=500.0), expected * [2, 2, 2])
    T = _rigid(0)
    assert np.allclose(read_depth_frame(png, K_SMALL, pose=T), expected @ T[:3, :3].T + T[:3, 3], atol=1e-12)


def test_depth_points_lie_on_their_pixel_rays():
    rng = np.random.default_rng(1)
    K = SEVEN_SCENES_INTRINSICS
    depth = rng.integers(500, 4000, size=(K.height, K.width)).astype(np.uint16)
    pts = depth_to_points(depth, K, stride=7)
    uv = pts[:, :2] / pts[:, 2:] * [K.fx, K.fy] + [K.cx, K.cy]  # re-project
    assert np.allclose(uv, np.round(uv), atol=1e-9) and np.all(np.round(uv) % 7 == 0)
    assert np.allclose(pts[:, 2] * 1000.0, depth[::7, ::7].ravel())


def test_depth_input_errors(tmp_path):
    depth = np.full((2, 3), 1000, dtype=np.uint16)
    with pytest.raises(InputError, match="no such file"):
        read_depth_frame(tmp_path / "missing.png", K_SMALL)
    (tmp_path / "junk.png").write_bytes(b"not a png at all")
    with pytest.raises(InputError, match="junk.png: cannot read"):
        read_depth_frame(tmp_path / "junk.png", K_SMALL)
    with pytest.raises(InputError, match="16-bit"):
        read_depth_frame(_write_png(tmp_path / "d8.png", depth.astype(np.uint8)), K_SMALL)
    with pytest.raises(InputError, match="3-channel"):
        read_depth_frame(_write_png(tmp_path / "rgb.png", np.zeros((2, 3, 3), np.uint8)), K_SMALL)
    with pytest.raises(InputError, match="big.png: .*does not match"):
        read_depth_frame(_write_png(tmp_path / "big.png", np.zeros((4, 3), np.uint16)), K_SMALL)
    with pytest.raises(InputError, match="stride"):
        depth_to_points(depth, K_SMALL, stride=0)
    with pytest.raises(InputError, match="pose"):
        depth_to_points(depth, K_SMALL, pose=np.eye(3))
    with pytest.raises(InputError, match="focal"):
        Intrinsics(0.0, 1.0, 0.0, 0.0, 2, 2)


def test_intrinsics_and_pose_files(tmp_path):
    K = read_intrinsics(_write_matrix(tmp_path / "K.txt", SEVEN_SCENES_INTRINSICS.matrix))
    assert K == SEVEN_SCENES_INTRINSICS
    T = _rigid(2)
    assert np.allclose(read_pose(_write_matrix(tmp_path / "T.txt", T)), T, atol=1e-15)
    assert np.allclose(read_pose(_write_matrix(tmp_path / "H.txt", T, header="s seq 0 49"), skip_lines=1), T)
    with pytest.raises(InputError, match="no such file"):
        read_pose(tmp_path / "none.txt")
    with pytest.raises(InputError, match="bad3.txt: expected a 4x4 pose"):
        read_pose(_write_matrix(tmp_path / "bad3.txt", np.eye(3)))
    (tmp_path / "ragged.txt").write_text("1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(InputError, match="ragged.txt: line 2 has 3 value"):
        read_pose(tmp_path / "ragged.txt")
    (tmp_path / "nan.txt").write_text("1 0 0 0\n0 1 0 x\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(InputError, match="nan.txt: line 2 is not numeric"):
        read_pose(tmp_path / "nan.txt")
    with pytest.raises(InputError, match="not a rotation"):
        read_pose(_write_matrix(tmp_path / "scaled.txt", np.diag([2.0, 1, 1, 1])))
    with pytest.raises(InputError, match="last row"):
        read_pose(_write_matrix(tmp_path / "proj.txt", np.eye(4) + np.eye(4, k=-3)))
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(InputError, match="not a text file"):
        read_pose(tmp_path / "bin.txt")
    with pytest.raises(InputError, match="camera matrix"):
        read_intrinsics(_write_matrix(tmp_path / "K2.txt", np.eye(3) * 2))


# ------------------------------------------------------------------------------------ log/info files


def _fake_3dmatch(folder: Path, n: int = 3, with_info: bool = True) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A tiny scene: fragments in their own frames, world poses, gt.log (+ gt.info) in the 3DMatch format."""
    folder.mkdir()
    rng = np.random.default_rng(3)
    world = rng.normal(size=(200, 3))
    poses = [_rigid(10 + k) for k in range(n)]
    frags = []
    for k, T in enumerate(poses):
        inv = np.linalg.inv(T)
        frag = world @ inv[:3, :3].T + inv[:3, 3]  # world -> fragment frame
        frags.append(frag)
        write_ply(folder / f"cloud_bin_{k}.ply", frag)
        _write_matrix(folder / f"cloud_bin_{k}.info.txt", T, header=f"fake\tseq-01\t{50 * k}\t{50 * k + 49}")
    log, info = [], []
    for i in range(n):
        for j in range(i + 1, n):
            log += [f"{i}\t{j}\t{n}"] + [" ".join(f"{v:.17g}" for v in r) for r in np.linalg.inv(poses[i]) @ poses[j]]
            info += [f"{i}\t{j}\t{n}"] + [" ".join(f"{v:.17g}" for v in r) for r in np.eye(6) * (i + j + 1)]
    (folder / "gt.log").write_text("\n".join(log) + "\n")
    if with_info:
        (folder / "gt.info").write_text("\n".join(info) + "\n")
    return frags, poses


def test_fake_3dmatch_scene_round_trip(tmp_path):
    frags, poses = _fake_3dmatch(tmp_path / "scene")
    scene = ThreeDMatchScene(tmp_path / "scene")
    assert scene.fragments == [0, 1, 2] and scene.name == "scene" and len(scene) == 3
    assert np.allclose(scene.fragment(1), frags[1]) and np.allclose(scene.pose(2), poses[2])
    pairs = scene.gt_pairs()
    assert [(p.i, p.j, p.n) for p in pairs] == [(0, 1, 3), (0, 2, 3), (1, 2, 3)]
    assert all(isinstance(p, FragmentPair) for p in pairs)
    for p in pairs:  # the pair maps fragment j (source) onto fragment i (target)
        assert np.allclose(p.apply(frags[p.j]), frags[p.i], atol=1e-9)
        assert np.allclose(p.information, np.eye(6) * (p.i + p.j + 1))
    assert [e[:3] for e in read_log(tmp_path / "scene" / "gt.log")] == [(0, 1, 3), (0, 2, 3), (1, 2, 3)]
    assert read_info(tmp_path / "scene" / "gt.info")[2][3].shape == (6, 6)
    (tmp_path / "scene" / "gt.info").unlink()
    assert all(p.information is None for p in scene.gt_pairs())
    with pytest.raises(InputError, match="no fragment 7"):
        scene.fragment(7)


def test_malformed_log_and_scene_files(tmp_path):
    _fake_3dmatch(tmp_path / "s")
    log = tmp_path / "s" / "gt.log"
    lines = log.read_text().splitlines()
    for bad, pattern in [
        (lines[:3], "truncated"),  # a header and 2 of 4 rows
        (["0 1"] + lines[1:5], "line 1 should be a header 'i j n'"),
        (["0 a 3"] + lines[1:5], "line 1 should be a header of 3 integers"),
        (lines[:2] + ["0 1 0"] + lines[3:5], "line 3 has 3 value"),
        (lines[:5] + ["0 2 3", "2 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 0 1"], r"not a rotation \(entry 2\)"),
        ([], "empty"),
    ]:
        log.write_text("\n".join(bad) + "\n")
        with pytest.raises(InputError, match=f"gt.log: .*{pattern}"):
            read_log(log)
    log.write_text("\n".join(lines[:5] + ["5 6 3", *lines[1:5]]) + "\n")
    with pytest.raises(InputError, match=r"gt.info: no information matrix for 1 pair\(s\).*\(5, 6\)"):
        ThreeDMatchScene(tmp_path / "s").gt_pairs()
    (tmp_path / "s" / "gt.log").unlink()
    with pytest.raises(InputError, match="gt.log: no such file"):
        ThreeDMatchScene(tmp_path / "s").gt_pairs()
    (tmp_path / "s" / "cloud_bin_1.info.txt").unlink()
    with pytest.raises(InputError, match="cloud_bin_1.info.txt: no such file"):
        ThreeDMatchScene(tmp_path / "s").pose(1)
    with pytest.raises(InputError, match="no such folder"):
        ThreeDMatchScene(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no cloud_bin_N.ply"):
        ThreeDMatchScene(tmp_path / "empty")
    with pytest.raises(InputError, match="no frame-NNNNNN.depth.png"):
        SevenScenesSequence(tmp_path / "empty")


def test_fake_seven_scenes_sequence(tmp_path):
    folder = tmp_path / "seq"
    folder.mkdir()
    depth = np.full((2, 3), 1000, dtype=np.uint16)
    for f, T in [(3, _rigid(4)), (4, _rigid(5)), (6, _rigid(6))]:
        _write_png(folder / f"frame-{f:06d}.depth.png", depth)
        _write_matrix(folder / f"frame-{f:06d}.pose.txt", T)
    with pytest.raises(InputError, match="camera-intrinsics.txt: no such file"):
        SevenScenesSequence(folder)
    seq = SevenScenesSequence(folder, intrinsics=K_SMALL)
    assert seq.frames == [3, 4, 6]
    assert [(p.i, p.j) for p in seq.pairs()] == [(3, 4)] and [(p.i, p.j) for p in seq.pairs(2)] == [(4, 6)]
    p = seq.pairs(3)[0]  # frame 6 (source) into frame 3's camera frame (target)
    assert (p.i, p.j) == (3, 6)
    assert np.allclose(p.apply(seq.points(6)), _to_camera(seq.points(6, coords="world"), seq.pose(3)), atol=1e-12)
    with pytest.raises(InputError, match="no frame 5"):
        seq.points(5)
    with pytest.raises(InputError, match="coords"):
        seq.points(3, coords="map")  # type: ignore[arg-type]
    (folder / "frame-000004.pose.txt").write_text("1 0 0\n")
    with pytest.raises(InputError, match="frame-000004.pose.txt: expected a 4x4 pose"):
        seq.pose(4)


# ---------------------------------------------------------------------------------------- real data


def test_3dmatch_gt_log_is_relative_pose_of_info_txt(scene_3dm):
    """gt.log's T_ij equals inv(pose_i) @ pose_j of the .info.txt poses (fragment j -> fragment i).

    Measured on both scenes (506 and 156 pairs): max |T_ij - inv(pose_i) pose_j| = 5.0e-9, the rounding
    of the 9-digit text; inv(pose_j) pose_i, pose_i inv(pose_j) and pose_j inv(pose_i) miss by 0.5 to 8.
    """
    pairs = scene_3dm.gt_pairs()
    assert len(pairs) > 100
    poses = {i: scene_3dm.pose(i) for i in scene_3dm.fragments}
    err = max(np.abs(p.transform - np.linalg.inv(poses[p.i]) @ poses[p.j]).max() for p in pairs)
    assert err < 1e-6
    assert all(p.information is not None and p.information.shape == (6, 6) for p in pairs)
    assert all(p.n == len(scene_3dm) for p in pairs)


def _overlap(target: np.ndarray, source: np.ndarray, radius: float, n: int = 3000, seed: int = 0) -> float:
    """Share of (up to ``n`` random) source points within ``radius`` of the target cloud."""
    rng = np.random.default_rng(seed)
    src = source[rng.choice(len(source), size=min(n, len(source)), replace=False)]
    dist, _ = cKDTree(target).query(src, distance_upper_bound=radius)
    return float(np.mean(dist < radius))


def test_3dmatch_gt_pair_aligns_the_fragments(scene_3dm):
    # Adjacent fragments overlap well: (0, 1) of redkitchen 82 %, (1, 2) of the SUN3D scene 95 % within 5 cm.
    ij = (0, 1) if "redkitchen" in scene_3dm.name else (1, 2)
    pair = next(p for p in scene_3dm.gt_pairs() if (p.i, p.j) == ij)
    target, source = scene_3dm.fragment(pair.i), scene_3dm.fragment(pair.j)
    assert target.shape[1] == 3 and len(target) > 1000 and target.dtype == np.float64
    aligned = _overlap(target, pair.apply(source), 0.05)
    inverse = np.linalg.inv(pair.transform)
    wrong_way = _overlap(target, source @ inverse[:3, :3].T + inverse[:3, 3], 0.05)
    unaligned = _overlap(target, source, 0.05)
    assert aligned > 0.75 and aligned > max(wrong_way, unaligned) + 0.3


def test_7scenes_real_frames(kitchen):
    assert kitchen.frames == list(range(8, 58)) and kitchen.intrinsics == SEVEN_SCENES_INTRINSICS
    depth = read_depth_image(kitchen.depth_path(8))
    assert depth.shape == (480, 640) and 0.05 < np.mean(depth == 0) < 0.2
    cam = kitchen.points(8, stride=4)
    assert 0.5 < cam[:, 2].min() and cam[:, 2].max() < 4.0  # a kitchen seen from 0.8 to 3.5 m
    assert len(kitchen.pairs()) == 49
    # Adjacent frames hardly move; 10 frames apart the poses matter: 92 % of the points lie within 2 cm of
    # the other frame's in the world frame, 59 % without the poses.
    pair = kitchen.pairs(step=10)[0]
    a, b = kitchen.points(pair.i, coords="world", stride=4), kitchen.points(pair.j, coords="world", stride=4)
    posed = _overlap(a, b, 0.02)
    unposed = _overlap(kitchen.points(pair.i, stride=4), kitchen.points(pair.j, stride=4), 0.02)
    assert posed > 0.85 and posed > unposed + 0.2
    dist, _ = cKDTree(a).query(b[::5])
    assert np.median(dist) < 0.015
    expected = _to_camera(kitchen.points(pair.j, coords="world", stride=8), kitchen.pose(pair.i))
    assert np.allclose(pair.apply(kitchen.points(pair.j, stride=8)), expected, atol=1e-9)


def _to_camera(world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    inv = np.linalg.inv(pose)
    return world @ inv[:3, :3].T + inv[:3, 3]
