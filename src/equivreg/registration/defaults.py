"""Every tuned constant of registration, named once. Where each value came from: ``docs/tuning.md``
(the section of the same name).

Change one only with a measurement beside it; ``benchmarks/snapshot_registration.py`` tells
whether a change moved any answer.
"""

from __future__ import annotations

__all__ = [
    "POINTS", "FPS_POOL", "BATCH_SIZE", "MAX_ENCODED_POINTS", "MAX_COORDINATE", "MAX_SEED", "MIN_GAP", "SPIN_GAP",
    "SPINS", "SEARCH_BASES", "SEARCH_POOL", "SEARCH_FIT", "FPFH_RADIUS", "FPFH_NEIGHBOURS", "DESCRIPTOR_POSES",
    "RANSAC_TRIALS", "RANSAC_DRAWS", "EDGE_SIMILARITY", "RANSAC_INLIER", "DESCRIPTOR_POINTS", "DESCRIPTOR_POOL", "SUPPORT_TIE", "POLISH_STEPS", "JUDGED_STEPS", "JUDGED_RATIO", "PRUNE_AFTER", "PRUNE_RATIO", "PRUNE_POINTS", "TRIM", "CAP_AFTER",
    "MATCH_CAP", "SCORE_POINTS", "DISTINCT_DEG", "TIE_RATIO", "AMBIGUOUS_RATIO", "JUDGE_MARGIN", "JUDGE_OVERRIDE", "FIT_FLOOR", "ICP_THRESHOLD",
    "ICP_MAX_ITERATIONS", "ICP_POSES", "DENSE_ICP_POSES", "FINISH_POINTS", "ICP_NORMAL_NEIGHBOURS", "ICP_POINTS", "ICP_TRANSLATION_EPS",
    "INLIER_THRESHOLD", "RELIABLE_FITNESS", "RELIABLE_RMSE", "RELIABLE_RMSE_SURFACE", "SURFACE_FIT_POINTS",
]

# --- the encoder's input -------------------------------------------------------------------------
#: Points per cloud given to the encoder (the paper's 1024).
POINTS = 1024
#: Farthest-point sampling picks from about this many points of a cloud (every ⌊N / FPS_POOL⌋-th):
#: its cost is N x points (at 1M points it took 9.1 of register's 9.6 s; 0.3 s from 32k). Inputs of
#: more than DESCRIPTOR_POINTS take their scored sample from their descriptor sample's instead.
FPS_POOL = 32_768
#: Clouds per forward pass (on CPU larger batches bring no speed, only memory).
BATCH_SIZE = 8
#: Largest cloud encoded whole (``points=None``): memory grows as N · k · H (tiny: ~1.2 GB at 65,536).
MAX_ENCODED_POINTS = 65_536
#: Largest coordinate magnitude accepted: squared distances of any cloud stay finite in float64.
MAX_COORDINATE = 1e100
#: Largest seed anywhere in equivreg (registration, data, training): numpy's legacy seeding takes it.
MAX_SEED = 2**32 - 1

