"""The virtual-scan suites (virtual-views, scan-to-model) and 7scenes-partial's frame gaps."""

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from equivreg.data.perturb import adjacent_frames_pair, scan_to_model_pair, virtual_view_pair
from equivreg.data.scans import SevenScenesSequence
from equivreg.data.shapes import procedural_mesh
from equivreg.data.sources import MODELNET10_CLASSES
from equivreg.evaluate import benchmark, make_cases, run_suite
from equivreg.evaluate import format_suite
from equivreg.evaluate.benchmark import FRAME_GAPS, VIEW_ANGLES_DEG, VIRTUAL_SUITES, frame_gap_pairs


def _moved(points, M):
    return points @ M[:3, :3].T + M[:3, 3]


def _distance_to_mesh(mesh, M, points):
    """Exact distances of ``points`` to ``mesh`` moved by ``M`` ``[4, 4]`` (Open3D)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(_moved(mesh.vertices, M).astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def _in_source_frame(pair):
    """The target moved back by the stored truth (``target ≈ source @ R.T + t``)."""
    return (pair.target - pair.translation) @ pair.rotation


def _nearest(points, query):
    return cKDTree(points).query(query)[0]


@pytest.mark.parametrize("family", ["mug", "box-stack"])
@pytest.mark.parametrize("builder", [virtual_view_pair, scan_to_model_pair])
def test_the_truth_puts_both_clouds_on_the_mesh(builder, family):
    mesh = procedural_mesh(family)
    pair = builder(mesh, np.random.default_rng(1), max_angle_deg=180.0)
    M = pair.meta["source_from_input"]  # the mesh's frame into the source's
    assert pair.source.shape == pair.target.shape == (1024, 3)
    assert type(pair.source) is type(pair.target) is np.ndarray  # not trimesh's TrackedArray: register refuses that
    assert _distance_to_mesh(mesh, M, pair.source).max() < 1e-3
    assert _distance_to_mesh(mesh, M, _in_source_frame(pair)).max() < 1e-3
    assert np.median(_distance_to_mesh(mesh, M, pair.target)) > 0.02  # not without the truth


def test_virtual_views_overlap_partially():
    mesh = procedural_mesh("mug")
    pair = virtual_view_pair(mesh, np.random.default_rng(1), angle_deg=60.0)
    gaps = _nearest(pair.source, _in_source_frame(pair))
    assert (gaps < 0.02).mean() > 0.2 and (gaps > 0.05).mean() > 0.1  # a shared part, and a part the source never saw
    surface = _moved(trimesh.sample.sample_surface(mesh, 4000, seed=0)[0], pair.meta["source_from_input"])
    assert (_nearest(pair.source, surface) > 0.1).mean() > 0.15  # one view: the far side is missing


def test_scan_to_model_target_covers_the_whole_surface():
    mesh = procedural_mesh("mug")
    pair = scan_to_model_pair(mesh, np.random.default_rng(1))
    surface = _moved(trimesh.sample.sample_surface(mesh, 4000, seed=0)[0], pair.meta["source_from_input"])
    assert _nearest(_in_source_frame(pair), surface).max() < 0.12  # every part of the surface has target points
    assert (_nearest(pair.source, surface) > 0.1).mean() > 0.15  # the scan: only what one camera sees


def test_frame_gap_pairs_keep_the_later_frame_held_out():
    frames = list(range(8, 58))  # the shared frames; 38 on are test frames
    assert frame_gap_pairs(frames, 1, 38) == [(f, f + 1) for f in range(38, 57)]  # both held out: today's adjacent pairs
    assert frame_gap_pairs(frames, 10, 38) == [(f, f + 10) for f in range(38, 48)]
    assert frame_gap_pairs(frames, 25, 38) == [(f, f + 25) for f in range(13, 33)]  # no room for both: the later one only
    assert frame_gap_pairs([f for f in frames if f != 45], 1, 38) == [(f, f + 1) for f in range(38, 57) if 45 not in (f, f + 1)]
    assert frame_gap_pairs(frames, 50, 38) == []


@pytest.mark.parametrize("suite", VIRTUAL_SUITES)
def test_virtual_suites_scan_modelnet10_meshes(suite, shared_data):
    cases, label = make_cases(suite, (90.0,), limit=2, seed=3)
    assert len(cases) == 2 and "ModelNet10 test split" in label and "2 meshes" in label
    for c in cases:
        p = c.pair
        assert c.condition == suite and not c.scan and c.category in MODELNET10_CLASSES
        assert np.degrees(np.arccos((np.trace(p.rotation) - 1) / 2)) <= 90.0 + 1e-9 and np.linalg.norm(p.translation) > 0
        assert len(c.clean_source) == benchmark._CHAMFER_POINTS and 0.95 < pdist(c.clean_source).max() <= np.sqrt(3)  # unit cube
        back = _in_source_frame(p)
        assert np.median(_nearest(c.clean_source, p.source)) < 0.03 and np.median(_nearest(c.clean_source, back)) < 0.03
        if suite == "virtual-views":
            assert VIEW_ANGLES_DEG[0] <= p.meta["view_angle_deg"] <= VIEW_ANGLES_DEG[1]
        else:
            assert _nearest(back, c.clean_source).max() < 0.15  # the model: the whole surface


def test_7scenes_partial_reports_each_gap_apart(shared_data):
    cases, label = make_cases("7scenes-partial", (180.0,), limit=2)
    frames = {g: [c.pair.meta["frames"] for c in cases if c.condition == f"gap-{g}"] for g in FRAME_GAPS}
    assert frames == {1: [(38, 39), (56, 57)], 10: [(38, 48), (47, 57)], 25: [(13, 38), (32, 57)], 45: [(8, 53), (12, 57)]}
    assert all(c.scan for c in cases) and "earlier frames 13..32" in label
    # gap 1 first, with the draws of the adjacent-frames suite as it was: the same pairs
    seq, rng = SevenScenesSequence(shared_data / "7scenes_redkitchen_seq01"), np.random.default_rng(0)
    first = benchmark._shift(adjacent_frames_pair(seq, 38, 39, rng, max_angle_deg=180.0, stride=2), rng)
    assert np.array_equal(first.target, cases[0].pair.target) and np.array_equal(first.rotation, cases[0].pair.rotation)
    res = run_suite("7scenes-partial", methods=("pca",), angles=(180.0,), limit=1, progress=False)
    assert [(r["condition"], r["n"]) for r in res["results"]] == [(f"gap-{g}", 1) for g in FRAME_GAPS]
    table = format_suite(res)  # one set of tables per gap, in order, none overwriting another
    positions = [table.index(f"**7scenes-partial (gap-{g})**") for g in FRAME_GAPS]
    assert positions == sorted(positions)


def test_7scenes_whole_gives_the_partial_suites_frame_pairs_whole(shared_data):
    """``7scenes-whole``: the frame pairs of ``7scenes-partial`` with every (second-pixel) point; by name only."""
    whole, label = make_cases("7scenes-whole", (180.0,), limit=1)
    sampled, _ = make_cases("7scenes-partial", (180.0,), limit=1)
    assert [c.pair.meta["frames"] for c in whole] == [c.pair.meta["frames"] for c in sampled]
    assert min(len(c.pair.source) for c in whole) > 10 * 1024 and all(len(c.pair.source) == 1024 for c in sampled)
    assert "7scenes-whole" in benchmark.BY_NAME and "7scenes-whole" not in benchmark.SUITES
