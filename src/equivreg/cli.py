"""The ``equivreg`` command line: thin wrappers over the Python API.

Exit status: 0 on success, 2 for bad input (one line on stderr naming the file and the problem).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .errors import EquivregError, InputError, UntrainedModelWarning
from ._files import atomic_write_text
from .registration import defaults
from .io import check_readable

# torch and the models load only when a command needs them: `--help` and `--version` stay instant.
SEARCH_SET = 16 * defaults.SEARCH_BASES  # the search's rotations: each base in 16 sign variants
WEIGHTS_HELP = ("weights to use: 'default', a shipped name, 'init:PRESET' (the seeded untrained encoder of a preset: "
                "a baseline), or a checkpoint path; `equivreg weights` lists the names")


def load_model(weights: str):  # noqa: ANN201
    """:func:`equivreg.models.load_model`, imported on first use."""
    from .models import load_model as load

    return load(weights)


def _warn(message: str) -> None:
    print(f"equivreg: warning: {message}", file=sys.stderr)


def _showwarning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    _warn(str(message))


def _int_at_least(low: int, high: int | None = None):  # noqa: ANN202
    """An argparse type: an integer ``>= low`` (and ``<= high``); argparse turns the error into exit 2 with usage."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be >= {low}{'' if high is None else f' and <= {high}'}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


SEED = _int_at_least(0, defaults.MAX_SEED)


def _add_model_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", default="default", metavar="NAME|PATH", help=WEIGHTS_HELP)
    p.add_argument(
        "--points",
        type=_int_at_least(0),
        default=defaults.POINTS,
        metavar="N",
        help=f"subsample clouds with more points to N (default {defaults.POINTS}, as the paper); 0 uses every point "
        "(up to equivreg.registration.defaults.MAX_ENCODED_POINTS)",
    )
    p.add_argument(
        "--sampling",
        choices=("fps", "random"),
        default="fps",
        help="subsampling: farthest-point (default; orientation-independent) or random (seeded)",
    )
    p.add_argument("--seed", type=SEED, default=0, help="seed for random subsampling and mesh surface sampling")
    p.add_argument("--votes", type=_int_at_least(1), default=1, metavar="V",
                   help="average the features of V subsets of clouds larger than --points (less sampling noise; "
                   "rotated copies are exact only with 1)")
    p.add_argument("--device", default="cpu", help="where the encoder runs: cpu (default), cuda, cuda:1 ... (needs a CUDA "
                   "build of torch and a GPU)")
    p.add_argument("--compile", action="store_true",
                   help="run the encoder through torch.compile (needs a C++ compiler): batches of pairs 1.05-1.2x "
                        "faster after a compilation per batch shape (~35 s the first time on a machine, ~4-8 s "
                        "later); for --pairs batches of many pairs, not for one pair")
    p.add_argument("--match-points", action=argparse.BooleanOptionalAction, default=True,
                   help="subsample both clouds of a pair to the smaller one's count, so that the encoder sees "
                   "one density on both sides (default: on)")
    p.add_argument("--descriptors", choices=("auto", "fpfh", "learned"), default="auto",
                   help="the local descriptors whose matches propose poses when the fit is poor (partial views): "
                   "learned, the model's per-point descriptors (trained weights that have them; init: weights carry "
                   "untrained ones); fpfh, FPFH (Open3D); auto (default): learned where trained weights have them, else fpfh")
    p.add_argument("--features", choices=("auto", "always"), default="auto",
                   help="for which pairs the learned features are computed (the encoder is most of the default's time): "
                   "auto (default), where the hypotheses need them (--align features or axes; with verify or search, "
                   f"pairs whose principal frames are ill-defined: two variances within {defaults.SPIN_GAP:.0%}%); always, every "
                   "pair (the feature rotation always a hypothesis, the feature diagnostics always printed)")
    p.add_argument("--judging", choices=("learned", "fit"), default="learned",
                   help="how the kept pose is chosen where even the best polished pose fits poorly (a partial view): "
                   "learned (default), by the shipped judge of fit (distances both ways, the normals' agreement, "
                   "the matched regions' coherence; where it prefers a pose clearly to the best fit's; fitted on ModelNet10 training shapes' partial pairs); fit, the best "
                   "point-to-plane fit, as where the fit is good")
    p.add_argument("--align", choices=("verify", "features", "axes", "search"), default="verify",
                   help="verify (default): the feature rotation (see --features) and the principal-axes rotations, the one that fits "
                   f"best wins (see --refine), and when even its fit is poor (partial scans) FPFH-RANSAC poses too; search: those and {SEARCH_SET} more spread over all rotations, for partial "
                   "scans where FPFH finds no matches (slower; on a poor fit both add FPFH-RANSAC poses); features: the paper's closed form (Kabsch on the learned "
                   "features); axes: principal axes with signs chosen by the features (features where two variances of a cloud "
                   f"are within {defaults.MIN_GAP:.0%}%)")


