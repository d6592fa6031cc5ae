"""The paper's experiments as benchmark suites, every method on identical pairs.

Protocol (the paper's): a pair is built by a condition (:data:`equivreg.data.CONDITIONS`), the
target rotated by a random axis and an angle uniform up to the column's maximum, then shifted by a
random translation of half the cloud's RMS radius (methods that estimate translation must undo it;
equivreg's comes from its refinement, or is the centroids' offset unrefined). Suites:

* ``modelnet-copies`` / ``-noise`` / ``-density`` / ``-resample``: ModelNet40 subset (156 shapes,
  ``modelnet40_normal_resampled``, 1024 points); ``dataset="modelnet10"``: the ModelNet10 test split
  (908 voxel grids, surfaces by marching cubes); ``asymmetric=True`` drops GeoTransformer's
  symmetric classes (:data:`SYMMETRIC_CLASSES`);
* ``modelnet-partial``: RPM-Net's partial protocol (:func:`~equivreg.data.perturb.partial_pair`): two
  independent samples, each cropped by its own plane to 70 % and jittered;
* ``virtual-views``: two virtual depth scans of a ModelNet10 test mesh (its voxel grid's
  marching-cubes surface in the unit cube) from viewpoints 30–90° apart
  (:func:`~equivreg.data.perturb.virtual_view_pair`); ``scan-to-model``: one virtual scan against
  1024 points of the whole surface (:func:`~equivreg.data.perturb.scan_to_model_pair`); the
  Chamfer metric's clean surface is the whole mesh's, in the source frame;
* ``7scenes-resample``: one 7-Scenes frame sampled twice (1024 random points each), on the test
  frames (:data:`~equivreg.data.scans.SEVEN_SCENES_TEST_FROM` on), which stage-3 fine-tuning never
  sees;
* ``7scenes-partial``: frames ``gap`` apart (:data:`FRAME_GAPS`, each its own condition ``gap-N``;
  gap 1: the supplement's adjacent frames) aligned by their poses, then rotated apart; the later
  frame a test frame, the earlier one too where the gap leaves any such pair
  (:func:`frame_gap_pairs`);
* ``3dmatch``: 3DMatch fragment pairs of ``gt.log``, aligned by the ground truth, then rotated apart
  (:func:`~equivreg.data.perturb.fragment_pair`); scored also by 3DMatch's registration recall in the
  fragments' frames (:func:`~equivreg.evaluate.metrics.summarize_registration`), on 1024 points of
  each fragment; ``3dmatch-whole`` (run by name only): the same pairs whole, ~20k points each, with
  the field's FPFH-RANSAC pipeline at 5 cm beside (``fpfh-ransac-5cm+icp``); ``7scenes-whole`` (by
  name only): ``7scenes-partial``'s frame pairs whole (every second pixel: ~68k points each);
* ``ablation-neighbours``: kNN vs ball neighbourhoods (k = 20, the supplement's radius 0.2 in the
  unit cube) vs kernel-weighted balls (:data:`~equivreg.models.encoder.KERNEL_RADIUS`) with the same
  weights, on copies / noise / density at 180°.

Every suite also reports ``recall_chamfer``, a recall by the symmetry-insensitive modified Chamfer
distance (:func:`~equivreg.evaluate.metrics.chamfer_right`).
"""

from __future__ import annotations

import os
import warnings
from collections import defaultdict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ..data.perturb import CONDITIONS, RegistrationPair, adjacent_frames_pair, fragment_pair, scan_to_model_pair, virtual_view_pair
from ..errors import InputError
from ..models import EquivRegModel
from ..models.encoder import KERNEL_RADIUS
from ..data.sampling import evenly_spaced
from .methods import DEFAULT_METHODS, METHODS, Estimates, run_method
from .metrics import (
    chamfer_right, flag_rates, modified_chamfer, rotation_errors, summarize, summarize_registration, transformation_rmse, translation_errors,
)

__all__ = ["Case", "SUITES", "WHOLE_FRAGMENTS", "WHOLE_FRAMES", "BY_NAME", "ANGLES", "SYMMETRIC_CLASSES", "FRAME_GAPS", "data_root", "make_cases", "frame_gap_pairs", "fragment_error",
           "run_suite", "run_speed"]

