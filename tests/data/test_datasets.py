import numpy as np
import pytest
import torch

from equivreg.data.datasets import ModelNetResampledDataset, OccNetDataset, SourceDataset, open_dataset
from equivreg.data.loaders import OccupancySamples, PairSamples, RandomCounts, make_loader
from equivreg.data.occnet import ShapeRecord, write_occnet_shape
from equivreg.data.prepare import PrepareConfig
from equivreg.data.sources import discover
from equivreg.errors import InputError

SMALL = PrepareConfig(surface_points=2000, query_points=3000)


@pytest.fixture(scope="module")
def procedural():
    return SourceDataset("procedural:4", SMALL)


def test_procedural_source_gives_exactly_labelled_shapes(procedural):
    assert len(procedural) == 4 and procedural.names[0] == "blob-00000"
    rec = procedural[1]
    assert rec.surface.shape == (2000, 3) and rec.normals.shape == (2000, 3)
    assert rec.queries.shape == (3000, 3) and rec.occupancy.dtype == bool and 0 < rec.occupancy.mean() < 0.6
    assert np.abs(rec.queries).max() <= 0.55 and np.abs(rec.surface).max() <= 0.5 + 1e-9
    assert procedural[1] is rec  # cached


def test_occnet_dataset_reads_prepared_folders_and_splits(tmp_path, procedural):
    for i, split in enumerate(["train", "train", "test"]):
        r = procedural[i]
        write_occnet_shape(tmp_path / r.name, ShapeRecord(r.name, r.surface, r.normals, r.queries, r.occupancy, r.loc, r.scale))
    (tmp_path / "train.lst").write_text(f"{procedural.names[0]}\n{procedural.names[1]}\n")
    assert len(OccNetDataset(tmp_path)) == 3
    train = open_dataset(tmp_path, split="train")
    assert isinstance(train, OccNetDataset) and train.names == procedural.names[:2]
    assert np.array_equal(train[0].occupancy, procedural[0].occupancy)
    with pytest.raises(InputError, match="no val.lst"):
        OccNetDataset(tmp_path, split="val")


def test_modelnet_resampled(shared_data):
    root = shared_data / "modelnet40_normal_resampled_subset"
    ds = open_dataset(root, split="test")
    assert isinstance(ds, ModelNetResampledDataset) and len(ds) == 156
    rec = ds[0]
    assert rec.surface.shape == (10000, 3) and rec.queries is None and rec.category == ds.categories[0]
    assert (rec.surface.max(axis=0) - rec.surface.min(axis=0)).max() == pytest.approx(1.0)
    assert np.allclose(np.linalg.norm(rec.normals, axis=1), 1.0, atol=1e-3)


def test_voxel_source_discovers_modelnet10(shared_data):
    shapes = discover(shared_data / "modelnet10_voxels" / "modelnet10_vox32.npz")
    assert len(shapes) == 3991 + 908
    assert shapes[0].split == "train" and shapes[0].category in ("bathtub", "bed", "chair", "desk", "dresser", "monitor", "night_stand", "sofa", "table", "toilet")
    assert len({s.name for s in shapes}) == len(shapes)


def test_occupancy_samples_are_reproducible_and_consistent(procedural):
    samples = OccupancySamples(procedural, n_points=256, n_queries=512, noise=0.0, seed=3)
    a, b = samples[2], samples[2]
    assert all(torch.equal(a[k], b[k]) for k in a)
    samples.set_epoch(1)
    assert not torch.equal(samples[2]["points"], a["points"])
    # normalised like inference: centroid 0, RMS radius 0.5
    assert torch.allclose(a["points"].mean(0), torch.zeros(3), atol=1e-5)
    assert float(a["points"].norm(dim=1).square().mean().sqrt()) == pytest.approx(0.5, rel=1e-4)
    # the labels hold in the rotated, normalised frame: map the queries back and ask the exact solid
    from equivreg.data.shapes import procedural_shape

    rec, shape = procedural[2], procedural_shape(*procedural.shapes[2].key)
    q = a["queries"].double().numpy() * float(a["scale"]) + a["centroid"].double().numpy()
    q_record = q @ a["rotation"].double().numpy()  # back to the record's (OccNet) frame
    exact = shape.contains(q_record * rec.scale + rec.loc)
    assert (exact == a["occupancy"].numpy().astype(bool)).mean() > 0.999  # float32 round-off at the surface


