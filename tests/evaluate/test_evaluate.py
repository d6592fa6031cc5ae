import json

import numpy as np
import pytest

from equivreg.cli import main
from equivreg.evaluate import METHODS, SUITES, make_cases, modified_chamfer, rotation_errors, run_suite, summarize, translation_errors
from equivreg.evaluate.methods import pca, run_method
from equivreg.evaluate.report import format_suite


def rot_z(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def test_metrics_against_hand_computed_cases():
    errs = rotation_errors(np.stack([rot_z(10), rot_z(179.9), np.eye(3)]), np.stack([np.eye(3), np.eye(3), np.eye(3)]))
    assert np.allclose(errs, [10.0, 179.9, 0.0], atol=1e-9)
    assert np.allclose(translation_errors(np.array([[3.0, 4, 0]]), np.zeros((1, 3))), [5.0])
    s = summarize([0.5, 2.0, 7.0, 30.0], [0.0, 1.0, 0.0, 1.0], [0.1, 0.1, 0.1, 0.5], [True, True, False, False])
    assert s == {"mean_deg": 9.875, "median_deg": 4.5, "recall_1deg": 0.25, "recall_5deg": 0.5, "recall_10deg": 0.75,
                 "translation_err": 0.5, "chamfer": 0.2, "recall_chamfer": 0.5, "n": 4}
    # Chamfer: a symmetric shape turned onto itself scores 0 though its rotation error is 90°
    square = np.array([[1.0, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]])
    turned = square @ rot_z(90).T
    assert modified_chamfer(turned, square, square, turned) == pytest.approx(0.0, abs=1e-24)
    # a wrong estimate (shifted by 1) costs in both terms: 1² from each direction
    shifted = square + [0, 0, 1.0]
    assert modified_chamfer(shifted, square, square, shifted) == pytest.approx(2.0)
    # the second term follows the estimate: target points far from the moved clean source
    assert modified_chamfer(square, square, square, shifted) == pytest.approx(1.0)


def test_pca_baseline_recovers_an_asymmetric_rotation():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(500, 3)) * [3.0, 2.0, 1.0]
    p[:, 0] += 0.5 * p[:, 1] ** 2  # skewed along the axes: the signs are determined
    R = rot_z(150) @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    T = pca(p, p @ R.T + 2.0)
    assert rotation_errors(T[None, :3, :3], R[None])[0] < 1.0
    assert np.allclose(T[:3, 3], 2.0, atol=1e-9)  # centroids: t = mean(target) − R·mean(source)


@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_runs_and_is_good_on_an_easy_pair(name):
    rng = np.random.default_rng(1)
    p = rng.normal(size=(400, 3)) * [1.0, 0.6, 0.3]
    p[:, 0] += 0.4 * p[:, 1] ** 2
    R = rot_z(10)
    estimates, sec = run_method(name, [(p, p @ R.T + [0.05, 0, 0])], {"model": "init:tiny"})
    transforms = estimates.transforms
    assert transforms[0].shape == (4, 4) and sec > 0
    assert (estimates.reliable is not None) == name.startswith("equivreg")  # only equivreg says when it failed
    assert rotation_errors(transforms[0][None, :3, :3], R[None])[0] < 5.0  # 10° from a copy: all succeed


@pytest.mark.parametrize("suite", SUITES)
def test_every_suite_runs_on_a_tiny_subset(suite, shared_data):
    res = run_suite(suite, methods=None if suite == "ablation-neighbours" else ("equivreg", "pca"), angles=(0.0, 180.0),
                    limit=1, weights="init:tiny", progress=False)
    assert res["suite"] == suite and res["dataset"] and res["results"]
    for r in res["results"]:
        assert set(r) >= {"method", "max_angle", "mean_deg", "median_deg", "recall_1deg", "recall_5deg", "recall_10deg",
                          "translation_err", "chamfer", "recall_chamfer", "seconds_per_pair", "n"}
        assert ("registration_recall" in r and "recall_re15_te30" in r and len(r["rmse"]) == r["n"]) == (suite == "3dmatch")
        assert ("flag_catches" in r and "flag_false" in r) == r["method"].startswith("equivreg")
    assert "mean rotation error" in format_suite(res) and "recall Chamfer" in format_suite(res)
    assert ("`reliable` flag" in format_suite(res)) == any(r["method"].startswith("equivreg") for r in res["results"])