# --- hypotheses ----------------------------------------------------------------------------------
#: ``align="axes"``: smallest relative gap between successive variances for which axes are trusted.
MIN_GAP = 0.02
#: Below this relative variance gap (either cloud) the principal frame is spun about its third axis ...
SPIN_GAP = 0.2
#: ... in this many equal steps (even, for equivariance), each also flipped.
SPINS = 12
#: The global search: base rotations, each in 16 sign variants (128 hypotheses), ...
SEARCH_BASES = 8
#: ... chosen farthest-first from this many seeded uniform rotations.
SEARCH_POOL = 4000
#: ``align="verify"`` (and ``"search"``) add descriptor poses when the kept polished fit exceeds this many
#: target point spacings ...
SEARCH_FIT = 0.6
#: ... their descriptors: FPFH within this many point spacings (the project's
#: fpfh-ransac baseline's setting, normals at 4 d̄) ...
FPFH_RADIUS = 10.0
#: ... of at most this many neighbours,
FPFH_NEIGHBOURS = 100
#: ... this many distinct poses, the best supported of ...
DESCRIPTOR_POSES = 32
#: ... this many seeded RANSAC trials of three matches, ...
RANSAC_TRIALS = 4000
#: ... triples of matches whose triangles agree (sides within this ratio: Open3D's edge-length checker)
EDGE_SIMILARITY = 0.9
#: ... among at most this many draws (on 3DMatch fragments ~0.2 % of the draws agree),
RANSAC_DRAWS = 1_000_000
#: ... a match supporting a pose within this many target point spacings (Open3D's 3DMatch setting).
RANSAC_INLIER = 3.0
#: Descriptors are computed on up to this many points of each input (farthest-point sampled), more
#: than the scored ones where the input has them: Open3D's 5 cm grid of a 3DMatch fragment holds 4-5k.
DESCRIPTOR_POINTS = 4096
#: ... picked from about this many of its points (every ⌊N / DESCRIPTOR_POOL⌋-th: FPS costs N x 4096).
DESCRIPTOR_POOL = 8192
#: After descriptor poses were added, only the polished poses explaining at least 1 − SUPPORT_TIE of the
#: most matches explained by any compete on fit.
SUPPORT_TIE = 0.1

# --- polishing (local refinement of every hypothesis) -------------------------------------------
#: Point-to-plane Gauss-Newton steps per hypothesis.
POLISH_STEPS = 5
#: After this many steps, poses whose fit exceeds the best one's by :data:`PRUNE_RATIO` stop.
PRUNE_AFTER = 1
PRUNE_RATIO = 1.5
#: The steps up to the prune match every ⌈N / PRUNE_POINTS⌉-th source point only (all after it): where
#: most poses are still far off, a quarter of a 1024-point cloud steers and ranks them as well, and the
#: batched default ran 1.24× the pairs/s (docs/tuning.md, ``PRUNE_POINTS``).
PRUNE_POINTS = 256
#: Where the judge chooses (a poor fit, no proposals' support: partial objects) and no ICP follows, the
#: poses go on this many polish steps first: a scan against a whole model slides into place over more
#: than ``POLISH_STEPS`` (scan to model recall@5° 0.489 → 0.639; docs/tuning.md, ``JUDGED_STEPS``) ...
JUDGED_STEPS = 10
#: ... those fitting within this ratio of the best one (point-to-plane, after ``POLISH_STEPS``), and only they
#: compete before the judge: every max angle, 280 pairs a suite, recall@5° and the flag within 1–4 pairs of
#: every pose's, in 0.6–0.9× the time on those pairs (docs/tuning.md, ``JUDGED_RATIO``).
JUDGED_RATIO = 2.0
#: Fraction of closest matches kept by the polish and by the fit score (partial overlap, outliers).
TRIM = 0.9
#: From this polish step on, matches farther than ``MATCH_CAP`` target point spacings are dropped too
#: (a trim of 0.9 keeps parts that the other cloud lacks when the overlap is smaller) ...
CAP_AFTER = 2
#: ... (ICP's correspondence distance, :data:`ICP_THRESHOLD`, set below).
MATCH_CAP = 3.0  # = ICP_THRESHOLD

