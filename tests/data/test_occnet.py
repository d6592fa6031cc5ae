import errno
import os
from pathlib import Path

import numpy as np
import pytest

from equivreg._files import TMP_SUFFIX
from equivreg.data.occnet import (
    SHAPE_MARKER,
    ShapeRecord,
    is_occnet_shape,
    occnet_normalization,
    read_occnet_shape,
    remove_interrupted_writes,
    write_occnet_shape,
    written_by_equivreg,
)
from equivreg.errors import InputError


def record():
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.55, 0.55, size=(1001, 3))
    return ShapeRecord("s", rng.normal(size=(50, 3)), rng.normal(size=(50, 3)), q, np.linalg.norm(q, axis=1) < 0.4, np.array([1.0, 2, 3]), 2.5, "cat")


def test_round_trip_in_the_occnet_layout(tmp_path):
    rec = record()
    write_occnet_shape(tmp_path / "s", rec)
    assert is_occnet_shape(tmp_path / "s")
    with np.load(tmp_path / "s" / "points.npz") as z:
        assert z["points"].dtype == np.float16 and z["occupancies"].dtype == np.uint8  # OccNet's encoding
        assert set(z.files) == {"points", "occupancies", "loc", "scale"}
    with np.load(tmp_path / "s" / "pointcloud.npz") as z:
        assert set(z.files) == {"points", "normals", "loc", "scale"}
    back = read_occnet_shape(tmp_path / "s", category="cat")
    assert np.array_equal(back.occupancy, rec.occupancy)  # packbits with a length that is no multiple of 8
    assert np.allclose(back.queries, rec.queries, atol=1e-3)  # float16
    assert np.allclose(back.surface, rec.surface, atol=1e-6) and back.scale == pytest.approx(2.5)
    assert np.allclose(back.loc, [1, 2, 3]) and back.category == "cat"
    assert not list(tmp_path.glob(".s.*"))  # no temporary folder left


def test_overwrite_and_errors(tmp_path):
    write_occnet_shape(tmp_path / "s", record())
    write_occnet_shape(tmp_path / "s", record())  # replaces atomically
    with pytest.raises(InputError, match="no pointcloud.npz"):
        read_occnet_shape(tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "pointcloud.npz").write_bytes(b"junk")
    with pytest.raises(InputError, match="unreadable"):
        read_occnet_shape(tmp_path / "bad")
    with pytest.raises(InputError, match="come together"):
        ShapeRecord("x", np.zeros((3, 3)), queries=np.zeros((2, 3)))


def test_normalization_matches_occnet():
    loc, scale = occnet_normalization(np.array([0.0, 0, 0]), np.array([2.0, 1, 1]), padding=0.1)
    assert np.allclose(loc, [1, 0.5, 0.5]) and scale == pytest.approx(2 / 0.9)
    with pytest.raises(InputError):
        occnet_normalization(np.zeros(3), np.zeros(3))


def test_a_folder_equivreg_did_not_write_is_never_replaced(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "thesis.tex").write_text("years of work")
    with pytest.raises(InputError, match="not written by equivreg"):
        write_occnet_shape(tmp_path / "s", record())
    assert [p.name for p in tmp_path.iterdir()] == ["s"] and (tmp_path / "s" / "thesis.tex").read_text() == "years of work"
    write_occnet_shape(tmp_path / "t", record())
    assert written_by_equivreg(tmp_path / "t") and not written_by_equivreg(tmp_path / "s")


def test_only_the_leftovers_of_killed_writes_are_cleaned(tmp_path):
    killed = tmp_path / f".s.k1{TMP_SUFFIX}"  # what a write killed after its first file leaves
    killed.mkdir()
    (killed / SHAPE_MARKER).touch()
    (killed / "pointcloud.npz").write_bytes(b"partial")
    (tmp_path / f".t.k2{TMP_SUFFIX}").mkdir()  # killed before its marker
    foreign = [tmp_path / ".my.data", tmp_path / f".u.k3{TMP_SUFFIX}", tmp_path / "s"]  # no marker inside
    for folder in foreign:
        folder.mkdir()
        (folder / "thesis.tex").write_text("keep me")
    remove_interrupted_writes(tmp_path)
    assert sorted(tmp_path.iterdir()) == sorted(foreign) and all((f / "thesis.tex").is_file() for f in foreign)


def test_a_failed_replacement_keeps_the_old_version(tmp_path, monkeypatch):
    write_occnet_shape(tmp_path / "s", record())
    before = (tmp_path / "s" / "points.npz").read_bytes()
    real_replace = os.replace

    def failing(src, dst):
        if Path(dst) == tmp_path / "s" and Path(src).name.endswith(TMP_SUFFIX):
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    new = record()
    with pytest.raises(OSError):
        write_occnet_shape(tmp_path / "s", ShapeRecord("s", new.surface, queries=new.queries[:10], occupancy=new.occupancy[:10]))
    assert [p.name for p in tmp_path.iterdir()] == ["s"] and (tmp_path / "s" / "points.npz").read_bytes() == before