ANGLES = (0, 30, 60, 90, 120, 150, 180)
SUITES = (
    "modelnet-copies", "modelnet-noise", "modelnet-density", "modelnet-resample", "modelnet-partial", "virtual-views", "scan-to-model",
    "7scenes-resample", "7scenes-partial", "3dmatch", "ablation-neighbours",
)
#: Run by name only (not by ``all``: minutes per pair and method): 3DMatch's fragment pairs whole
#: (~20k points each), as the field registers them, against the field's own FPFH-RANSAC pipeline.
WHOLE_FRAGMENTS = "3dmatch-whole"
WHOLE_FRAGMENT_METHODS = ("equivreg", "equivreg+icp", "fpfh-ransac+icp", "fpfh-ransac-5cm+icp")
#: By name only too: the 7-Scenes frame pairs of ``7scenes-partial`` whole (every second pixel of each
#: depth frame), as a depth camera gives them.
WHOLE_FRAMES = "7scenes-whole"
#: The suites run by name only, not by ``all``.
BY_NAME = (WHOLE_FRAGMENTS, WHOLE_FRAMES)
#: The suites of virtual scans of meshes (objects in the unit cube, not metres).
VIRTUAL_SUITES = ("virtual-views", "scan-to-model")
#: ``virtual-views``: the angle between a pair's two viewpoints, uniform in this range per pair (the
#: partial-overlap issue's 30–90°: from much overlap to little).
VIEW_ANGLES_DEG = (30.0, 90.0)
#: ``7scenes-partial``: the frame gaps of its pairs ``(f, f + gap)`` (the partial-overlap issue's, over
#: the 50 shared frames 8..57); 1 is the supplement's adjacent frames.
FRAME_GAPS = (1, 10, 25, 45)
#: ModelNet10's voxel grids in the data folder (:func:`data_root`).
MODELNET10_VOXELS = Path("modelnet10_voxels") / "modelnet10_vox32.npz"
_CONDITION = {"copies": "copy", "noise": "noise", "density": "density", "resample": "resample", "partial": "partial"}
#: The ModelNet40 classes that GeoTransformer's ``asymmetric`` ModelNet benchmark leaves out (its
#: ``modelnet`` dataset, after RPM-Net's protocol): shapes with a rotational symmetry, whose true
#: rotation is ambiguous.
SYMMETRIC_CLASSES = ("bottle", "bowl", "cone", "cup", "flower_pot", "lamp", "tent", "vase")
#: The supplement's ball radius 0.2 in the unit cube, in equivreg's frame (RMS radius 0.5; a
#: ModelNet shape in the unit cube has an RMS radius of about 0.35).
BALL_RADIUS = 0.2 * 0.5 / 0.35
_CHAMFER_POINTS = 2048


@dataclass(frozen=True, eq=False)
class Case:
    pair: RegistrationPair  # target ≈ source @ R.T + t
    max_angle: float
    category: str | None
    clean_source: np.ndarray  # [S, 3] the clean surface in the source frame (for the Chamfer metric)
    condition: str
    scan: bool = False  # a real scan (metres): 7-Scenes frames, 3DMatch fragments


def data_root() -> Path:
    """``$EQUIVREG_DATA`` or ``../shared/data`` beside the repository (or the working directory)."""
    if os.environ.get("EQUIVREG_DATA"):
        root = Path(os.environ["EQUIVREG_DATA"])
        if not root.is_dir():
            raise InputError(f"EQUIVREG_DATA={root}: no such folder (it should hold modelnet40_normal_resampled_subset etc.)")
        return root
    for base in (Path.cwd(), Path(__file__).resolve().parents[3]):
        if (base / ".." / "shared" / "data").is_dir():
            return (base / ".." / "shared" / "data").resolve()
    raise InputError("no data folder: set EQUIVREG_DATA to the folder holding modelnet40_normal_resampled_subset etc.")


