import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from equivreg.cli import main
from equivreg.data import procedural_mesh
from equivreg.geometry import random_rotation, rotation_error_deg
from equivreg.io import read_points

from .conftest import asymmetric_cloud, rotated
from .test_io import POINT_FORMATS, write_points

JSON_KEYS = {"source", "target", "transformation", "rotation", "translation", "quaternion", "fitness", "inlier_rmse", "seconds",
             "hypothesis", "fit", "runner_up", "ambiguous", "encoded", "judged"}


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def err_deg(R_est, R):
    return float(rotation_error_deg(torch.as_tensor(np.asarray(R_est)), torch.as_tensor(R)))


@pytest.mark.parametrize("suffix", POINT_FORMATS)
def test_register_round_trip_in_every_point_format(tmp_path, capsys, suffix):
    P = asymmetric_cloud(400, seed=3)
    Q, R, t = rotated(P, seed=4)
    src, tgt = write_points(tmp_path / f"s{suffix}", P), write_points(tmp_path / f"t{suffix}", Q)
    code, out, err = run(capsys, "register", str(src), str(tgt), "--json", "--weights", "init:tiny")
    assert code == 0, err
    rec = json.loads(out)
    assert set(rec) >= JSON_KEYS and rec["source"] == str(src)
    assert np.asarray(rec["rotation"]).shape == (3, 3) and len(rec["quaternion"]) == 4
    assert err_deg(rec["rotation"], R) < 1e-3
    assert np.abs(np.asarray(rec["translation"]) - t).max() < 1e-4


@pytest.mark.parametrize("suffix", [".off", ".obj", ".stl", ".ply"])
def test_register_accepts_meshes(tmp_path, capsys, suffix):
    mesh = procedural_mesh("superellipsoid", seed=2)
    path = tmp_path / f"m{suffix}"
    mesh.export(path)
    code, out, err = run(capsys, "register", str(path), str(path), "--json", "--weights", "init:tiny")
    assert code == 0, err
    # the same file is sampled once: the identity, exactly
    assert err_deg(json.loads(out)["rotation"], np.eye(3)) < 1e-6


def test_text_output_and_aligned_ply(tmp_path, capsys):
    P = asymmetric_cloud(300)
    Q, R, t = rotated(P, seed=5)
    np.save(tmp_path / "s.npy", P)
    np.save(tmp_path / "t.npy", Q)
    out_ply = tmp_path / "aligned.ply"
    code, out, err = run(capsys, "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--weights", "init:tiny", "--output", str(out_ply))
    assert code == 0, err
    assert "rotation R" in out and "fitness" in out and f"written to {out_ply}" in out
    aligned = read_points(out_ply)
    assert np.abs(aligned - (P @ R.T + t)).max() < 1e-5
    assert "refine fast)" in out  # 300 points: no ICP on every point
    assert "features: not computed" in out  # well-defined principal frames
    code, out, err = run(capsys, "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--weights", "init:tiny",
                         "--features", "always", "--json")
    assert code == 0, err
    rec = json.loads(out)
    assert rec["encoded"] is True and len(rec["singular_values"]) == 3 and err_deg(rec["rotation"], R) < 1e-4


def test_text_output_says_when_the_default_finished_by_icp(tmp_path, capsys):
    P = asymmetric_cloud(2000)
    np.save(tmp_path / "s.npy", P)
    np.save(tmp_path / "t.npy", rotated(P, seed=5)[0])
    code, out, err = run(capsys, "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--weights", "init:tiny")
    assert code == 0, err
    assert "refine fast, then ICP on every point)" in out


def make_pairs_csv(tmp_path, clouds):
    rows = ["source,target"]
    truth = []
    for i, P in enumerate(clouds):
        Q, R, t = rotated(P, seed=10 + i)
        np.save(tmp_path / f"s{i}.npy", P)
        write_points(tmp_path / f"t{i}.xyz", Q)
        rows.append(f"s{i}.npy,t{i}.xyz")  # relative to the CSV's folder
        truth.append((R, t))
    (tmp_path / "pairs.csv").write_text("\n".join(rows) + "\n")
    return tmp_path / "pairs.csv", truth


