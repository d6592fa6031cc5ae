import csv
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from equivreg.cli import main
from equivreg.data.datasets import OccNetDataset
from equivreg.data.occnet import read_occnet_shape
from equivreg.data.prepare import PrepareConfig, prepare
from equivreg.data.shapes import procedural_shape
from equivreg.data.sources import discover
from equivreg.data.watertight import occupancy_iou

CFG = PrepareConfig(surface_points=1000, query_points=20000, resolution=48)
FAMILIES = ["mug", "torus-knobs", "box-stack", "capsule-chain"]


@pytest.fixture
def mesh_folder(tmp_path):
    """A ModelNet-style release folder of watertight procedural meshes with known exact solids."""
    root = tmp_path / "meshes"
    shapes = {}
    for i, family in enumerate(FAMILIES):
        split = "train" if i < 3 else "test"
        folder = root / family / split
        folder.mkdir(parents=True)
        shape = procedural_shape(family, seed=i)
        shape.mesh.export(folder / f"{family}_{i:04d}.{'off' if i % 2 else 'obj'}")
        shapes[f"{family}_{i:04d}"] = shape
    return root, shapes


def test_prepare_labels_agree_with_the_exact_inside_test(tmp_path, mesh_folder):
    root, shapes = mesh_folder
    out = tmp_path / "out"
    report = prepare(root, out, CFG, workers=1, progress=False)
    assert sorted(report.written) == sorted(shapes) and not report.rejected and not report.repaired
    for name, shape in shapes.items():
        rec = read_occnet_shape(out / name)
        exact = shape.contains(rec.queries * rec.scale + rec.loc)  # back to the mesh file's frame
        assert occupancy_iou(rec.occupancy, exact) >= 0.95, name
        meta = json.loads((out / name / "meta.json").read_text())
        assert meta["category"] == name.rsplit("_", 1)[0] and meta["split"] in ("train", "test")
        assert np.abs(rec.surface).max() <= 0.5 + 1e-6  # OccNet normalisation, padding 0
    assert (out / "train.lst").read_text().split() == sorted(n for n in shapes if not n.startswith("capsule"))
    assert len(OccNetDataset(out, split="test")) == 1


def test_prepare_resumes_and_reports_rejects(tmp_path, mesh_folder):
    root, shapes = mesh_folder
    (root / "junk").mkdir()
    (root / "junk" / "broken.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")  # truncated file
    plane = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
    plane.export(root / "junk" / "plane.obj")
    out = tmp_path / "out"
    first = prepare(root, out, CFG, workers=2, progress=False)  # worker processes
    assert len(first.written) == len(shapes)
    rejected = dict(first.rejected)
    assert set(rejected) == {"broken", "plane"} and all(rejected.values())
    rows = list(csv.reader(open(out / "rejected.csv")))
    assert rows[0] == ["name", "reason"] and {r[0] for r in rows[1:]} == {"broken", "plane"}
    again = prepare(root, out, CFG, workers=1, progress=False)
    assert not again.written and sorted(again.skipped) == sorted(shapes)
    victim = next(iter(shapes))
    (out / victim / "points.npz").unlink()  # an incomplete folder
    (out / f".{victim}.abc123").mkdir()  # the temporary folder of a killed write
    (out / f".{victim}.abc123" / "pointcloud.npz").write_bytes(b"partial")
    third = prepare(root, out, CFG, workers=1, progress=False)
    assert third.written == [victim] and not list(out.glob(".*"))
    assert len(OccNetDataset(out)) == len(shapes)


def test_voxel_grids_become_watertight_shapes(tmp_path):
    n = 32
    idx = np.indices((n, n, n)).transpose(1, 2, 3, 0) - (n - 1) / 2
    ball = (np.linalg.norm(idx / [10.0, 7.0, 5.0], axis=-1) < 1).astype(np.uint8)  # an ellipsoid
    grids = np.stack([ball, np.zeros_like(ball)])
    np.savez_compressed(tmp_path / "vox.npz", X_train=grids, y_train=np.array([2, 3]))
    shapes = discover(tmp_path / "vox.npz")
    assert [s.category for s in shapes] == ["chair", "desk"]
    out = tmp_path / "out"
    report = prepare(tmp_path / "vox.npz", out, CFG, workers=1, progress=False)
    assert len(report.written) == 1 and "empty" in report.rejected[0][1]
    rec = read_occnet_shape(out / report.written[0])
    index_frame = rec.queries * rec.scale + rec.loc  # voxel-index coordinates of the grid
    exact = np.linalg.norm((index_frame - (n - 1) / 2) / [10.0, 7.0, 5.0], axis=-1) < 1
    assert occupancy_iou(rec.occupancy, exact) > 0.9  # the voxel staircase costs a little


def test_prepare_cli(tmp_path, mesh_folder, capsys):
    root, shapes = mesh_folder
    code = main(["prepare", str(root), "--out", str(tmp_path / "o"), "--surface-points", "500", "--query-points", "2000", "--workers", "1"])
    out, err = capsys.readouterr()
    assert code == 0 and f"{len(shapes)} written" in out
    code = main(["prepare", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert code == 2 and "no such file or folder" in capsys.readouterr().err
    code = main(["prepare", str(root), "--out", str(tmp_path / "o"), "--padding", "1.5"])
    assert code == 2 and "padding" in capsys.readouterr().err
    code = main(["prepare", str(root), "--out", str(tmp_path / "o"), "--query-points", "999"])
    assert code == 2 and "prepared with other settings" in capsys.readouterr().err
    code = main(["prepare", "procedural:abc", "--out", str(tmp_path / "p")])
    assert code == 2 and "procedural:N" in capsys.readouterr().err


def test_modelnet10_voxels_are_usable_training_data(tmp_path, shared_data):
    out = tmp_path / "mn10"
    report = prepare(shared_data / "modelnet10_voxels" / "modelnet10_vox32.npz", out, CFG, workers=1, limit=3, progress=False)
    assert len(report.written) + len(report.rejected) == 3 and report.written
    ds = OccNetDataset(out, split="train")
    rec = ds[0]
    assert rec.category in ("bathtub", "bed", "chair", "desk", "dresser", "monitor", "night_stand", "sofa", "table", "toilet")
    assert 0.01 < rec.occupancy.mean() < 0.8


SH3D = Path("/usr/share/sweethome3d/furniture")


@pytest.mark.skipif(not SH3D.is_dir(), reason="apt package sweethome3d-furniture not installed")
def test_sweethome3d_furniture_is_usable_training_data(tmp_path):
    shapes = discover(SH3D)
    assert len(shapes) > 800 and len({s.name for s in shapes}) == len(shapes)
    cats = {s.category for s in shapes}
    assert {"Bathroom", "Kitchen"} & cats
    archive = sorted(SH3D.glob("*.sh3f"))[0]
    report = prepare(archive, tmp_path / "sh3d", CFG, workers=1, limit=2, progress=False)
    assert len(report.written) == 2, report.rejected
    rec = OccNetDataset(tmp_path / "sh3d")[0]
    assert rec.category and 0.0005 < rec.occupancy.mean() < 0.8  # an office chair is mostly thin parts