def _shift(pair: RegistrationPair, rng: np.random.Generator) -> RegistrationPair:
    c = pair.target - pair.target.mean(axis=0)
    d = rng.normal(size=3)
    t = 0.5 * float(np.sqrt((c**2).sum(axis=1).mean())) * d / np.linalg.norm(d)
    return RegistrationPair(pair.source, pair.target + t, pair.rotation, pair.translation + t, pair.condition, pair.meta)


def _dense(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return points if len(points) <= _CHAMFER_POINTS else points[rng.choice(len(points), _CHAMFER_POINTS, replace=False)]


def _shape_dataset(dataset: str):
    from ..data.datasets import ModelNetResampledDataset, SourceDataset
    from ..data.prepare import PrepareConfig

    root = data_root()
    if dataset == "modelnet40":
        return ModelNetResampledDataset(root / "modelnet40_normal_resampled_subset", split="test"), "ModelNet40 subset (156 shapes, test list)"
    if dataset == "modelnet10":
        # Only the surface is used; the labelling insists on some inside query, which near-surface
        # queries give any closed shape (a single uniform query missed thin ones).
        cfg = PrepareConfig(surface_points=10_000, query_points=1, near_surface_points=256)
        return SourceDataset(root / MODELNET10_VOXELS, cfg, split="test"), "ModelNet10 test split (voxels 32³)"
    raise InputError(f"unknown dataset {dataset!r}: modelnet40 or modelnet10")


def _asymmetric_shapes(shapes) -> tuple[list[int], str]:
    """The indices of ``shapes`` outside :data:`SYMMETRIC_CLASSES`, and the label's note."""
    keep = [i for i, c in enumerate(shapes.categories) if c not in SYMMETRIC_CLASSES]
    return keep, f"symmetric classes dropped as GeoTransformer ({', '.join(SYMMETRIC_CLASSES)}): {len(keep)} shapes left"


def _skip_note(suite: str, label: str, skipped: list[str]) -> str:
    """``label`` noting the unusable shapes ``skipped`` (their errors), with a warning."""
    if not skipped:
        return label
    warnings.warn(f"{suite}: skipped {len(skipped)} unusable shape(s): {'; '.join(skipped[:3])}", stacklevel=4)  # make_cases' caller
    return f"{label}; {len(skipped)} unusable shape(s) skipped"


def _shape_cases(suite: str, angles: tuple[float, ...], limit: int | None, dataset: str, asymmetric: bool,
                 rng: np.random.Generator) -> tuple[list[Case], str]:
    """The ModelNet suites' (and the ablation's) pairs of ``limit`` shapes and their data label."""
    shapes, label = _shape_dataset(dataset)
    conditions = ["copy", "noise", "density"] if suite == "ablation-neighbours" else [_CONDITION[suite.split("-", 1)[1]]]
    angle_list = (180.0,) if suite == "ablation-neighbours" else angles
    pool = list(range(len(shapes)))
    if asymmetric:
        pool, note = _asymmetric_shapes(shapes)
        label = f"{label}; {note}"
    chosen = [pool[k] for k in evenly_spaced(len(pool), limit)]
    if len(chosen) < len(pool):
        label = f"{label}; {len(chosen)} of them, evenly spread"
    cases, skipped = [], []
    for i in chosen:
        try:
            rec = shapes[i]
        except InputError as exc:  # e.g. an empty ModelNet10 voxel grid: no surface to sample
            skipped.append(str(exc))
            continue
        for cond in conditions:
            for angle in angle_list:
                pair = _shift(CONDITIONS[cond](rec.surface, rng, float(angle)), rng)
                cases.append(Case(pair, float(angle), rec.category, _dense(rec.surface, rng), cond))
    return cases, _skip_note(suite, label, skipped)


def _unit_mesh(raw):
    """The mesh of a :class:`~equivreg.data.sources.RawShape` in the unit cube (normalised as
    :func:`~equivreg.data.prepare.label_shape` normalises the ModelNet10 suites' surfaces)."""
    from ..data.occnet import occnet_normalization

    mesh = raw.load_mesh()
    loc, scale = occnet_normalization(*mesh.bounds)
    return mesh.apply_translation(-loc).apply_scale(1.0 / scale)


def _mesh_cases(suite: str, mesh, category: str | None, angles: tuple[float, ...], rng: np.random.Generator) -> list[Case]:
    """A virtual-scan suite's pairs of one mesh, one per angle; the clean surface: :data:`_CHAMFER_POINTS`
    points of the whole mesh, moved into each pair's source frame."""
    import trimesh

    cases = []
    for angle in angles:
        if suite == "virtual-views":
            pair = virtual_view_pair(mesh, rng, angle_deg=float(rng.uniform(*VIEW_ANGLES_DEG)), max_angle_deg=float(angle))
        else:
            pair = scan_to_model_pair(mesh, rng, max_angle_deg=float(angle))
        M = pair.meta["source_from_input"]
        clean = np.asarray(trimesh.sample.sample_surface(mesh, _CHAMFER_POINTS, seed=rng)[0]) @ M[:3, :3].T + M[:3, 3]
        cases.append(Case(_shift(pair, rng), float(angle), category, clean, suite))
    return cases


def _virtual_cases(suite: str, angles: tuple[float, ...], limit: int | None, rng: np.random.Generator) -> tuple[list[Case], str]:
    """The virtual-scan suites' pairs of ``limit`` ModelNet10 test meshes (evenly spread) and their label."""
    from ..data.sources import discover

    raws = [s for s in discover(data_root() / MODELNET10_VOXELS) if s.split == "test"]
    chosen = [raws[k] for k in evenly_spaced(len(raws), limit)]
    scans = ("two virtual depth scans {:g}–{:g}° apart".format(*VIEW_ANGLES_DEG) if suite == "virtual-views"
             else "one virtual depth scan against 1024 points of the whole surface")
    label = f"ModelNet10 test split ({len(raws)} voxel grids 32³ as marching-cubes meshes in the unit cube), {scans}"
    if len(chosen) < len(raws):
        label = f"{label}; {len(chosen)} meshes, evenly spread"
    cases, skipped = [], []
    for raw in chosen:
        try:
            cases += _mesh_cases(suite, _unit_mesh(raw), raw.category, angles, rng)
        except InputError as exc:  # an empty voxel grid, or a view that missed the mesh
            skipped.append(str(exc))
    return cases, _skip_note(suite, label, skipped)


def frame_gap_pairs(frames: list[int], gap: int, test_from: int) -> list[tuple[int, int]]:
    """The pairs ``(f, f + gap)`` of ``frames`` whose later frame is a test frame (``>= test_from``) and
    whose earlier one is too, unless no pair has both (a gap longer than the test frames): then the
    earlier frame precedes the test frames, so fine-tuning may have seen it, but never the later one.

    >>> frame_gap_pairs(list(range(8, 58)), 45, 38)
    [(8, 53), (9, 54), (10, 55), (11, 56), (12, 57)]
    """
    have = set(frames)
    pairs = [(f, f + gap) for f in frames if f + gap in have and f + gap >= test_from]
    return [(i, j) for i, j in pairs if i >= test_from] or pairs


def _seven_scenes_cases(suite: str, angles: tuple[float, ...], limit: int | None, rng: np.random.Generator) -> tuple[list[Case], str]:
    """The 7-Scenes suites' pairs (``limit`` frames, or frame pairs per gap, evenly spread) and their label."""
    from ..data.scans import SEVEN_SCENES_TEST_FROM, SevenScenesSequence

    seq = SevenScenesSequence(data_root() / "7scenes_redkitchen_seq01")
    cases: list[Case] = []
    if suite == "7scenes-resample":
        test = [f for f in seq.frames if f >= SEVEN_SCENES_TEST_FROM]
        frames = [test[i] for i in evenly_spaced(len(test), limit)]
        label = f"7-Scenes redkitchen seq-01, test frames {test[0]}..{test[-1]} (held out of fine-tuning)"
        if len(frames) < len(test):
            label = f"{label}; {len(frames)} of them, evenly spread"
        for f in frames:
            pts = seq.points(f, stride=2)
            for angle in angles:
                pair = CONDITIONS["resample"](pts, rng, float(angle))
                clean = _dense(pts, rng)  # before the shift: the order of the draws fixes the pairs
                cases.append(Case(_shift(pair, rng), float(angle), None, clean, "resample", scan=True))
        return cases, label
    notes = []
    for gap in FRAME_GAPS:
        pairs = frame_gap_pairs(seq.frames, gap, SEVEN_SCENES_TEST_FROM)
        chosen = [pairs[k] for k in evenly_spaced(len(pairs), limit)]
        seen = [i for i, _ in chosen if i < SEVEN_SCENES_TEST_FROM]
        count = f"{len(chosen)} of {len(pairs)}" if len(chosen) < len(pairs) else str(len(pairs))
        notes.append(f"gap {gap}: {count} pairs" + (f" (earlier frames {seen[0]}..{seen[-1]}, of fine-tuning's)" if seen else ""))
        for i, j in chosen:
            for angle in angles:
                pair = adjacent_frames_pair(seq, i, j, rng, max_angle_deg=float(angle), stride=2, n=None if suite == WHOLE_FRAMES else 1024)
                clean = _dense(pair.source, rng)
                cases.append(Case(_shift(pair, rng), float(angle), None, clean, f"gap-{gap}", scan=True))
    label = (f"7-Scenes redkitchen seq-01, frame pairs (f, f + gap) with the later frame a test frame ({SEVEN_SCENES_TEST_FROM}.."
             f"{seq.frames[-1]}, held out of fine-tuning), the earlier one too where the gap allows: {', '.join(notes)}")
    return cases, label


def make_cases(suite: str, angles: tuple[float, ...], *, limit: int | None = None, dataset: str = "modelnet40",
               seed: int = 0, asymmetric: bool = False) -> tuple[list[Case], str]:
    """The pairs of a suite (``limit`` shapes/meshes/frames/fragment pairs, evenly spread; on
    ``7scenes-partial`` frame pairs per gap) and its data label; ``asymmetric``: without the shapes of
    :data:`SYMMETRIC_CLASSES` (ModelNet suites only)."""
    rng = np.random.default_rng(seed)
    if suite.startswith("modelnet-") or suite == "ablation-neighbours":
        return _shape_cases(suite, angles, limit, dataset, asymmetric, rng)
    if asymmetric:
        raise InputError(f"{suite}: asymmetric applies to the ModelNet suites only")
    if suite in VIRTUAL_SUITES:
        return _virtual_cases(suite, angles, limit, rng)
    if suite in ("7scenes-resample", "7scenes-partial", WHOLE_FRAMES):
        return _seven_scenes_cases(suite, angles, limit, rng)
    if suite in ("3dmatch", WHOLE_FRAGMENTS):
        from ..data.scans import ThreeDMatchScene

        scenes = [ThreeDMatchScene(p) for p in sorted((data_root() / "3dmatch").iterdir()) if p.is_dir()]
        pairs = [(scene, fp) for scene in scenes for fp in scene.gt_pairs()]
        chosen = evenly_spaced(len(pairs), limit)
        label = (f"3DMatch fragments of {len(scenes)} scenes ({len(chosen)} of {len(pairs)} ground-truth pairs"
                 f"{', whole fragments' if suite == WHOLE_FRAGMENTS else ', 1024 points of each'})")
        cases = []
        for k in chosen:
            scene, fp = pairs[k]
            for angle in angles:
                pair = fragment_pair(scene, fp, rng, max_angle_deg=float(angle), condition=suite, n=None if suite == WHOLE_FRAGMENTS else 1024)
                cases.append(Case(_shift(pair, rng), float(angle), scene.name, _dense(pair.source, rng), suite, scan=True))
        return cases, label
    raise InputError(f"unknown suite {suite!r}: choose from {', '.join(SUITES + BY_NAME)} (or all, speed)")


def _chamfer(case: Case, R: np.ndarray, t: np.ndarray, target: np.ndarray) -> float:
    """The modified Chamfer distance of the pose ``(R, t)`` (source frame to target frame)."""
    p = case.pair
    clean_target = case.clean_source @ p.rotation.T + p.translation  # the clean surface, true pose
    return modified_chamfer(p.source @ R.T + t, target, clean_target, case.clean_source @ R.T + t)


def fragment_error(case: Case, T: np.ndarray) -> np.ndarray:
    """The error ``T_gt⁻¹ · T_est`` ``[4, 4]`` (in fragment ``j``'s frame) of an estimate ``T`` (source to
    target frame) of a 3DMatch case: ``M⁻¹ E⁻¹ T M``, with ``M`` its ``source_from_fragment`` and ``E`` the
    case's true transform; ``T_est = T_gt · M⁻¹ E⁻¹ T M`` maps fragment ``j`` into ``i`` as ``T`` does."""
    p = case.pair
    E = np.eye(4)
    E[:3, :3], E[:3, 3] = p.rotation, p.translation
    M = p.meta["source_from_fragment"]
    return np.linalg.inv(M) @ np.linalg.inv(E) @ T @ M


def _evaluate(cases: list[Case], transforms: list[np.ndarray], rng: np.random.Generator) -> list[dict[str, float]]:
    """Per pair: rotation and translation errors, the modified Chamfer distance and whether it is right
    (:func:`chamfer_right`), and on 3DMatch cases the RMSE and translation error in the fragments' frames."""
    out = []
    for case, T in zip(cases, transforms):
        p = case.pair
        R, t = T[:3, :3], T[:3, 3]
        target = _dense(p.target, rng)
        chamfer = _chamfer(case, R, t, target)
        score = {
            "rot": float(rotation_errors(R[None], p.rotation[None])[0]),
            "trans": float(translation_errors(t, p.translation)),
            "chamfer": chamfer,
            # the clean source has the clean target's size: a rigid copy
            "chamfer_ok": chamfer_right(chamfer, _chamfer(case, p.rotation, p.translation, target), case.clean_source),
        }
        if p.meta.get("information") is not None:
            delta = fragment_error(case, T)
            score |= {"rmse": transformation_rmse(delta, p.meta["information"]), "te": float(np.linalg.norm(delta[:3, 3]))}
        out.append(score)
    return out


#: What counts as a wrong result for the failure flag (the partial-overlap issue's definition): more
#: than 10° off on objects; more than 15° or 0.3 m (RE/TE, the scans' units: metres) on scans.
WRONG_OBJECT_DEG, WRONG_SCAN_DEG, WRONG_SCAN_M = 10.0, 15.0, 0.3


def _wrong(case: Case, score: dict[str, Any]) -> bool:
    if case.scan:
        return score["rot"] > WRONG_SCAN_DEG or score.get("te", score["trans"]) > WRONG_SCAN_M
    return score["rot"] > WRONG_OBJECT_DEG


def _record(cases: list[Case], scores: list[dict[str, float]], idx: list[int]) -> dict[str, Any]:
    """The summary of the pairs ``idx``: :func:`summarize`, and :func:`summarize_registration` on 3DMatch."""
    rec: dict[str, Any] = summarize(*([scores[k][key] for k in idx] for key in ("rot", "trans", "chamfer", "chamfer_ok")))
    if all("reliable" in scores[k] for k in idx):
        rec |= flag_rates([not scores[k]["reliable"] for k in idx], [_wrong(cases[k], scores[k]) for k in idx])
    if all("rmse" in scores[k] for k in idx):
        rec |= summarize_registration([scores[k]["rmse"] for k in idx], [scores[k]["rot"] for k in idx], [scores[k]["te"] for k in idx],
                                      [cases[k].category for k in idx], [cases[k].pair.meta["fragments"] for k in idx])
    return rec


#: ``equivreg(VARIANT)``: the neighbourhoods of the supplement's ablation (on the paper's closed
#: form, the features being what it compares) or one of ``register``'s ``align`` modes, unrefined
#: (closed forms: what the hypotheses alone are worth) — except ``search``, refined like ``equivreg``.
_VARIANTS = {
    "knn": {"align": "features", "refine": "none", "radius": None},
    "ball": {"align": "features", "refine": "none", "radius": BALL_RADIUS, "ball": "random"},
    "kernel": {"align": "features", "refine": "none", "radius": KERNEL_RADIUS, "ball": "kernel"},
    "features": {"align": "features", "refine": "none"},
    "axes": {"align": "axes", "refine": "none"},
    "verify": {"align": "verify", "refine": "none"},
    "search": {"align": "search"},  # refined (fast), like equivreg
    "compiled": {"compile": True},  # the default with torch.compile of the encoder (its compilation timed too)
    "fpfh": {"descriptors": "fpfh"},  # the default, FPFH proposing on a poor fit even where the model has learned descriptors
    "learned": {"descriptors": "learned"},  # the default, the model's learned descriptors proposing
    "always": {"features": "always"},  # the default with the features (and their hypothesis) for every pair
    "fit": {"judging": "fit"},  # the default, choosing by fit alone where it is poor (no learned judge)
}


def _method_opts(method: str, weights: str | None, seed: int) -> tuple[str, dict]:
    """The method to run and its options. equivreg's model is loaded here, once, outside the
    timings; ``equivreg(VARIANT)`` picks a neighbourhood or alignment (:data:`_VARIANTS`);
    ``equivreg@NAME`` (or ``equivreg+icp@NAME``) runs with other weights than ``weights``."""
    method, _, own_weights = method.partition("@")
    name, paren, variant = method.partition("(")
    if paren and (not variant.endswith(")") or variant == ")"):
        name = method  # unbalanced or empty: not a method
    variant = variant.removesuffix(")")
    if name not in METHODS or (variant and (not name.startswith("equivreg") or variant not in _VARIANTS)):
        variants = ", ".join(f"equivreg({v})" for v in _VARIANTS)
        raise InputError(f"unknown method {method!r}: choose from {', '.join(METHODS)} (and {variants})")
    if not name.startswith("equivreg"):
        if own_weights:
            raise InputError(f"{method}@{own_weights}: only equivreg methods take weights")
        return name, {"seed": seed}

    from ..models import UntrainedModelWarning, load_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UntrainedModelWarning)
        model = load_model(own_weights or weights)
    opts = dict(_VARIANTS.get(variant, {}))
    if "radius" in opts:  # the ablation: these weights on other neighbourhoods
        model = _on_neighbourhood(model, opts.pop("radius"), opts.pop("ball", "random"))
    return name, {"model": model, "seed": seed, **opts}