def test_modelnet10_suite_runs_and_skips_empty_grids(shared_data, monkeypatch):
    """``--dataset modelnet10``: thin voxel shapes are labelled (near-surface queries) and an empty
    grid is skipped with a warning, not a crash."""
    from equivreg.evaluate import benchmark
    from equivreg.errors import InputError

    real = benchmark._shape_dataset

    def with_a_broken_shape(dataset):
        shapes, label = real(dataset)

        class Broken:
            def __len__(self):
                return len(shapes)

            def __getitem__(self, i):
                if i == len(shapes) - 1:  # (shape 0, bathtub_test_0000, is thin: it needs the near-surface queries)
                    raise InputError("grid test[-1] is empty")
                return shapes[i]

        return Broken(), label

    monkeypatch.setattr(benchmark, "_shape_dataset", with_a_broken_shape)
    with pytest.warns(UserWarning, match="skipped 1 unusable"):
        res = run_suite("modelnet-noise", methods=("pca",), angles=(180.0,), limit=3, dataset="modelnet10", progress=False)
    assert "ModelNet10" in res["dataset"] and "1 unusable shape(s) skipped" in res["dataset"]
    assert res["results"][0]["n"] == 2


def test_pairs_are_identical_for_every_method_and_follow_the_protocol(shared_data):
    a, _ = make_cases("modelnet-noise", (30.0,), limit=3, seed=5)
    b, _ = make_cases("modelnet-noise", (30.0,), limit=3, seed=5)
    assert all(np.array_equal(x.pair.target, y.pair.target) for x, y in zip(a, b))
    errs = rotation_errors(np.stack([c.pair.rotation for c in a]), np.stack([np.eye(3)] * len(a)))
    assert (errs <= 30.0 + 1e-9).all()
    assert all(np.linalg.norm(c.pair.translation) > 0 for c in a)  # shifted too


