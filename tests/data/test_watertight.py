"""Exact occupancy labels and watertight repair, checked against analytic inside tests."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from equivreg.data.watertight import (
    box_queries,
    ensure_watertight,
    has_self_intersections,
    is_watertight,
    label_occupancy,
    make_watertight,
    mesh_occupancy_agreement,
    mesh_problem,
    occupancy,
    occupancy_agreement,
    occupancy_iou,
)
from equivreg.errors import InputError

CENTRE = np.array([3.0, -2.0, 5.0])  # off the origin: repairs must come back in the input's coordinates
EXTENTS = np.array([1.0, 0.8, 0.6])


def in_box(q: np.ndarray, centre=CENTRE, extents=EXTENTS) -> np.ndarray:
    return (np.abs(q - centre) < np.asarray(extents) / 2).all(axis=1)


def box_mesh(centre=CENTRE, extents=EXTENTS) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


def in_torus(q: np.ndarray) -> np.ndarray:
    return (np.hypot(q[:, 0], q[:, 1]) - 1.0) ** 2 + q[:, 2] ** 2 < 0.3**2


SOLIDS = {
    "icosphere": (lambda: trimesh.creation.icosphere(subdivisions=4), lambda q: np.linalg.norm(q, axis=1) < 1.0),
    "box": (box_mesh, in_box),
    "torus": (lambda: trimesh.creation.torus(1.0, 0.3, major_sections=64, minor_sections=32), in_torus),
}


@pytest.mark.parametrize("kind", sorted(SOLIDS))
def test_occupancy_matches_analytic_solid(kind):
    make, inside = SOLIDS[kind]
    mesh = make()
    assert is_watertight(mesh)
    agreement = mesh_occupancy_agreement(mesh, inside, n_queries=50_000)
    assert agreement.iou >= 0.99, agreement  # only the tessellation differs
    assert 0.05 < agreement.reference_inside_fraction < 0.9


def test_inverted_normals_label_correctly_and_are_reoriented():
    mesh = box_mesh()
    mesh.invert()
    assert mesh.volume < 0 and not is_watertight(mesh)
    q = box_queries(mesh.bounds, 20_000, seed=1)
    assert occupancy_iou(occupancy(mesh, q), in_box(q)) >= 0.999  # ray parity ignores orientation
    fixed = ensure_watertight(mesh)
    assert fixed.metadata["repair"] == "reoriented" and len(fixed.faces) == 12
    assert is_watertight(fixed) and fixed.volume == pytest.approx(np.prod(EXTENTS))


@pytest.mark.parametrize("removed", [[0], [4, 5]], ids=["one-triangle", "one-side"])
def test_box_with_removed_face_is_repaired(removed):
    box = box_mesh()
    open_box = trimesh.Trimesh(box.vertices, np.delete(box.faces, removed, axis=0), process=False)
    assert not is_watertight(open_box)
    with pytest.raises(InputError, match="open edge"):
        occupancy(open_box, np.zeros((1, 3)))
    repaired = make_watertight(open_box, resolution=64)
    assert repaired.is_watertight and is_watertight(repaired)
    assert repaired.metadata["voxel_agreement"] >= 0.99  # its inside test agrees with the voxel interior
    assert np.abs(repaired.bounds - box.bounds).max() < 2 * repaired.metadata["pitch"]
    agreement = mesh_occupancy_agreement(repaired, in_box, n_queries=50_000)
    assert agreement.iou >= 0.95, agreement


def test_overlapping_boxes_repair_to_their_union():
    other = (CENTRE + [0.5, 0.3, 0.2], [0.8, 0.8, 0.8])
    union = trimesh.util.concatenate([box_mesh(), box_mesh(*other)])
    assert union.is_watertight  # every edge has two faces ...
    assert has_self_intersections(union) and not is_watertight(union)  # ... but parity is wrong in the overlap
    with pytest.raises(InputError, match="self-intersecting"):
        occupancy(union, np.zeros((1, 3)))
    repaired = make_watertight(union, resolution=64)
    assert is_watertight(repaired) and repaired.metadata["voxel_agreement"] >= 0.99
    agreement = mesh_occupancy_agreement(repaired, lambda q: in_box(q) | in_box(q, *other), n_queries=50_000)
    assert agreement.iou >= 0.95, agreement


def test_label_occupancy_is_exact_for_watertight_and_repairs_otherwise():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    q = box_queries(sphere.bounds, 5_000, seed=2)
    assert ensure_watertight(sphere).metadata["repair"] == "none"
    np.testing.assert_array_equal(label_occupancy(sphere, q), occupancy(sphere, q))
    holed = trimesh.Trimesh(sphere.vertices, sphere.faces[5:], process=False)
    assert occupancy_iou(label_occupancy(holed, q, resolution=32), np.linalg.norm(q, axis=1) < 1) >= 0.9


def test_has_self_intersections_is_false_for_clean_solids():
    assert not has_self_intersections(trimesh.creation.torus(1.0, 0.3))
    assert not has_self_intersections(make_watertight(box_mesh(), resolution=24))


BAD = {
    "no faces": (trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64), process=False), "no faces"),
    "nan vertex": (trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]], [[0, 1, 2]], process=False), "NaN"),
    "zero area": (trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False), "zero surface area"),
    "plane": (trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]])
              .apply_transform(trimesh.transformations.rotation_matrix(0.4, [1, 1, 0])), "one plane"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD))
def test_unusable_meshes_raise_input_error_with_reason(case):
    mesh, fragment = BAD[case]
    assert fragment in mesh_problem(mesh)
    assert not is_watertight(mesh)
    name = "chair_0001.off"
    for call in (lambda: make_watertight(mesh, name=name), lambda: occupancy(mesh, np.zeros((2, 3)), name=name)):
        with pytest.raises(InputError) as info:
            call()
        message = str(info.value)
        assert message.startswith(f"{name}: ") and fragment in message and "\n" not in message
        assert info.value.reason in message


def test_degenerate_after_repair_raises():
    slab = trimesh.creation.box(extents=(1.0, 1.0, 1e-3))  # closed, but thinner than a voxel
    slab.faces = slab.faces[1:]  # and open, so it needs the repair
    with pytest.raises(InputError, match="empty interior") as info:
        make_watertight(slab, resolution=64)
    assert "plane" in info.value.reason


def test_bad_arguments_raise_input_error():
    box = box_mesh()
    with pytest.raises(InputError, match="unknown repair method"):
        make_watertight(box, method="poisson")
    with pytest.raises(InputError, match="resolution"):
        make_watertight(box, resolution=2)
    with pytest.raises(InputError, match=r"\[Q, 3\]"):
        occupancy(box, np.zeros((4, 2)))
    with pytest.raises(InputError, match="odd"):
        occupancy(box, np.zeros((4, 3)), nsamples=2)
    with pytest.raises(InputError, match="not a triangle mesh"):
        occupancy("box.off", np.zeros((4, 3)))
    assert occupancy(box, np.zeros((0, 3))).shape == (0,)
    assert occupancy((box.vertices, box.faces), CENTRE[None]).tolist() == [True]  # (vertices, faces) works too


def test_iou_definition():
    a = np.array([1, 1, 0, 0], dtype=bool)
    b = np.array([1, 0, 1, 0], dtype=bool)
    assert occupancy_iou(a, b) == pytest.approx(1 / 3)  # |A ∩ B| / |A ∪ B|
    assert occupancy_iou(a, a) == 1.0 and occupancy_iou(~a & a, ~a & a) == 1.0  # two empty sets agree
    agreement = occupancy_agreement(a, b)
    assert agreement.accuracy == 0.5 and agreement.n_queries == 4
    with pytest.raises(InputError):
        occupancy_iou(a, b[:3])
