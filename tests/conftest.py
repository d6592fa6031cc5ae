"""Shared fixtures: fixed seeds, small asymmetric clouds, the shared data folder."""

from __future__ import annotations

import os
import random
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from equivreg.models import UntrainedModelWarning

SHARED_DATA = Path(os.environ.get("EQUIVREG_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data")).resolve()


@pytest.fixture(autouse=True)
def _seed_everything():
    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UntrainedModelWarning)
        yield


def asymmetric_cloud(n: int = 300, seed: int = 0) -> np.ndarray:
    """A centred-ish anisotropic cloud with no symmetry: ``[n, 3]`` float64."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * [1.0, 0.6, 0.3]
    pts[:, 0] += 0.4 * pts[:, 1] ** 2  # bend: breaks the reflection symmetries
    return pts


def rotated(pts: np.ndarray, seed: int, max_angle: float = 180.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(moved, R, t)``: ``pts`` turned by the paper's protocol, shifted by ``t`` and permuted (seeded)."""
    from equivreg.geometry import random_rotation

    R = random_rotation(1, max_angle, generator=torch.Generator().manual_seed(seed))[0].numpy()
    t = np.random.default_rng(seed).uniform(-3, 3, size=3)
    return (pts @ R.T + t)[np.random.default_rng(seed).permutation(len(pts))], R, t


@pytest.fixture
def cloud() -> np.ndarray:
    return asymmetric_cloud()


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    return SHARED_DATA