def test_benchmark_cli(tmp_path, shared_data, capsys):
    args = ["benchmark", "modelnet-copies", "--methods", "equivreg,pca", "--angles", "0,180", "--limit", "2", "--weights", "init:tiny",
            "--json", str(tmp_path / "r.json"), "--plot", str(tmp_path / "r.png")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "| equivreg |" in out and "Quoted from the paper" in out
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["suite"] == "modelnet-copies" and {r["method"] for r in res["results"]} == {"equivreg", "pca"}
    copies = [r for r in res["results"] if r["method"] == "equivreg"]
    assert max(r["mean_deg"] for r in copies) < 1e-3  # rotated copies: exact at any angle
    assert (tmp_path / "r.png").stat().st_size > 1000
    assert main(["benchmark", "nonsense"]) == 2 and "unknown suite" in capsys.readouterr().err
    assert main(["benchmark", "modelnet-copies", "--angles", "0,200"]) == 2
    assert main(["benchmark", "modelnet-copies", "--methods", "magic", "--limit", "1"]) == 2


def test_benchmark_all_writes_the_results_page(tmp_path, shared_data, capsys):
    out = tmp_path / "docs"
    assert main(["benchmark", "all", "--methods", "pca", "--angles", "180", "--limit", "1", "--weights", "init:tiny", "--out", str(out)]) == 0
    page = (out / "results.md").read_text()
    for suite in (*SUITES, "speed"):
        assert f"## {suite}" in page and (out / "json" / f"{suite}.json").is_file()
    assert "Generated by `equivreg benchmark all --limit 1 --methods pca" in page
    assert (out / "plots" / "modelnet-noise.png").is_file() and (out / "plots" / "modelnet-partial-example.png").is_file()
    assert "![modelnet-partial example](plots/modelnet-partial-example.png)" in page


def test_register_refine_icp(tmp_path, capsys):
    rng = np.random.default_rng(2)
    p = rng.normal(size=(600, 3)) * [1.0, 0.6, 0.3]
    p[:, 0] += 0.4 * p[:, 1] ** 2
    R = rot_z(40)
    np.save(tmp_path / "s.npy", p)
    np.save(tmp_path / "t.npy", (p + 0.002 * rng.normal(size=p.shape)) @ R.T)
    assert main(["register", str(tmp_path / "s.npy"), str(tmp_path / "t.npy"), "--refine", "icp", "--json", "--weights", "init:tiny"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rotation_errors(np.asarray(rec["rotation"])[None], R[None])[0] < 0.5


def test_method_specs_with_their_own_weights(monkeypatch):
    from equivreg.errors import InputError
    from equivreg.evaluate import benchmark

    name, opts = benchmark._method_opts("equivreg+icp@init:tiny", "init:small", 0)
    assert name == "equivreg+icp" and opts["model"].name == "init:tiny"
    assert benchmark._method_opts("equivreg", "init:small", 0)[1]["model"].name == "init:small"
    with pytest.raises(InputError, match="only equivreg"):
        benchmark._method_opts("icp@init:tiny", None, 0)
    # scan suites add the global search, and the 7-Scenes fine-tuned weights when they ship beside the chosen ones
    monkeypatch.setattr("equivreg.models.available_weights", lambda: ["default", "tiny", "tiny-7scenes"])
    assert {"equivreg@tiny-7scenes", "equivreg(search)"} <= set(benchmark.scan_methods("tiny"))
    assert set(benchmark.scan_methods("init:small")) - set(benchmark.DEFAULT_METHODS) == {"equivreg(search)"}


def test_method_variants():
    from equivreg.errors import InputError
    from equivreg.evaluate import benchmark

    name, opts = benchmark._method_opts("equivreg(features)@init:tiny", None, 0)
    assert name == "equivreg" and opts["align"] == "features" and opts["model"].name == "init:tiny"
    assert benchmark._method_opts("equivreg+icp(axes)", "init:tiny", 0)[1]["align"] == "axes"
    name, opts = benchmark._method_opts("equivreg(ball)", "init:tiny", 0)
    assert opts["align"] == "features" and opts["model"].encoder.edge.radius == benchmark.BALL_RADIUS
    assert "align" not in benchmark._method_opts("equivreg", "init:tiny", 0)[1]  # register's default
    for bad in ("equivreg(pca)", "icp(features)", "equivreg(features", "equivreg()"):
        with pytest.raises(InputError, match="unknown method"):
            benchmark._method_opts(bad, "init:tiny", 0)


def test_every_variant_reaches_register_many(monkeypatch):
    """equivreg(VARIANT)'s options are register_many's: none is dropped on the way (equivreg(compiled),
    (fpfh), (learned) and (always) once ran the default)."""
    from equivreg.evaluate import benchmark, methods
    from equivreg.registration import RegistrationOptions

    seen = []
    monkeypatch.setattr("equivreg.registration.register_many", lambda pairs, model=None, **kw: seen.append(kw) or [])
    for variant, expected in benchmark._VARIANTS.items():
        name, opts = benchmark._method_opts(f"equivreg({variant})", "init:tiny", 3)
        methods.METHODS[name].run([], opts)
        wanted = {k: v for k, v in expected.items() if k not in ("radius", "ball")}
        assert {k: seen[-1][k] for k in wanted} == wanted and seen[-1]["seed"] == 3, variant
        RegistrationOptions(**seen[-1])  # every one an option
    methods.METHODS["equivreg+icp"].run([], benchmark._method_opts("equivreg+icp(always)", "init:tiny", 0)[1])
    assert seen[-1]["refine"] == "icp" and seen[-1]["features"] == "always"


def test_the_flag_rates_count_wrong_results_by_the_kind_of_data():
    """Objects: wrong beyond 10°; scans (metres): beyond 15° or 0.3 m."""
    from equivreg.evaluate.benchmark import Case, _wrong

    from equivreg.data import RegistrationPair

    pair = RegistrationPair(np.zeros((3, 3)), np.zeros((3, 3)), np.eye(3), np.zeros(3), "noise", {})
    obj, scan = Case(pair, 180.0, "chair", np.zeros((3, 3)), "noise"), Case(pair, 180.0, None, np.zeros((3, 3)), "partial", scan=True)
    assert _wrong(obj, {"rot": 12.0, "trans": 0.0}) and not _wrong(scan, {"rot": 12.0, "trans": 0.1})
    assert _wrong(scan, {"rot": 1.0, "trans": 0.5}) and not _wrong(obj, {"rot": 1.0, "trans": 0.5})
