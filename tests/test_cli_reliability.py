"""The CLI's promises under bad input and interruption: exit 2 with one line, partial results kept,
nothing of the user's overwritten."""

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from equivreg import cli
from equivreg.cli import main

from .conftest import asymmetric_cloud, rotated

EXE = str(Path(sys.executable).with_name("equivreg"))


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if not ln.startswith("equivreg: warning")]
    assert len(lines) == 1 and lines[0].startswith("equivreg: error: "), err
    return lines[0]


def write_pairs(tmp_path: Path, n: int, missing_at: int | None = None) -> Path:
    rows = ["source,target"]
    for i in range(n):
        P = asymmetric_cloud(150, seed=i)
        np.save(tmp_path / f"s{i}.npy", P)
        np.save(tmp_path / f"t{i}.npy", rotated(P, seed=10 + i)[0])
        rows.append(f"s{i}.npy,{'gone' if i == missing_at else 't'}{i}.npy")
    (tmp_path / "pairs.csv").write_text("\n".join(rows) + "\n")
    return tmp_path / "pairs.csv"


def test_a_bad_pair_is_reported_with_its_line_and_the_others_still_register(tmp_path, capsys):
    csv_path = write_pairs(tmp_path, 4, missing_at=2)  # the CSV's line 4 names a missing file
    code, out, err = run(capsys, "register", "--pairs", str(csv_path), "--json", "--weights", "init:tiny", "--batch", "2")
    records = [json.loads(line) for line in out.splitlines()]
    assert code == 2 and [r["line"] for r in records] == [2, 3, 4, 5]
    assert "error" in records[2] and "gone2.npy" in records[2]["error"] and "no such file" in records[2]["error"]
    assert all("rotation" in r and "error" not in r for i, r in enumerate(records) if i != 2)
    assert f"{csv_path}: line 4:" in err and "1 of 4 pairs failed" in err
    code, out, _ = run(capsys, "register", "--pairs", str(csv_path), "--weights", "init:tiny")
    lines = out.splitlines()
    assert code == 2 and len(lines) == 4 and "error:" in lines[2] and "angle=" in lines[0] and "fitness=" in lines[3]


