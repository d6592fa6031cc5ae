"""Pictures of a registration: the two clouds before and after, seen from three sides."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from ._files import atomic_path
from .errors import InputError

if TYPE_CHECKING:
    from .registration import RegistrationResult

__all__ = ["plot_registration", "SOURCE_COLOUR", "TARGET_COLOUR"]

#: One colour per cloud, the same in every picture (colour-blind safe: Okabe-Ito orange and blue).
SOURCE_COLOUR, TARGET_COLOUR = "#E69F00", "#0072B2"
#: At most this many points of each cloud are drawn (evenly strided): enough to see a fit.
DRAWN_POINTS = 4000
_VIEWS = (("top (x, y)", 0, 1), ("front (x, z)", 0, 2), ("side (y, z)", 1, 2))


def plot_registration(source: np.ndarray, target: np.ndarray, result: RegistrationResult,
                      path: str | os.PathLike[str], *, title: str | None = None) -> None:
    """Write a PNG of ``source`` and ``target`` ``[N, 3]`` before (top row) and after ``result`` (bottom
    row), each row seen from three sides in the target's frame; one colour per cloud.

    Raises :class:`~equivreg.errors.InputError` if matplotlib is missing (``pip install equivreg[plot]``)
    or the folder of ``path`` does not exist.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("pictures need matplotlib: pip install 'equivreg[plot]'") from None
    if not os.path.isdir(os.path.dirname(os.path.abspath(path))):
        raise InputError(f"{path}: folder {os.path.dirname(os.path.abspath(path))} does not exist")
    from .registration.scoring import strided

    src, tgt, moved = (strided(np.asarray(p), len(p), DRAWN_POINTS) for p in (source, target, result.apply(source)))
    fig, axes = plt.subplots(2, 3, figsize=(12, 8.2))
    for row, (label, shown) in enumerate((("before", src), ("after", moved))):
        for col, (view, i, j) in enumerate(_VIEWS):
            ax = axes[row, col]
            ax.scatter(tgt[:, i], tgt[:, j], s=3, c=TARGET_COLOUR, alpha=0.6, linewidths=0, label="target")
            ax.scatter(shown[:, i], shown[:, j], s=3, c=SOURCE_COLOUR, alpha=0.6, linewidths=0,
                       label="source" if row == 0 else "source, moved")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(f"{label}: {view}", fontsize=9)
            ax.tick_params(labelsize=7)
        axes[row, 0].legend(loc="upper left", fontsize=8, markerscale=6, framealpha=0.8)
    summary = (f"rotation {result.angle_deg:.1f}°, fitness {result.fitness:.2f}, inlier RMSE {result.inlier_rmse:.3g}"
               + ("  — ambiguous: another pose fits (or is judged) nearly as well" if result.ambiguous
                  else "" if result.reliable else "  — not reliable: little overlap or a loose fit"))
    fig.suptitle(f"{title}\n{summary}" if title else summary, fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