# --- scoring and the decision --------------------------------------------------------------------
#: Clouds larger than this are scored on every ⌈N / SCORE_POINTS⌉-th point.
SCORE_POINTS = 4096
#: Poses this far apart (degrees) count as different answers (the runner-up).
DISTINCT_DEG = 10.0
#: Polished poses whose point-to-plane fits are within this ratio of the best are tied; point
#: distances then decide.
TIE_RATIO = 0.97
#: A runner-up fit ratio from which the kept pose is flagged ``ambiguous``.
AMBIGUOUS_RATIO = 0.9
#: Where the learned judge chose: a runner-up it scores within this of the kept pose flags it ``ambiguous``
#: (on its 2,323 training pairs 84 % of its wrong picks flagged and 23 % of its right ones, the margin of the
#: largest difference; the fit ratio's AMBIGUOUS_RATIO flagged 74 % and 32 % of the first judge's; docs/tuning.md).
JUDGE_MARGIN = 2.5
#: The judge's choice replaces the best fit only where it scores it more than this above the best fit
#: (0: wherever it prefers another; on 82 3DMatch pairs off the results page and on its training pairs
#: any larger override chose right less often; docs/tuning.md, JUDGE_OVERRIDE).
JUDGE_OVERRIDE = 0.0
#: Fits below this fraction of the target's RMS radius are equal (exact copies fit to ~1e-16 of it):
#: they are tied, not ranked by rounding.
FIT_FLOOR = 1e-9

# --- ICP (``refine="icp"``) and evaluation ------------------------------------------------------
#: ICP's correspondence distance, in target point spacings.
ICP_THRESHOLD = 3.0
#: ICP's iteration limit.
ICP_MAX_ITERATIONS = 50
#: ``refine="icp"`` refines this many of the best distinct polished poses (distinct: ``DISTINCT_DEG``
#: apart, or moving the source's centroid ``ICP_THRESHOLD`` spacings apart; every one cost 76 s on a
#: 3DMatch pair of 19k points; the kept pose was always among the best few).
ICP_POSES = 4
#: ... and this many where both inputs have more than ``FINISH_POINTS`` (scans given whole): on whole 3DMatch
#: fragments 2 poses gave the same 40 answers as 4 at 0.82× the time; on the object suites fewer than 4
#: flipped a resampled pair and weakened the flag (docs/tuning.md, ``ICP_POSES``).
DENSE_ICP_POSES = 2
#: ... with the target's normals from this many neighbours (small_gicp's default) ...
ICP_NORMAL_NEIGHBOURS = 20
#: The default (``refine="fast"``) refines the kept pose by ICP on every point too (coarse to fine, as
#: ``refine="icp"`` its best) where both inputs have more points than this (the default ``POINTS``:
#: the polish saw a sample of them; whole 3DMatch fragments: registration recall 0.80 → 0.86).
FINISH_POINTS = POINTS
#: ICP runs on at most this many points of each cloud (every ⌈N / ICP_POINTS⌉-th; 50,000 until
#: 2026-12-17: whole 3DMatch pairs 13 % faster at the same registration recall, docs/tuning.md), ...
ICP_POINTS = 12_000
#: ... until a step moves less than this many target point spacings (small_gicp's stopping rule is in
#: absolute units; its default 1e-3 is 0.08 d̄ on 3DMatch fragments and 0.03 d̄ on ModelNet shapes).
ICP_TRANSLATION_EPS = 0.03
#: :func:`~equivreg.registration.evaluate`'s default inlier distance, in target point spacings
#: (ICP's correspondence distance: what the refinement itself counts as a match).
INLIER_THRESHOLD = ICP_THRESHOLD

# --- the failure decision (RegistrationResult.reliable) -----------------------------------------
#: Below this fitness the clouds barely overlap after the transform: not reliable.
RELIABLE_FITNESS = 0.3
#: Above this inlier RMSE, as a fraction of the inlier threshold, the fit is loose: not reliable.
RELIABLE_RMSE = 0.51  # calibrated: benchmarks/calibrate_reliable.py (docs/tuning.md)
#: ... and this, where ICP ran on every point and the fit was measured on more than
#: :data:`SURFACE_FIT_POINTS` of each cloud (the residual is then the surfaces', not the sampling's;
#: calibrated the same way) ...
RELIABLE_RMSE_SURFACE = 0.41
#: ... the scored sample's size at which RELIABLE_RMSE was calibrated (the default POINTS).
SURFACE_FIT_POINTS = 1024