def _on_neighbourhood(model: EquivRegModel, radius: float | None, ball: str) -> EquivRegModel:
    """The same weights with the edge layer on other neighbourhoods (a new model: config and layer agree)."""
    other = EquivRegModel(replace(model.encoder_config, radius=radius, ball=ball), model.decoder_config, local=model.local_config,
                          name=model.name, trained=model.trained)
    other.load_state_dict(model.state_dict())
    return other.to(next(model.parameters()).dtype).eval()


#: Beside :data:`DEFAULT_METHODS` on the scan suites (real and virtual) and in the speed table: the
#: global search (made for partial scans; on ModelNet shapes it changed nothing but the time).
SEARCH = "equivreg(search)"


def scan_methods(weights: str | None) -> tuple[str, ...]:
    """The default methods for the real-scan suites: as everywhere, plus ``equivreg(search)`` and
    ``equivreg@W-7scenes`` when weights fine-tuned on 7-Scenes ship beside ``weights`` (the default's
    name when ``None``)."""
    from ..models import DEFAULT_WEIGHTS, available_weights

    base = weights or DEFAULT_WEIGHTS
    tuned = (f"equivreg@{base}-7scenes",) if f"{base}-7scenes" in available_weights() else ()  # also for paths and init: models
    return _with_search(tuned)