def test_pairs_csv_keeps_input_order(tmp_path, capsys):
    csv_path, truth = make_pairs_csv(tmp_path, [asymmetric_cloud(200 + 50 * i, seed=i) for i in range(4)])
    code, out, err = run(capsys, "register", "--pairs", str(csv_path), "--json", "--weights", "init:tiny")
    assert code == 0, err
    records = [json.loads(line) for line in out.splitlines()]
    assert [Path(r["source"]).name for r in records] == [f"s{i}.npy" for i in range(4)]
    for rec, (R, t) in zip(records, truth):
        assert err_deg(rec["rotation"], R) < 1e-3 and np.abs(np.asarray(rec["translation"]) - t).max() < 1e-4
    code, out, _ = run(capsys, "register", "--pairs", str(csv_path), "--weights", "init:tiny")
    assert code == 0 and len(out.splitlines()) == 4 and "fitness=" in out


def test_rotated_copies_of_real_shapes(tmp_path, capsys, shared_data):
    """ModelNet40 subset: 10,000-point real shapes, rotated at any angle and translated, via --pairs."""
    root = shared_data / "modelnet40_normal_resampled_subset"
    files = sorted(root.glob("*/*.txt"))[::25][:6]
    if not files:
        pytest.skip("ModelNet40 subset not found")
    rows, truth = ["source,target"], []
    for i, f in enumerate(files):
        P = read_points(f)
        Q, R, t = rotated(P, seed=20 + i)
        write_points(tmp_path / f"t{i}.ply", Q)
        rows.append(f"{f},t{i}.ply")
        truth.append((R, t))
    (tmp_path / "pairs.csv").write_text("\n".join(rows) + "\n")
    code, out, err = run(capsys, "register", "--pairs", str(tmp_path / "pairs.csv"), "--json", "--weights", "init:small")
    assert code == 0, err
    records = [json.loads(line) for line in out.splitlines()]
    errors = [err_deg(r["rotation"], R) for r, (R, _) in zip(records, truth)]
    assert np.mean(errors) <= 1e-3, errors
    assert max(np.abs(np.asarray(r["translation"]) - t).max() for r, (_, t) in zip(records, truth)) <= 1e-4


def bad_inputs(tmp_path):
    good = tmp_path / "good.npy"
    np.save(good, asymmetric_cloud(100))
    cases = {}
    cases["missing"] = (tmp_path / "missing.ply", "no such file")
    (tmp_path / "empty.ply").write_bytes(b"")
    cases["empty"] = (tmp_path / "empty.ply", "the file is empty")
    (tmp_path / "garbage.ply").write_bytes(b"ply\ngarbage\x00\xff")
    cases["unreadable"] = (tmp_path / "garbage.ply", "cannot read PLY")
    np.save(tmp_path / "nan.npy", np.full((50, 3), np.nan))  # rows with NaN are dropped (with a warning): here all of them
    cases["nan"] = (tmp_path / "nan.npy", "NaN or Inf")
    np.save(tmp_path / "few.npy", asymmetric_cloud(10))
    cases["too few"] = (tmp_path / "few.npy", "10 points; the encoder needs at least 21")
    np.save(tmp_path / "shape.npy", np.zeros((30, 2)))
    cases["wrong shape"] = (tmp_path / "shape.npy", r"shape \[N, 3\]")
    np.save(tmp_path / "line.npy", np.outer(np.linspace(0, 1, 50), [1, 2, 3]))
    cases["collinear"] = (tmp_path / "line.npy", "collinear")
    np.save(tmp_path / "point.npy", np.full((50, 3), 2.0))
    cases["coincident"] = (tmp_path / "point.npy", "coincide")
    return good, cases


def test_every_bad_input_exits_2_with_one_line(tmp_path, capsys):
    good, cases = bad_inputs(tmp_path)
    for name, (path, message) in cases.items():
        for argv in (["register", str(path), str(good)], ["register", str(good), str(path)]):
            code, out, err = run(capsys, *argv, "--weights", "init:tiny")
            lines = [ln for ln in err.splitlines() if not ln.startswith("equivreg: warning")]
            assert code == 2, (name, err)
            assert len(lines) == 1 and lines[0].startswith("equivreg: error: "), (name, err)
            assert str(path) in lines[0] and __import__("re").search(message, lines[0]), (name, lines[0])
            assert out == ""


