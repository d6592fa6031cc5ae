import csv
import errno
import importlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from equivreg._files import LOCK_NAME, TMP_SUFFIX
from equivreg.cli import main
from equivreg.data.datasets import OccNetDataset
from equivreg.data.occnet import SHAPE_MARKER, read_occnet_shape
from equivreg.data.prepare import PrepareConfig, prepare
from equivreg.data.shapes import procedural_shape
from equivreg.data.sources import discover
from equivreg.data.watertight import occupancy_iou
from equivreg.errors import InputError

CFG = PrepareConfig(surface_points=1000, query_points=20000, resolution=48)
FAST = PrepareConfig(surface_points=200, query_points=2000, resolution=16)  # for tests of files, not of labels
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
    (out / victim / "points.npz").unlink()  # an incomplete folder,
    (out / victim / SHAPE_MARKER).unlink()  # written by a version before the marker (its meta.json proves it ours)
    killed = out / f".{victim}.abc123{TMP_SUFFIX}"  # the temporary folder of a killed write
    killed.mkdir()
    (killed / SHAPE_MARKER).touch()
    (killed / "pointcloud.npz").write_bytes(b"partial")
    third = prepare(root, out, CFG, workers=1, progress=False)
    assert third.written == [victim] and [p.name for p in out.glob(".*")] == [LOCK_NAME]  # the lock file stays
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


def _files(folder):
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_prepare_touches_only_what_it_wrote(tmp_path, mesh_folder):
    root, shapes = mesh_folder
    out = tmp_path / "out"
    for folder in (out / ".my.data", out / "mug_0000"):  # a hidden folder, a folder named like a shape
        folder.mkdir(parents=True)
        (folder / "thesis.tex").write_text("years of work")
    (out / "notes.txt").write_text("mine")
    before = _files(out)
    for _ in range(2):  # a fresh run, and a resumed one
        report = prepare(root, out, FAST, workers=1, progress=False)
        assert f"{out / 'mug_0000'} exists and was not written by equivreg prepare" in dict(report.rejected)["mug_0000"]
        assert sorted(report.written + report.skipped) == sorted(set(shapes) - {"mug_0000"})
        assert before.items() <= _files(out).items()
    assert "mug_0000" not in (out / "train.lst").read_text().split()


def test_prepare_refuses_to_overwrite_lists_it_did_not_write(tmp_path, mesh_folder):
    root, _ = mesh_folder
    out = tmp_path / "out"
    out.mkdir()
    (out / "train.lst").write_text("chair_0001\n")  # an OccNet category folder, say
    with pytest.raises(InputError, match="train.lst not written by equivreg prepare"):
        prepare(root, out, FAST, workers=1, progress=False)
    assert {k: v for k, v in _files(out).items() if k != Path(LOCK_NAME)} == {Path("train.lst"): b"chair_0001\n"}  # + its own lock


def test_output_errors_are_one_line_input_errors(tmp_path, mesh_folder, monkeypatch):
    root, _ = mesh_folder
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(InputError, match="file exists and is not a folder"):
        prepare(root, tmp_path / "file", FAST, workers=1, progress=False)

    def disk_full(folder, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(folder))

    monkeypatch.setattr(importlib.import_module("equivreg.data.prepare"), "write_occnet_shape", disk_full)
    with pytest.raises(InputError, match=r"out/\S+: cannot write \(No space left on device\)"):
        prepare(root, tmp_path / "out", FAST, workers=1, progress=False)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="file permissions do not bind root")
def test_an_unwritable_out_is_an_input_error(tmp_path, mesh_folder):
    root, _ = mesh_folder
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    with pytest.raises(InputError, match=r"locked/out: cannot write \(Permission denied\)"):
        prepare(root, locked / "out", FAST, workers=1, progress=False)


def test_lists_and_settings_are_renamed_into_place(tmp_path, mesh_folder, monkeypatch):
    root, _ = mesh_folder
    renamed, real_replace = [], os.replace
    monkeypatch.setattr(os, "replace", lambda src, dst: (renamed.append(Path(dst).name), real_replace(src, dst)))
    prepare(root, tmp_path / "out", FAST, workers=1, progress=False)
    assert {"prepare_config.json", "rejected.csv", "train.lst", "test.lst"} <= set(renamed)


def _proc_stat(pid):
    """``(state, parent pid)`` of a live process, from /proc; None when it is gone or a zombie."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return None if fields[0] in "ZX" else (fields[0], int(fields[1]))


def _workers_of(parent):
    """Pids of the multiprocessing workers ``parent`` has spawned."""
    found = set()
    for proc in Path("/proc").glob("[0-9]*"):
        stat = _proc_stat(proc.name)
        try:
            if stat and stat[1] == parent and b"spawn_main" in (proc / "cmdline").read_bytes():
                found.add(int(proc.name))
        except OSError:
            continue
    return found


def _kill_and_watch(proc, workers, seconds=5.0):
    """SIGKILL ``proc``; the ``workers`` still alive ``seconds`` later (which are then killed too)."""
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + seconds
    while any(_proc_stat(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    alive = {w for w in workers if _proc_stat(w)}
    for w in alive:  # do not leave them computing for nobody when the test fails
        os.kill(w, signal.SIGKILL)
    return alive


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="watches processes through /proc")
def test_workers_die_with_a_killed_prepare(tmp_path):
    out = tmp_path / "out"
    script = "import sys; from equivreg.data.prepare import PrepareConfig as C, prepare; prepare('procedural:64', sys.argv[1], C(query_points=1_000_000), workers=2, progress=False)"
    proc = subprocess.Popen([sys.executable, "-c", script, str(out)])
    try:
        deadline = time.monotonic() + 120
        while not (len(workers := _workers_of(proc.pid)) == 2 and any(out.glob("*/points.npz"))):  # both at work
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
    finally:
        alive = _kill_and_watch(proc, _workers_of(proc.pid))
    assert len(workers) == 2 and not alive


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="watches processes through /proc")
def test_the_portable_watch_ends_an_orphaned_worker():
    script = textwrap.dedent("""
        import concurrent.futures, multiprocessing, os, time
        from equivreg.data.prepare import _exit_with_parent
        spawn = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(1, mp_context=spawn, initializer=_exit_with_parent) as pool:
            print(pool.submit(os.getpid).result(), flush=True)
            pool.submit(time.sleep, 60)
            time.sleep(60)
    """)
    with subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True) as proc:
        line = proc.stdout.readline().strip()  # the worker's pid, once it runs
        alive = _kill_and_watch(proc, {int(line)} if line else set())
    assert line and not alive


def test_a_second_prepare_on_one_folder_is_refused(tmp_path):
    """Two prepare runs on one --out would clean each other's temporary folders: the second is refused."""
    import fcntl

    out = tmp_path / "out"
    out.mkdir()
    with open(out / LOCK_NAME, "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        held.write("4242\n")
        held.flush()
        with pytest.raises(InputError, match=r"in use by another equivreg prepare \(pid 4242\)"):
            prepare("procedural:2", out, CFG, workers=1, progress=False)