def _register_parser(sub) -> None:  # noqa: ANN001 (argparse's private subparsers type)
    """``equivreg register``."""
    reg = sub.add_parser(
        "register",
        help="estimate the rotation (and translation) aligning SOURCE onto TARGET",
        description="Estimate R and t with target ≈ R·source + t. Clouds: PLY, PCD, XYZ/TXT/CSV, NPY/NPZ; "
        "meshes (OFF, OBJ, STL, GLB, PLY with faces) are sampled on their surface. The rotation is "
        "global: its accuracy does not depend on the initial angle. t comes from the refinement of the kept "
        "pose (--refine fast, icp) or aligns the centroids (--refine none; exact for fully overlapping clouds).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="JSON keys: source, target, rotation (3x3, row-major, target ≈ R·source), translation, "
        "transformation (4x4, row-major), quaternion (w, x, y, z), fitness (fraction of source points within inlier_threshold "
        "of the target after the transform, as Open3D's), inlier_rmse, feature_conditioning (of the learned features; not a "
        "confidence), residual, singular_values (these three null where the features were not computed: see --features), "
        "encoded (whether they were), seconds, points, hypothesis (features, axes, search or descriptors: "
        "which hypothesis --align kept), fit (its trimmed mean point-to-plane distance, input units; nearest-neighbour "
        f"distance with --refine none), runner_up (fit_ratio and angle_deg of the best-fitting pose at least {defaults.DISTINCT_DEG:g} deg "
        "away, or null when no other pose came close enough to be refined to the end: a ratio near 1 means another pose fits as well, e.g. a symmetric shape; "
        "where the learned judge was asked (a poor fit), the distinct pose it scores highest and judge_margin, the kept pose's score minus its), ambiguous (the runner-up fits "
        f"nearly as well, or is judged within {defaults.JUDGE_MARGIN:g} of the kept pose: a warning goes to stderr), reliable (not ambiguous, enough fitness, a tight inlier RMSE: "
        "equivreg.registration.defaults; else a warning), fit_points (points of each cloud fitness and inlier_rmse were measured on), icp_on_every_point (whether ICP refined the kept pose on every point, up to 12k: --refine icp, or the default where both inputs have more than --points' default 1024), searched (whether more than the first hypotheses were compared: a poor fit's descriptor poses, or --align search), judged (whether the learned judge of fit kept another pose than the best fit's: see --judging).\n"
        "--pairs CSV: header 'source,target'; relative paths are taken from the CSV's folder; "
        "each pair's line prints as soon as its batch is done, in input order (JSON adds the CSV line number as 'line'); "
        "a row that cannot be registered prints {line, source, target, error} instead and the others go on; the exit "
        "status is then 2.",
    )
    reg.add_argument("source", nargs="?", help="source cloud or mesh file")
    reg.add_argument("target", nargs="?", help="target cloud or mesh file")
    reg.add_argument("--pairs", metavar="PAIRS.csv", help="register every row of a CSV with columns source,target (batched)")
    reg.add_argument("--output", metavar="ALIGNED", help="write the source moved onto the target: a PLY cloud, or for a mesh "
                     "source the moved mesh (any mesh suffix: .ply .obj .off .stl .glb); never one of the inputs")
    reg.add_argument("--plot", metavar="PICTURE.png", help="draw both clouds before and after, from three sides (PNG; "
                     "needs matplotlib)")
    reg.add_argument("--json", action="store_true", help="print JSON (one object per pair and line) instead of text")
    reg.add_argument("--batch", type=_int_at_least(1), default=16, metavar="B",
                     help="--pairs: pairs registered together; each batch's lines print as soon as it is done (default 16)")
    reg.add_argument("--refine", choices=("fast", "icp", "none"), default="fast",
                     help="fast (default): a few point-to-plane ICP steps for every hypothesis on up to --points "
                     "points of each cloud before they are compared, and where both inputs have more than "
                     f"{defaults.FINISH_POINTS} points (scans given whole) the kept pose refined by point-to-plane ICP on every point "
                     f"(up to {defaults.ICP_POINTS}); icp: instead point-to-plane ICP (small_gicp) from the "
                     f"{defaults.ICP_POSES} best distinct polished poses ({defaults.DENSE_ICP_POSES} for scans given whole) on up to {defaults.DESCRIPTOR_POINTS} points of each cloud (or --points), "
                     f"the best refined one kept and refined again on every point (up to {defaults.ICP_POINTS}) "
                     "(better on scene scans, not on resampled shapes); none: the closed-form hypotheses as they are")
    _add_model_options(reg)