def _with_search(extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    """:data:`DEFAULT_METHODS` with ``extra`` and :data:`SEARCH` after equivreg's two refined rows."""
    return (*DEFAULT_METHODS[:2], *extra, SEARCH, *DEFAULT_METHODS[2:])


def _run(name: str, pairs: list[tuple[np.ndarray, np.ndarray]], opts: dict, bar: tqdm) -> tuple[Estimates, float]:
    """A method's estimates for every pair and its seconds per pair (batched, or pair by pair)."""
    if METHODS[name].batched:
        estimates, sec = run_method(name, pairs, opts)
        bar.update(len(pairs))
        return estimates, sec
    transforms, total = [], 0.0
    for pr in pairs:
        one, s = run_method(name, [pr], opts)
        transforms.append(one.transforms[0])
        total += s
        bar.update()
    return Estimates(transforms), total / len(pairs)


def run_suite(suite: str, *, methods: tuple[str, ...] | None = None, angles: tuple[float, ...] = ANGLES,
              limit: int | None = None, weights: str | None = None, dataset: str = "modelnet40", seed: int = 0,
              progress: bool = True, asymmetric: bool = False) -> dict[str, Any]:
    """Run one suite: ``{"suite", "dataset", "results": [...], "per_class": {...}}`` (the JSON layout);
    ``asymmetric``: ModelNet suites without :data:`SYMMETRIC_CLASSES`."""
    if methods is None:
        if suite == "ablation-neighbours":
            methods = ("equivreg(knn)", "equivreg(ball)", "equivreg(kernel)")
        elif suite == WHOLE_FRAGMENTS:
            methods = WHOLE_FRAGMENT_METHODS
        else:
            methods = (scan_methods(weights) if suite.startswith(("7scenes", "3dmatch"))
                       else _with_search() if suite in VIRTUAL_SUITES else DEFAULT_METHODS)
    cases, label = make_cases(suite, tuple(angles), limit=limit, dataset=dataset, seed=seed, asymmetric=asymmetric)
    if not cases:
        raise InputError(f"{suite}: no pairs (check --limit and the data)")
    rng = np.random.default_rng(seed + 1)
    results, per_class = [], {}
    bar = tqdm(total=len(methods) * len(cases), desc=suite, unit="pair", disable=None if progress else True)
    with bar:
        for method in methods:
            name, opts = _method_opts(method, weights, seed)
            pairs = [(c.pair.source, c.pair.target) for c in cases]
            estimates, sec = _run(name, pairs, opts, bar)
            scores = _evaluate(cases, estimates.transforms, rng)
            if estimates.reliable is not None:
                for score, reliable in zip(scores, estimates.reliable):
                    score["reliable"] = reliable
            groups: dict[tuple, list[int]] = defaultdict(list)
            for k, c in enumerate(cases):
                groups[(c.condition, c.max_angle)].append(k)
            for (cond, angle), idx in sorted(groups.items(), key=lambda g: (g[0][0], g[0][1])):
                results.append({"method": method, "max_angle": angle, "condition": cond, **_record(cases, scores, idx), "seconds_per_pair": sec})
            classes: dict[str, list[float]] = defaultdict(list)
            for k, c in enumerate(cases):
                if c.category and c.max_angle == max(angles):
                    classes[c.category].append(scores[k]["rot"])
            if classes:
                per_class[method] = {cat: float(np.mean(v)) for cat, v in sorted(classes.items())}
    return {"suite": suite, "dataset": label, "results": results, "per_class": per_class}


def run_speed(*, methods: tuple[str, ...] | None = None, pairs: int = 32, weights: str | None = None, seed: int = 0, repeats: int = 3,
              progress: bool = True) -> dict[str, Any]:
    """Seconds for one pair alone, and pairs per second over ``pairs`` pairs (batched where the method
    batches), per method, in one run on ModelNet40 noisy pairs at 180° (1024 points); medians of
    ``repeats`` runs (the machines are shared and noisy)."""
    methods = methods or _with_search()
    cases, label = make_cases("modelnet-noise", (180.0,), limit=pairs, seed=seed)
    data = [(c.pair.source, c.pair.target) for c in cases]
    rows = []
    for method in tqdm(methods, desc="speed", unit="method", disable=None if progress else True):
        name, opts = _method_opts(method, weights, seed)
        run_method(name, data[:1], opts)  # warm-up
        single = float(np.median([run_method(name, data[:1], opts)[1] for _ in range(repeats)]))
        per_pair = float(np.median([run_method(name, data, opts)[1] for _ in range(repeats)]))
        rows.append({"method": method, "seconds_single": single, "pairs_per_s_batched": 1.0 / per_pair, "n": len(data),
                     "repeats": repeats})
    return {"suite": "speed", "dataset": f"{label}, modelnet-noise pairs at 180°", "results": rows}