def test_usage_errors_exit_2(tmp_path, capsys):
    good, _ = bad_inputs(tmp_path)
    for argv, message in [
        (["register", str(good)], "needs SOURCE and TARGET"),
        (["register", "--pairs", str(tmp_path / "none.csv")], "no such file"),
        (["register", str(good), str(good), "--pairs", "x.csv"], "not both"),
        (["register", str(good), str(good), "--weights", "nonsense"], "unknown weights"),
        (["register", str(good), str(good), "--weights", "tiny", "--descriptors", "learned"], "no local descriptor network"),
    ]:
        code, _, err = run(capsys, *argv)
        assert code == 2 and message in err, (argv, err)
    (tmp_path / "bad.csv").write_text("a,b\nx,y\n")
    code, _, err = run(capsys, "register", "--pairs", str(tmp_path / "bad.csv"))
    assert code == 2 and "columns 'source' and 'target'" in err
    for argv in (["--points", "many"], ["--points", "-3"], ["--seed", "-1"], ["--votes", "0"], ["--batch", "0"], ["--descriptors", "shot"]):
        with pytest.raises(SystemExit) as info:  # argparse: usage and one error line, exit 2
            main(["register", str(good), str(good), *argv])
        assert info.value.code == 2
        assert "Traceback" not in capsys.readouterr().err


def test_register_takes_the_descriptor_choice(tmp_path, capsys):
    good, _ = bad_inputs(tmp_path)
    for choice in ("learned", "fpfh", "auto"):  # init: weights carry untrained learned descriptors
        code, out, err = run(capsys, "register", str(good), str(good), "--weights", "init:tiny", "--descriptors", choice, "--json")
        assert code == 0 and json.loads(out)["fitness"] > 0.99, (choice, err)


def test_demo_runs(capsys):
    code, out, err = run(capsys, "demo", "--weights", "init:tiny", "--trials", "1", "--points", "128")
    assert code == 0, err
    assert "rotated copy" in out and "180" in out and "all shapes" in out and "exact for rotated copies only" in out
    code, out, err = run(capsys, "demo", "--weights", "init:tiny", "--trials", "1", "--points", "128", "--conditions", "noise,resample")
    assert code == 0 and "noise 0.01" in out and "resampled" in out and "rotated copy" not in out
    code, _, err = run(capsys, "demo", "--conditions", "fog")
    assert code == 2 and "unknown demo conditions" in err


def test_console_script_separates_stdout_and_stderr(tmp_path):
    P = asymmetric_cloud(200)
    np.save(tmp_path / "s.npy", P)
    np.save(tmp_path / "t.npy", rotated(P, seed=1)[0])
    exe = Path(sys.executable).with_name("equivreg")
    proc = subprocess.run(
        [str(exe), "register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--json", "--weights", "init:tiny"],
        capture_output=True, text=True, timeout=300, env={**os.environ, "PYTHONWARNINGS": "default"},
    )
    assert proc.returncode == 0, proc.stderr
    assert set(json.loads(proc.stdout)) >= JSON_KEYS  # stdout is pure JSON
    assert "untrained" in proc.stderr and "warning" in proc.stderr  # the untrained-model notice goes to stderr
    proc = subprocess.run([str(exe), "register", str(tmp_path / "nope.ply"), str(tmp_path / "t.npy")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "no such file" in proc.stderr


def test_register_warns_when_a_symmetric_shape_makes_the_pose_ambiguous(tmp_path, capsys):
    rng = np.random.default_rng(30)
    d = rng.normal(size=(2000, 3))
    ellipsoid = d / np.linalg.norm(d, axis=1, keepdims=True) * [3.0, 2.0, 1.0]  # 180° turns about its axes fit as well
    np.save(tmp_path / "e1.npy", ellipsoid[:1000])
    np.save(tmp_path / "e2.npy", rotated(ellipsoid[1000:], seed=31)[0])
    P = asymmetric_cloud(600, seed=32)
    np.save(tmp_path / "a1.npy", P)
    np.save(tmp_path / "a2.npy", rotated(P, seed=33)[0])
    code, out, err = run(capsys, "register", str(tmp_path / "e1.npy"), str(tmp_path / "e2.npy"), "--weights", "init:tiny")
    angle = float(out.split("runner-up pose: ")[1].split(" deg")[0])
    assert code == 0 and "ambiguous" in err and angle > 170.0
    code, out, err = run(capsys, "register", str(tmp_path / "a1.npy"), str(tmp_path / "a2.npy"), "--json", "--weights", "init:tiny")
    rec = json.loads(out)
    assert code == 0 and "ambiguous" not in err and rec["ambiguous"] is False
    assert rec["runner_up"] is None or rec["runner_up"]["fit_ratio"] < 0.5  # None: the other poses were pruned