def _prepare_parser(sub) -> None:  # noqa: ANN001 (argparse's private subparsers type)
    """``equivreg prepare``."""
    prep = sub.add_parser(
        "prepare",
        help="convert meshes, voxel grids or furniture libraries into OccNet-format training data",
        description="Convert SOURCE into one OccNet-format folder per shape under --out: pointcloud.npz "
        "(surface points + normals) and points.npz (queries + occupancy), normalised as OccNet (bounding-box "
        "centre, largest extent / (1 - padding)). Non-watertight meshes are repaired first (voxel flood fill + "
        "marching cubes at --resolution). Resumable: finished shapes are skipped. Rejected shapes are listed "
        "with their reason in OUT/rejected.csv.",
        epilog="SOURCE: a folder of meshes (OFF/OBJ/PLY/STL/GLB; ModelNet's <class>/{train,test}/ layout gives "
        "category and split), a single mesh, a ModelNet voxel .npz (X_train/X_test), a Sweet Home 3D .sh3f "
        "library or a folder of them (e.g. /usr/share/sweethome3d/furniture), or 'procedural:N'.",
    )
    prep.add_argument("source", help="what to convert (see below)")
    prep.add_argument("--out", required=True, metavar="DIR", help="output folder (created; existing shapes are kept)")
    prep.add_argument("--surface-points", type=int, default=10_000, help="surface samples per shape (default 10000)")
    prep.add_argument("--query-points", type=int, default=20_000, help="uniform queries per shape (default 20000)")
    prep.add_argument("--near-surface", type=int, default=0, metavar="N", help="extra queries near the surface (default 0)")
    prep.add_argument("--padding", type=float, default=0.0, help="bounding-box padding of the normalisation (default 0)")
    prep.add_argument("--resolution", type=int, default=64, help="voxel resolution of the watertight repair (default 64)")
    prep.add_argument("--workers", type=_int_at_least(1), default=None, help="processes (default: all cores)")
    prep.add_argument("--limit", type=_int_at_least(1), default=None, help="only N shapes, evenly spread over the source")
    prep.add_argument("--split", default=None, help="only this split (train/test) of sources that have splits")
    prep.add_argument("--seed", type=SEED, default=0)


def _train_parser(sub) -> None:  # noqa: ANN001 (argparse's private subparsers type)
    """``equivreg train``."""
    tr = sub.add_parser(
        "train",
        help="train the encoder and occupancy decoder (stage 1 occupancy, stage 2 + registration, stage 3 scans)",
        description="Train from a TOML/YAML config (a file, or a shipped one by name: tiny, tiny-7scenes, small, small-7scenes, "
        "paper-gpu; every field is documented in equivreg.train.config). Resumes from RUN_DIR/last.pt when it "
        "exists, so a killed run continues where its last checkpoint left it. Writes RUN_DIR/last.pt, best.pt, "
        "metrics.csv and TensorBoard events in RUN_DIR/tb. Several processes: torchrun --nproc_per_node N -m "
        "equivreg train --config FILE (DDP; gloo on CPU, NCCL on GPU).",
    )
    tr.add_argument("--config", required=True, metavar="FILE|NAME", help="TOML or YAML config, or a shipped config name")
    tr.add_argument("--run-dir", metavar="DIR", help="override the config's run_dir")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")