def test_pair_samples_and_random_counts(procedural):
    from scipy.spatial import cKDTree

    pairs = PairSamples(procedural, n_points=300, n_queries=128, noise=0.0, seed=1)
    s = pairs[0]
    R = s["rotation"].double()
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=R.dtype), atol=1e-5)
    # direction: the source, un-normalised and rotated by R, lies on the target's surface
    src = (s["source_points"].double() * s["source_scale"] + s["source_centroid"]) @ R.T
    tgt = s["target_points"].double() * s["target_scale"] + s["target_centroid"]
    d_right = np.median(cKDTree(tgt.numpy()).query(src.numpy())[0])
    d_wrong = np.median(cKDTree(tgt.numpy()).query((src @ R @ R).numpy())[0])  # R applied the other way
    assert d_right < 0.5 * d_wrong
    assert s["source_points"].shape == (300, 3) and s["target_queries"].shape == (128, 3)
    collate = RandomCounts({"source_points": (100, 300), "target_points": (100, 300)}, seed=0)
    loader = make_loader(pairs, batch_size=2, workers=0, collate=collate)
    batches = list(loader)
    assert len(batches) == 2
    n1, n2 = batches[0]["source_points"].shape[1], batches[0]["target_points"].shape[1]
    assert 100 <= n1 <= 300 and 100 <= n2 <= 300
    again = list(make_loader(pairs, batch_size=2, workers=0, collate=collate))
    assert torch.equal(again[0]["target_points"], batches[0]["target_points"])  # seeded shuffle and counts
    cut = batches[0]["source_points"]  # the kept prefix is normalised again, like at inference
    assert torch.allclose(cut.mean(dim=1), torch.zeros(2, 3), atol=1e-5)
    assert torch.allclose(cut.square().sum(-1).mean(1).sqrt(), torch.full((2,), 0.5), atol=1e-4)
    with pytest.raises(InputError):
        RandomCounts({"x": (0, 5)})
    shared = RandomCounts({"source_points": (100, 300), "target_points": (100, 300)}, seed=0, shared=True)
    for b in make_loader(pairs, batch_size=2, workers=0, collate=shared):  # one density per pair
        assert b["source_points"].shape == b["target_points"].shape and 100 <= b["source_points"].shape[1] <= 300
    with pytest.raises(InputError, match="one range"):
        RandomCounts({"source_points": (100, 300), "target_points": (100, 200)}, shared=True)


def test_loader_workers_do_not_change_the_batches(procedural):
    samples = OccupancySamples(procedural, n_points=128, n_queries=64, seed=2)
    collate = RandomCounts({"points": (64, 128)}, seed=1)
    epochs = {}
    for workers in (0, 2):
        serial_loader = make_loader(samples, batch_size=2, workers=workers, collate=collate, seed=5)
        for epoch in (0, 1):
            samples.set_epoch(epoch)
            epochs[workers, epoch] = list(serial_loader)
    for epoch in (0, 1):
        for a, b in zip(epochs[0, epoch], epochs[2, epoch]):
            assert all(torch.equal(a[k], b[k]) for k in a)
    # a new epoch draws new points, with workers too
    assert not torch.equal(epochs[2, 0][0]["queries"], epochs[2, 1][0]["queries"])


def test_epoch_batches_shard_ranks_and_resume():
    from itertools import islice

    from equivreg.data.loaders import EpochBatches

    r0 = list(islice(iter(EpochBatches(20, 2, seed=3, rank=0, world=2)), 10))
    r1 = list(islice(iter(EpochBatches(20, 2, seed=3, rank=1, world=2)), 10))
    first_epoch = [i for b in r0[:5] + r1[:5] for _, i in b]
    assert sorted(first_epoch) == list(range(20))  # the ranks split an epoch without overlap
    assert all(e == 0 for b in r0[:5] for e, _ in b) and all(e == 1 for b in r0[5:] for e, _ in b)
    resumed = list(islice(iter(EpochBatches(20, 2, seed=3, rank=0, world=2, start=7)), 3))
    assert resumed == r0[7:10]  # starting at batch 7 is skipping 7 batches
    with pytest.raises(InputError, match="no full batch"):
        EpochBatches(3, 2, world=2)


def test_fps_sampling_matches_inference_and_cuts_consistently(procedural):
    from equivreg.cloud import farthest_point_sample

    samples = OccupancySamples(procedural, n_points=200, n_queries=16, noise=0.0, seed=4, fps=True)
    s = samples[0]
    pts = s["points"].double().numpy() * float(s["scale"]) + s["centroid"].double().numpy()
    # a prefix of an FPS ordering is the FPS sample of that size: RandomCounts' cut stays FPS
    assert np.allclose(farthest_point_sample(pts, 50), pts[:50], atol=1e-5)
    # FPS spreads points evenly: the smallest gap is much larger than for random sampling
    from scipy.spatial import cKDTree

    random_pts = OccupancySamples(procedural, n_points=200, n_queries=16, noise=0.0, seed=4)[0]["points"].numpy()
    gap = lambda p: cKDTree(p).query(p, k=2)[0][:, 1].min()  # noqa: E731
    assert gap(s["points"].numpy()) > 2 * gap(random_pts)


def test_cropped_pairs_are_partial_views_with_whole_shape_queries(procedural):
    """``crop``: each cloud is the part of a larger sample on one side of its own plane (the same
    count), while its queries and labels still cover the whole shape."""
    whole = PairSamples(procedural, n_points=300, n_queries=128, noise=0.0, seed=1)[0]
    cropped = PairSamples(procedural, n_points=300, n_queries=128, noise=0.0, seed=1, crop=0.5)[0]
    assert cropped["source_points"].shape == whole["source_points"].shape == (300, 3)
    # a half view: the raw centroid of the cropped cloud lies far from the whole cloud's, relative to its size
    shift = float((cropped["source_centroid"] - whole["source_centroid"]).norm() / whole["source_scale"])
    assert shift > 0.3
    assert cropped["source_queries"].shape == (128, 3) and 0 < float(cropped["source_occupancy"].mean()) < 1
    same = PairSamples(procedural, n_points=300, n_queries=128, noise=0.0, seed=1, crop=1.0)[0]
    assert torch.equal(same["source_points"], whole["source_points"])  # crop 1 draws exactly as before