def test_killed_pairs_run_leaves_only_complete_lines(tmp_path):
    csv_path = write_pairs(tmp_path, 12)
    proc = subprocess.Popen([EXE, "register", "--pairs", str(csv_path), "--json", "--weights", "init:tiny", "--batch", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    first = proc.stdout.readline()  # one pair done: kill it in the middle of the others
    proc.send_signal(signal.SIGKILL)
    rest = proc.stdout.read()
    proc.wait(timeout=30)
    lines = (first + rest).decode().splitlines()
    assert 1 <= len(lines) < 12
    assert all(set(json.loads(line)) >= {"line", "rotation", "translation"} for line in lines)


def test_bad_arguments_and_inputs_exit_2_with_one_line(tmp_path, capsys):
    P = asymmetric_cloud(200)
    np.save(tmp_path / "s.npy", P)
    np.save(tmp_path / "t.npy", rotated(P, seed=1)[0])
    np.save(tmp_path / "huge.npy", P * 1e300)
    s, t = str(tmp_path / "s.npy"), str(tmp_path / "t.npy")
    for argv, message in [
        ([s, t, "--points", "5"], "points must be at least 21"),
        ([str(tmp_path / "huge.npy"), t], "rescale"),
        ([s, t, "--output", s], "overwrite an input"),
        ([s, t, "--output", str(tmp_path / "no" / "a.ply")], "does not exist"),
        ([s, t, "--device", "tpu:7"], "device"),
    ]:
        code, out, err = run(capsys, "register", *argv, "--weights", "init:tiny")
        assert code == 2 and message in one_error_line(err), (argv, err)
    assert np.array_equal(np.load(s), P)  # the input named as --output is untouched


def test_bad_input_is_reported_before_the_model_loads(tmp_path, capsys, monkeypatch):
    def no_model(*args, **kwargs):
        raise AssertionError("the model was loaded before the inputs were checked")

    monkeypatch.setattr(cli, "load_model", no_model)
    np.save(tmp_path / "t.npy", asymmetric_cloud(100))
    code, _, err = run(capsys, "register", str(tmp_path / "missing.ply"), str(tmp_path / "t.npy"))
    assert code == 2 and "no such file" in one_error_line(err)


def test_output_written_whole_and_only_by_name(tmp_path, capsys):
    P = asymmetric_cloud(300, seed=2)
    Q, R, t = rotated(P, seed=3)
    np.save(tmp_path / "s.npy", P)
    np.save(tmp_path / "t.npy", Q)
    out_path = tmp_path / "aligned.ply"
    code, _, err = run(capsys, "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--output", str(out_path),
                       "--weights", "init:tiny")
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["aligned.ply", "s.npy", "t.npy"]  # no temporary left


def test_benchmark_with_a_missing_data_folder_exits_2(capsys, monkeypatch):
    monkeypatch.setenv("EQUIVREG_DATA", "/nonexistent/equivreg-data")
    code, _, err = run(capsys, "benchmark", "3dmatch", "--limit", "1", "--methods", "pca")
    assert code == 2 and "EQUIVREG_DATA=/nonexistent/equivreg-data" in one_error_line(err)


def test_closed_stdout_is_no_traceback(tmp_path):
    P = asymmetric_cloud(200)
    np.save(tmp_path / "s.npy", P)
    np.save(tmp_path / "t.npy", rotated(P, seed=1)[0])
    proc = subprocess.Popen([EXE, "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--weights", "init:tiny"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # the reader is gone before anything is printed (as `| head -c 0`)
    err = proc.stderr.read()
    assert proc.wait(timeout=300) == 2
    assert "Traceback" not in err and "Exception ignored" not in err and "output closed" in err


def test_plot_draws_before_and_after(tmp_path, capsys):
    P = asymmetric_cloud(300, seed=4)
    np.save(tmp_path / "s.npy", P)
    np.save(tmp_path / "t.npy", rotated(P, seed=5)[0])
    picture = tmp_path / "fit.png"
    code, out, err = run(capsys, "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--plot", str(picture),
                         "--weights", "init:tiny")
    assert code == 0, err
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"picture written to {picture}" in out
    code, _, err = run(capsys, "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--plot", str(tmp_path / "fit.jpg"))
    assert code == 2 and "ending in .png" in one_error_line(err)


def test_output_of_a_mesh_is_the_moved_mesh(tmp_path, capsys):
    import trimesh

    from equivreg.data import procedural_mesh

    mesh = procedural_mesh("blob", seed=6)
    mesh.export(tmp_path / "m.off")
    moved, R, t = rotated(np.asarray(mesh.vertices), seed=7)
    np.save(tmp_path / "t.npy", np.asarray(mesh.vertices) @ R.T + t)
    code, out, err = run(capsys, "register", str(tmp_path / "m.off"), str(tmp_path / "t.npy"), "--output", str(tmp_path / "a.obj"),
                         "--json", "--weights", "init:tiny")
    assert code == 0, err
    T = np.asarray(json.loads(out)["transformation"])
    written = trimesh.load(tmp_path / "a.obj", process=False)
    assert len(written.faces) == len(mesh.faces)
    assert np.allclose(written.vertices, np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    code, _, err = run(capsys, "register", str(tmp_path / "t.npy"), str(tmp_path / "m.off"), "--output", str(tmp_path / "a.obj"))
    assert code == 2 and "PLY cloud" in one_error_line(err)  # a cloud source writes a cloud


def test_rows_with_nan_are_dropped_with_a_warning(tmp_path, capsys):
    P = asymmetric_cloud(200, seed=8)
    holes = P.copy()
    holes[::10] = np.nan  # an organised depth-camera cloud: invalid pixels as NaN rows
    np.save(tmp_path / "s.npy", holes)
    np.save(tmp_path / "t.npy", rotated(P, seed=9)[0])
    code, out, err = run(capsys, "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--json", "--weights", "init:tiny")
    assert code == 0 and "dropped 20 of 200 points with NaN or Inf" in err
    assert json.loads(out)["points"][0] == 180


def test_a_row_that_cannot_be_registered_does_not_stop_the_others(tmp_path, capsys):
    csv_path = write_pairs(tmp_path, 3)
    np.save(tmp_path / "t1.npy", np.outer(np.linspace(0, 1, 60), [1, 2, 3]))  # row 2 (CSV line 3): a collinear cloud
    code, out, err = run(capsys, "register", "--pairs", str(csv_path), "--json", "--weights", "init:tiny", "--batch", "3")
    records = [json.loads(line) for line in out.splitlines()]
    assert code == 2 and [r["line"] for r in records] == [2, 3, 4]
    assert "collinear" in records[1]["error"] and "rotation" in records[0] and "rotation" in records[2]


def test_unwritable_outputs_are_one_line_errors(tmp_path, capsys):
    P = asymmetric_cloud(200)
    np.save(tmp_path / "s.npy", P)
    np.save(tmp_path / "t.npy", rotated(P, seed=1)[0])
    (tmp_path / "taken.png").mkdir()
    code, _, err = run(capsys, "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--plot", str(tmp_path / "taken.png"))
    assert code == 2 and "names a folder" in one_error_line(err)
    code, _, err = run(capsys, "benchmark", "modelnet-noise", "--limit", "1", "--angles", "0", "--methods", "pca",
                       "--json", str(tmp_path / "missing" / "r.json"))
    assert code == 2 and "r.json" in one_error_line(err) and "does not exist" in err  # at once, before any pair