def _benchmark_parser(sub) -> None:  # noqa: ANN001 (argparse's private subparsers type)
    """``equivreg benchmark``."""
    bench = sub.add_parser(
        "benchmark",
        help="run the paper's experiments with the baselines on identical pairs; tables, JSON, plots",
        description="Run a suite: modelnet-copies, modelnet-noise, modelnet-density, modelnet-resample, modelnet-partial "
        "(both clouds independent samples cropped by their own plane to 70 %, clipped noise: the RPM-Net / GeoTransformer "
        "partial protocol) (ModelNet40 subset; --dataset modelnet10 for the ModelNet10 test split; --asymmetric drops "
        "the symmetric classes), virtual-views (two virtual depth scans of a ModelNet10 mesh 30-90 deg apart), scan-to-model "
        "(one scan against the whole surface), 7scenes-resample, 7scenes-partial (frame gaps 1, 10, 25, 45), 3dmatch (with "
        "registration recall; 1024 points of each fragment), 3dmatch-whole (the same pairs, whole fragments, against the field's "
        "5 cm FPFH-RANSAC pipeline; slow, not part of all), 7scenes-whole (7scenes-partial's frame pairs whole, ~68k points each; "
        "not part of all), "
        "ablation-neighbours (kNN vs ball vs kernel-weighted ball), speed, or all (every suite; writes docs/results.md with the plots). "
        "Pairs follow the paper's protocol: random axis, angle uniform up to each column's maximum, plus a random "
        "translation. Data: $EQUIVREG_DATA or ../shared/data.",
    )
    bench.add_argument("suite", help="a suite name, speed, or all")
    bench.add_argument("--methods", help="comma-separated (default: every method below but the ablation's; equivreg(search) only on the scan suites and speed): equivreg, equivreg+icp, equivreg(verify), equivreg(features), "
                       "equivreg(axes), icp, icp-plane, fpfh-ransac, fgr, fpfh-ransac+icp, fpfh-ransac-5cm+icp (metric scans), pca. equivreg is register's default "
                       "(principal-axes hypotheses and, where the axes are ill-defined, the feature rotation, polished and verified; FPFH-RANSAC poses too when the fit is poor), equivreg+icp with --refine icp (the best "
                       f"{defaults.ICP_POSES} distinct poses refined by point-to-plane ICP, the best then on up to {defaults.ICP_POINTS} points), "
                       f"equivreg(search) with {SEARCH_SET} more hypotheses spread over all rotations (default on the scan suites and speed); "
                       "unrefined closed forms: equivreg(verify) the same hypotheses, equivreg(features) the paper's method alone, "
                       "equivreg(axes) the axes signed by the features, equivreg(knn)/(ball)/(kernel) the ablation's neighbourhoods on the same weights; equivreg(compiled) the default with --compile (its compilation inside the timings); "
                       "equivreg(fpfh) / equivreg(learned) the default with --descriptors fpfh / learned; equivreg(always) with --features always; equivreg(fit) with --judging fit; "
                       "equivreg@WEIGHTS runs with other weights (e.g. equivreg@tiny-7scenes)")
    bench.add_argument("--angles", default="0,30,60,90,120,150,180", help="max initial angles (default 0,30,...,180)")
    bench.add_argument("--limit", type=_int_at_least(1), help="shapes / meshes / frames / fragment pairs per suite (7scenes-partial: frame pairs per gap; evenly spread; "
                       "default all)")
    bench.add_argument("--weights", default="default", metavar="NAME|PATH", help=WEIGHTS_HELP)
    bench.add_argument("--dataset", default="modelnet40", choices=("modelnet40", "modelnet10"), help="for the modelnet suites")
    bench.add_argument("--asymmetric", action="store_true", help="modelnet suites: drop GeoTransformer's symmetric classes "
                       "(bottle, bowl, cone, cup, flower_pot, lamp, tent, vase)")
    bench.add_argument("--json", metavar="OUT", help="write the results as JSON")
    bench.add_argument("--plot", metavar="OUT.png", help="plot error against max angle per method")
    bench.add_argument("--out", default="docs", help="for 'all': where results.md, plots/ and json/ go (default docs)")
    bench.add_argument("--seed", type=SEED, default=0)


def _demo_parser(sub) -> None:  # noqa: ANN001 (argparse's private subparsers type)
    """``equivreg demo`` and ``equivreg weights``."""
    sub.add_parser("weights", help="list the weights names --weights accepts (shipped, with their model cards, and presets)",
                   description="List 'default', the shipped weights (each with its model card) and the untrained presets.")

    demo = sub.add_parser(
        "demo",
        help="register rotated copies of built-in procedural shapes and print the error table",
        description="No data needed: generates asymmetric procedural shapes, registers rotated, permuted "
        "and translated copies at max initial angles 0, 30, ..., 180 (the paper's protocol) and prints "
        "the mean rotation error per column.",
    )
    demo.add_argument("--weights", default="default", metavar="NAME|PATH", help=WEIGHTS_HELP)
    demo.add_argument("--trials", type=_int_at_least(1), default=2, help="random rotations per shape and column (default 2)")
    demo.add_argument("--points", type=_int_at_least(32), default=defaults.POINTS, help=f"points per cloud (default {defaults.POINTS})")
    demo.add_argument("--seed", type=SEED, default=0)
    demo.add_argument("--conditions", help="comma-separated: copy, noise, resample (default: copy for untrained "
                      "models, all three for trained ones)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="equivreg",
        description="Global, correspondence-free rotational registration of point clouds with "
        "SO(3)-equivariant features (Zhu et al., CoRL 2021).",
    )
    parser.add_argument("--version", action="version", version=f"equivreg {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    for add in (_register_parser, _prepare_parser, _train_parser, _benchmark_parser, _demo_parser):
        add(sub)
    return parser


@dataclass(frozen=True)
class PairRow:
    """One row of a ``--pairs`` CSV: its line number, the two paths, or why the row cannot be used."""

    line: int
    source: str
    target: str
    error: str | None = None


def _read_pairs(csv_path: str) -> list[PairRow]:
    """The rows of a ``--pairs`` CSV (header ``source,target``); a bad row is kept with its error."""
    path = Path(csv_path)
    check_readable(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            fields = [c.strip().lower() for c in (reader.fieldnames or [])]
            if "source" not in fields or "target" not in fields:
                raise InputError(f"{path}: needs a header line with columns 'source' and 'target', got {reader.fieldnames}")
            reader.fieldnames = fields
            rows = []
            for row in reader:
                line = reader.line_num
                src, tgt = ((row.get(k) or "").strip() for k in ("source", "target"))
                src, tgt = (p if not p or Path(p).is_absolute() else str(path.parent / p) for p in (src, tgt))
                error = None if src and tgt else f"{path}: line {line} lacks a source or a target"
                rows.append(PairRow(line, src, tgt, error))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise InputError(f"{path}: no pairs listed")
    return rows


def _print_text(res) -> None:  # noqa: ANN001
    d = res.diagnostics
    R = np.asarray(res.rotation)
    print(f"source: {res.source}  ({d.points[0]} points used)")
    print(f"target: {res.target}  ({d.points[1]} points used)")
    print("rotation R (target ≈ R·source + t):")
    for row in R:
        print("  [" + "  ".join(f"{v: .9f}" for v in row) + "]")
    print("translation t: [" + "  ".join(f"{v: .9g}" for v in res.translation) + "]")
    q = res.quaternion
    print(f"rotation angle: {res.angle_deg:.4f} deg   quaternion (w, x, y, z): [{q[0]:.9f}, {q[1]:.9f}, {q[2]:.9f}, {q[3]:.9f}]")
    on = "" if d.fit_points is None or d.fit_points == d.points else f", on {d.fit_points[0]} and {d.fit_points[1]} points"
    print(f"fitness: {res.fitness:.3f} (source points within {res.inlier_threshold:.4g} of the target{on})   "
          f"inlier RMSE: {res.inlier_rmse:.4g}   time: {res.seconds:.3f} s")
    kind = "nearest-neighbour" if d.refine.value == "none" else "point-to-plane"
    finish = ", then ICP on every point" if d.icp_on_every_point and d.refine.value == "fast" else ""
    judged = ", chosen by the learned judge of fit over the best fit" if d.judged else ""
    print(f"hypothesis kept: {d.hypothesis} ({d.align.value}, refine {d.refine.value}{finish}{judged})   fit (mean {kind} distance): {d.fit:.4g}")
    if d.runner_up is not None:
        margin = ("" if d.runner_up.judge_margin is None
                  else f", judge's margin {d.runner_up.judge_margin:.2f} (kept pose's score minus its; below {defaults.JUDGE_MARGIN:g}: ambiguous)")
        print(f"runner-up pose: {d.runner_up.angle_deg:.1f} deg away, fit ratio {d.runner_up.fit_ratio:.3f} (1 = fits as well){margin}")
    print(f"reliable: {'yes' if res.reliable else 'NO (ambiguous, little overlap or a loose fit: look at it)'}")
    if d.encoded:
        print(f"features: conditioning {res.feature_conditioning:.3f}, residual {res.residual:.2e}")
    else:
        print("features: not computed (the principal frames were well defined; --features always computes them)")


def _print_pair_line(res) -> None:  # noqa: ANN001
    """One tab-separated line per pair of ``--pairs`` (text mode)."""
    t = "  ".join(f"{v:.6g}" for v in res.translation)
    print(f"{res.source}\t{res.target}\tangle={res.angle_deg:.3f}deg\ttranslation=[{t}]\tfitness={res.fitness:.3f}"
          f"\tinlier_rmse={res.inlier_rmse:.4g}\thypothesis={res.diagnostics.hypothesis}\tambiguous={str(res.ambiguous).lower()}"
          f"\treliable={str(res.reliable).lower()}",
          flush=True)


def _warn_result(res) -> None:  # noqa: ANN001
    runner = res.diagnostics.runner_up
    if res.ambiguous:
        how = (f"fits nearly as well (fit ratio {runner.fit_ratio:.2f})" if runner.judge_margin is None
               else f"is judged nearly as likely (margin {runner.judge_margin:.2f})")
        _warn(
            f"{res.source} -> {res.target}: ambiguous: a pose {runner.angle_deg:.0f} deg away {how}; the shape looks "
            "symmetric or the overlap is small, so the rotation may be one of several"
        )
    elif not res.reliable:
        _warn(
            f"{res.source} -> {res.target}: not reliable: fitness {res.fitness:.2f}, inlier RMSE "
            f"{res.inlier_rmse / max(res.inlier_threshold, 1e-300):.2f} of the inlier distance: little overlap or a loose fit, "
            f"so the result may be wrong (look at it with --plot{'' if res.diagnostics.icp_on_every_point else '; for scans try --refine icp'})"
        )


def _check_output(args: argparse.Namespace) -> None:
    """``--output`` and ``--plot`` may name any file but the inputs (an existing one is replaced, atomically),
    in an existing folder; ``--plot`` a PNG, ``--output`` a PLY (or a mesh suffix for a mesh source)."""
    from .io import MESH_SUFFIXES, is_mesh_file

    for option, value in (("--output", args.output), ("--plot", args.plot)):
        if not value:
            continue
        out = Path(value)
        for given in (args.source, args.target):
            if out.exists() and Path(given).exists() and os.path.samefile(out, given):
                raise InputError(f"{out}: {option} would overwrite an input file; choose another name")
        if not out.parent.is_dir():
            raise InputError(f"{out}: folder {out.parent} does not exist")
        if out.is_dir():
            raise InputError(f"{out}: {option} names a folder; give a file name")
    if args.plot and Path(args.plot).suffix.lower() != ".png":
        raise InputError(f"{args.plot}: --plot writes a PNG picture; give a name ending in .png")
    if args.output:
        suffix = Path(args.output).suffix.lower()
        allowed = MESH_SUFFIXES if is_mesh_file(args.source) or Path(args.source).suffix.lower() == ".ply" else (".ply",)
        if suffix not in allowed:
            raise InputError(f"{args.output}: --output writes {'a mesh or ' if len(allowed) > 1 else ''}a PLY cloud; "
                             f"give a name ending in {' '.join(allowed)}")


def _registration_options(args: argparse.Namespace) -> dict:
    return {"points": args.points or None, "sampling": args.sampling, "seed": args.seed, "refine": args.refine,
            "votes": args.votes, "match_points": args.match_points, "align": args.align, "device": args.device,
            "compile": args.compile, "descriptors": args.descriptors, "features": args.features,
            "judging": args.judging}


def _cmd_register(args: argparse.Namespace) -> int:
    from .io import read_points, write_moved
    from .registration import register_many

    if args.pairs and (args.source or args.target):
        raise InputError("give either SOURCE TARGET or --pairs PAIRS.csv, not both")
    if args.pairs and (args.output or args.plot):
        raise InputError("--output and --plot are for one pair: use them with SOURCE TARGET, not --pairs")
    if args.pairs:
        return _register_pairs(args)
    if not (args.source and args.target):
        raise InputError("register needs SOURCE and TARGET files (or --pairs PAIRS.csv)")
    _check_output(args)
    # inputs first: a bad file is reported at once, before the model is loaded
    source, target = (read_points(p, seed=args.seed) for p in (args.source, args.target))
    res = register_many([(source, target)], model=load_model(args.weights), names=[(args.source, args.target)],
                        **_registration_options(args))[0]
    _warn_result(res)
    if args.json:
        print(json.dumps(res.to_dict()))
    else:
        _print_text(res)
    if args.output:
        write_moved(args.source, source, res.transformation, args.output)
        if not args.json:
            print(f"aligned source written to {args.output}")
    if args.plot:
        from .plot import plot_registration

        plot_registration(source, target, res, args.plot, title=f"{Path(args.source).name} -> {Path(args.target).name}")
        if not args.json:
            print(f"picture written to {args.plot}")
    return 0


def _register_rows(good: list[PairRow], clouds: dict, model, args: argparse.Namespace, batch: list[PairRow]) -> list:  # noqa: ANN001
    """The results of the rows ``good`` (read already), batched; if the batch is refused (a cloud that
    cannot be registered: collinear, too few points...), pair by pair, and each refused row gets its
    error in ``batch`` instead of a result."""
    from .registration import register_many

    def run(rows: list[PairRow]) -> list:
        return register_many([(clouds[r.source], clouds[r.target]) for r in rows], model=model,
                             names=[(r.source, r.target) for r in rows], **_registration_options(args))

    if not good:
        return []
    try:
        return run(good)
    except InputError:
        results = []
        for row in good:
            try:
                results += run([row])
            except InputError as exc:
                batch[batch.index(row)] = dataclasses.replace(row, error=str(exc))
        return results


def _register_pairs(args: argparse.Namespace) -> int:
    """``--pairs``: each pair's line printed (and flushed) as soon as its batch is done, in input order;
    a bad row gives an error line (stdout, with its CSV line number) and a warning, and the rest go on.
    Exit status 2 at the end if any row failed."""
    from tqdm import tqdm

    from .io import read_points

    rows = _read_pairs(args.pairs)
    model, failed = None, 0
    with tqdm(total=len(rows), desc="registering", unit="pair", disable=None) as bar:
        for start in range(0, len(rows), args.batch):
            batch, clouds, good = rows[start : start + args.batch], {}, []
            for row in batch:
                if row.error is None:
                    try:
                        for p in (row.source, row.target):
                            if p not in clouds:
                                clouds[p] = read_points(p, seed=args.seed)
                        good.append(row)
                    except InputError as exc:
                        batch[batch.index(row)] = dataclasses.replace(row, error=str(exc))
            model = model or (load_model(args.weights) if good else None)
            results = iter(_register_rows(good, clouds, model, args, batch))
            for row in batch:
                if row.error is not None:
                    failed += 1
                    _warn(f"{args.pairs}: line {row.line}: {row.error}")
                    record = {"line": row.line, "source": row.source, "target": row.target, "error": row.error}
                    print(json.dumps(record) if args.json else f"{row.source}\t{row.target}\terror: {row.error}", flush=True)
                    continue
                res = next(results)
                _warn_result(res)
                if args.json:
                    print(json.dumps({"line": row.line} | res.to_dict()), flush=True)
                else:
                    _print_pair_line(res)
            bar.update(len(batch))
    if failed:
        _warn(f"{failed} of {len(rows)} pairs failed (their lines say why)")
    return 2 if failed else 0


def _need(module: str, extra: str, purpose: str) -> None:
    """Refuse to start work that would fail later for a missing optional dependency."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise InputError(f"{purpose} needs {module}: pip install 'equivreg[{extra}]'")


def _cmd_prepare(args: argparse.Namespace) -> int:
    from .data.prepare import PrepareConfig, prepare

    _need("skimage", "train", "prepare (the watertight repair's marching cubes)")

    cfg = PrepareConfig(
        surface_points=args.surface_points,
        query_points=args.query_points,
        near_surface_points=args.near_surface,
        padding=args.padding,
        resolution=args.resolution,
        seed=args.seed,
    )
    report = prepare(args.source, args.out, cfg, workers=args.workers, limit=args.limit, split=args.split)
    for name, reason in report.rejected:
        _warn(f"rejected {name}: {reason}")
    print(f"{args.out}: {report.summary()}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from .train import load_config, train

    cfg = load_config(args.config, {"run_dir": args.run_dir} if args.run_dir else None)
    result = train(cfg, progress=not args.no_progress)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps({"run_dir": cfg.run_dir, **result}))
    return 0


def _cmd_benchmark(args: argparse.Namespace) -> int:
    from .evaluate import BY_NAME, SUITES, format_quoted, format_speed, format_suite, plot_suite, run_speed, run_suite, write_json

    if args.suite == "all" or args.plot:
        _need("matplotlib", "bench", "benchmark plots")
    for option, value in (("--json", args.json), ("--plot", args.plot)):  # before the work, not after it
        if value and not Path(value).resolve().parent.is_dir():
            raise InputError(f"{value}: {option}'s folder {Path(value).resolve().parent} does not exist")
    methods = tuple(m.strip() for m in args.methods.split(",")) if args.methods else None
    try:
        angles = tuple(float(a) for a in args.angles.split(","))
    except ValueError:
        raise InputError(f"--angles must be numbers separated by commas, got {args.angles!r}") from None
    if any(not 0 <= a <= 180 for a in angles):
        raise InputError("--angles must lie in [0, 180]")
    weights = None if args.weights == "default" else args.weights

    def one(suite: str) -> dict:
        if suite == "speed":
            return run_speed(methods=methods, pairs=args.limit or 32, weights=weights, seed=args.seed)
        asymmetric = args.asymmetric and suite.startswith(("modelnet-", "ablation"))
        return run_suite(suite, methods=methods, angles=angles, limit=args.limit, weights=weights, dataset=args.dataset,
                         seed=args.seed, asymmetric=asymmetric)

    if args.suite == "all":
        return _benchmark_all(args, one, weights)
    if args.suite not in (*SUITES, *BY_NAME, "speed"):
        raise InputError(f"unknown suite {args.suite!r}: choose from {', '.join((*SUITES, *BY_NAME, 'speed', 'all'))}")
    res = one(args.suite)
    print(format_speed(res) if args.suite == "speed" else format_suite(res))
    quoted = format_quoted(args.suite)
    if quoted:
        print("\n" + quoted)
    if args.json:
        write_json(res, args.json)
    if args.plot and args.suite != "speed":
        plot_suite(res, args.plot)
    return 0


def _benchmark_all(args: argparse.Namespace, one, weights: str | None) -> int:  # noqa: ANN001
    """``benchmark all``: every suite, its JSON, plots and one pair's picture, then the results page."""
    from .evaluate import SUITES, format_speed, format_suite, plot_suite, results_page, write_json
    from .evaluate.report import plot_example

    out = Path(args.out)
    (out / "plots").mkdir(parents=True, exist_ok=True)
    (out / "json").mkdir(parents=True, exist_ok=True)
    results, plots = [], {}
    for suite in (*SUITES, "speed"):
        res = one(suite)
        write_json(res, out / "json" / f"{suite}.json")
        if suite not in ("speed", "ablation-neighbours"):
            plot_suite(res, out / "plots" / f"{suite}.png")
            plot_example(suite, out / "plots" / f"{suite}-example.png", weights=weights, dataset=args.dataset, seed=args.seed,
                         asymmetric=args.asymmetric and suite.startswith("modelnet-"))
            plots |= {suite: f"plots/{suite}.png", f"{suite} example": f"plots/{suite}-example.png"}
        results.append(res)
        print(format_speed(res) if suite == "speed" else format_suite(res), end="\n\n", flush=True)
    options = (("limit", args.limit), ("methods", args.methods), ("weights", args.weights if weights else None),
               ("angles", None if args.angles == "0,30,60,90,120,150,180" else args.angles),
               ("dataset", None if args.dataset == "modelnet40" else args.dataset), ("seed", args.seed or None),
               ("asymmetric", "" if args.asymmetric else None))
    command = "equivreg benchmark all" + "".join(f" --{k} {v}".rstrip() for k, v in options if v is not None and v is not False)
    atomic_write_text(out / "results.md", results_page(results, weights=load_model(weights).name, command=command, plots=plots))
    print(f"results page written to {out / 'results.md'}")
    return 0


def _cmd_weights(args: argparse.Namespace) -> int:
    from .models import DEFAULT_WEIGHTS, WEIGHTS_DIR, available_weights

    for name in available_weights():
        if name == "default":
            print(f"default\tnow {DEFAULT_WEIGHTS}")
        elif name.startswith("init:"):
            print(f"{name}\tuntrained seeded encoder (exact for rotated copies only; a baseline)")
        else:
            card = WEIGHTS_DIR / f"{name}.md"
            print(f"{name}\t{WEIGHTS_DIR / (name + '.pt')}" + (f"\tcard: {card}" if card.is_file() else ""))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import format_demo, run_demo

    conditions = tuple(c.strip() for c in args.conditions.split(",")) if args.conditions else None
    model = load_model(args.weights)
    try:
        print(f"equivreg demo: registering procedural shapes with {model.name} (a minute or two on 2 cores)...",
              file=sys.stderr, flush=True)
        result = run_demo(model, trials=args.trials, points=args.points, seed=args.seed, conditions=conditions, progress=True)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    print(format_demo(result))
    return 0


def tune_allocator() -> None:
    """Keep glibc from returning big tensor buffers to the OS after every op (mmap churn dominated
    CPU time here: 190 -> 98 ms per cloud in batches of 32). Process-wide, so only the CLI does it."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-4, 0)  # M_MMAP_MAX: serve big blocks from the heap
        libc.mallopt(-1, 1 << 30)  # M_TRIM_THRESHOLD: keep up to 1 GiB of freed heap
    except (OSError, AttributeError):
        pass  # not glibc: nothing to tune


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    tune_allocator()
    warnings.showwarning = _showwarning
    warnings.simplefilter("once", UntrainedModelWarning)
    try:
        commands = {"register": _cmd_register, "prepare": _cmd_prepare, "train": _cmd_train, "benchmark": _cmd_benchmark,
                    "demo": _cmd_demo, "weights": _cmd_weights}
        return commands[args.command](args)
    except EquivregError as exc:
        print(f"equivreg: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout closed early (`| head`): stop quietly, and keep Python from complaining at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        print("equivreg: error: output closed before everything was written", file=sys.stderr)
        return 2
    except OSError as exc:  # a file the command writes: read-only folder, a folder in the way, a full disk
        print(f"equivreg: error: {exc.filename or 'a file'}: cannot write or read ({exc.strerror or exc})", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("equivreg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
