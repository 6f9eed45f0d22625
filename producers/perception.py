"""Perception stand-ins: the paper's Dataset 1 sampler (eq. 8-10) and Dataset 2
candidate sets (eq. 11).  Pure numpy/scipy; randomness only from an explicit
``numpy.random.Generator``; poses as in :mod:`imrisk.producers.task`
(``[x, y, z, qx, qy, qz, qw]``, world frame, metres).

Offsets and σ are 6-vectors ``[x, y, z, roll, pitch, yaw]`` (m, m, m, rad, rad, rad)
expressed in the **object's own frame**: an offset ``t`` moves the estimate to
``ξ̂₀ = ξ₀ ∘ T(t)``, i.e. ``p̂ = p₀ + R₀ t_xyz`` and ``R̂ = R₀ R(t_rpy)`` with
``R(t_rpy) = Rotation.from_euler("xyz", t_rpy)`` (extrinsic).

Dataset 1 (:func:`sample_detection`)
    eq. 8: ``σ_k = |N(0, s_k²)|`` (half-normal; the paper's "σ ~ N(0, s²)" made
    non-negative), ``s = [.015, .015, .015, .04, .04, .04]``;
    eq. 9: ``offset_k ~ N(0, σ_k²)``; eq. 10: ``ξ̂₀ = ξ₀ ∘ T(offset)``.

Dataset 2 (:func:`estimate_from_candidates`, :func:`detection_from_candidates`)
    The estimated pose is the candidates' mean ξ_μ: arithmetic mean of positions and
    scipy's ``Rotation.mean`` (the chordal L2 mean of Hartley et al. 2013).
    σ: sample standard deviation (``ddof=1``) of the positions per world axis, and
    of the rotation vectors ``(R_μ⁻¹ R_i).as_rotvec()`` per axis of the mean's frame
    (the small-angle roll/pitch/yaw spread about the mean).
    eq. 11: the simulation offset is ``T = ξ_G⁻¹ ∘ ξ_μ`` (mean relative to ground
    truth, in the ground-truth frame); the simulator is run with true pose ξ₀ and
    estimate ``ξ₀ ∘ T``.

Candidate file format (:func:`load_candidates`)
    A NumPy ``.npz`` archive with exactly these arrays:

    * ``candidates``: float, shape ``(N, 7)``, ``N >= 2``, rows ``x y z qx qy qz qw``
      (metres, unit quaternions, |‖q‖ - 1| <= 1e-3; they are re-normalised);
    * ``ground_truth``: float, shape ``(7,)``, same layout, in the same frame.

    Anything else raises :class:`CandidateFileError` (a ``ValueError``) whose
    ``.field`` names the offending array (or ``"file"``) and ``.value`` the bad value.
"""

from __future__ import annotations

import os
import zipfile
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from imrisk.schemas.vocabulary import S_EQ8

from .task import compose, pose_from_xyzrpy, relative, xyzrpy_from_pose

__all__ = [
    "S_DATASET1",
    "CandidateFileError",
    "CandidateSet",
    "Detection",
    "detection_from_candidates",
    "estimate_from_candidates",
    "generate_candidates",
    "load_candidates",
    "perfect",
    "sample_detection",
    "save_candidates",
]

S_DATASET1 = S_EQ8
"""eq. 8 scale of σ: metres for x y z, radians for roll pitch yaw."""

QUAT_NORM_TOL = 1e-3


class Detection(NamedTuple):
    estimated_pose: np.ndarray  # (7,)
    sigma: np.ndarray  # (6,) x y z [m], roll pitch yaw [rad]
    offset: np.ndarray  # (6,) the offset actually applied (object frame)


class CandidateSet(NamedTuple):
    candidates: np.ndarray  # (N, 7)
    ground_truth: np.ndarray  # (7,)


class CandidateFileError(ValueError):
    """A candidate file is malformed.  ``field`` names the array, ``value`` the bad value."""

    def __init__(self, field: str, value, message: str):
        self.field = field
        self.value = value
        super().__init__(f"candidate file: field {field!r}: {message} (got {value!r})")


# ------------------------------------------------------------------ dataset 1
def sample_detection(rng: np.random.Generator, true_pose, s=S_DATASET1) -> Detection:
    """eq. 8-10: draw σ (half-normal with scale ``s``), an offset ~ N(0, σ²), compose."""
    s = np.asarray(s, dtype=float)
    if s.shape != (6,) or np.any(s < 0) or not np.all(np.isfinite(s)):
        raise ValueError(f"s must be 6 finite non-negative scales, got {s!r}")
    sigma = np.abs(rng.normal(0.0, 1.0, 6)) * s
    offset = rng.normal(0.0, 1.0, 6) * sigma
    estimated = compose(true_pose, pose_from_xyzrpy(offset))
    return Detection(estimated, sigma, offset)


def perfect(true_pose) -> Detection:
    """Perfect perception: σ = 0, zero offset, estimate == truth."""
    return Detection(np.asarray(true_pose, dtype=float).copy(), np.zeros(6), np.zeros(6))


# ------------------------------------------------------------------ dataset 2
def estimate_from_candidates(candidates) -> tuple[np.ndarray, np.ndarray]:
    """eq. 11 mean pose ξ_μ and σ (6,) of ``N >= 2`` candidate poses (N, 7).  See module doc."""
    c = np.asarray(candidates, dtype=float)
    if c.ndim != 2 or c.shape[1] != 7 or c.shape[0] < 2:
        raise ValueError(f"candidates must have shape (N>=2, 7), got {c.shape}")
    rots = Rotation.from_quat(c[:, 3:])
    r_mean = rots.mean()
    p_mean = c[:, :3].mean(axis=0)
    rotvecs = (r_mean.inv() * rots).as_rotvec()
    sigma = np.concatenate([c[:, :3].std(axis=0, ddof=1), rotvecs.std(axis=0, ddof=1)])
    q = r_mean.as_quat()
    if q[3] < 0:
        q = -q
    return np.concatenate([p_mean, q]), sigma


def detection_from_candidates(candidates, ground_truth, true_pose) -> Detection:
    """Dataset 2 entry for the simulator: offset ``ξ_G⁻¹ ξ_μ`` applied to ``true_pose``.

    ``offset`` is returned as ``[x y z roll pitch yaw]`` of that relative pose.
    """
    mean_pose, sigma = estimate_from_candidates(candidates)
    T = relative(ground_truth, mean_pose)
    return Detection(compose(true_pose, T), sigma, xyzrpy_from_pose(T))


def generate_candidates(
    rng: np.random.Generator,
    true_pose,
    n: int = 50,
    spread=(0.002, 0.002, 0.002, 0.01, 0.01, 0.01),
    bias=(0.03, 0.01, -0.01, 0.05, -0.06, 0.12),
) -> CandidateSet:
    """A synthetic Dataset 2 set: high precision, low accuracy.

    Every candidate is ``true ∘ T(bias) ∘ T(e_i)`` with ``e_i ~ N(0, spread²)``
    (object frame, 6-vectors as everywhere here).  The default bias (3 cm along
    the flange, 1 cm across, 1 cm too high, 2.9°/3.4°/6.9°) is what the paper's
    section 5.4 describes: σ looks small, the mean is off.  3 cm along the flange
    is beyond the simulator's measured grasp envelope (about +2 cm, v2), so the
    interaction mostly fails, as all six of the paper's Dataset 2 entries did.
    Returns the candidates and ``ground_truth = true_pose``.
    """
    spread = np.asarray(spread, dtype=float)
    centre = compose(true_pose, pose_from_xyzrpy(bias))
    e = rng.normal(0.0, 1.0, (n, 6)) * spread
    cands = np.stack([compose(centre, pose_from_xyzrpy(ei)) for ei in e])
    return CandidateSet(cands, np.asarray(true_pose, dtype=float).copy())


# ------------------------------------------------------------------ file format
def _check_poses(field: str, a, shape_desc: str) -> np.ndarray:
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise CandidateFileError(field, str(a.dtype), "dtype must be real numeric")
    a = a.astype(float)
    bad = ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise CandidateFileError(field, float(a[idx]), f"non-finite value at index {idx}")
    norms = np.linalg.norm(a[..., 3:7], axis=-1)
    off = np.abs(np.atleast_1d(norms) - 1.0) > QUAT_NORM_TOL
    if off.any():
        i = int(np.argmax(off))
        raise CandidateFileError(
            field, float(np.atleast_1d(norms)[i]),
            f"quaternion norm of row {i} is not 1 (tolerance {QUAT_NORM_TOL}); {shape_desc}",
        )
    a[..., 3:7] /= norms[..., None]
    return a


def load_candidates(path: str | os.PathLike) -> CandidateSet:
    """Read a candidate set (format in the module doc), validating every field."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise CandidateFileError("file", os.fspath(path), f"not a readable .npz archive: {exc}") from exc
    for key in ("candidates", "ground_truth"):
        if key not in arrays:
            raise CandidateFileError(key, None, f"missing; arrays present: {sorted(arrays)}")
    extra = sorted(set(arrays) - {"candidates", "ground_truth"})
    if extra:
        raise CandidateFileError(extra[0], None, "unexpected array")
    c, g = arrays["candidates"], arrays["ground_truth"]
    if c.ndim != 2 or c.shape[1] != 7 or c.shape[0] < 2:
        raise CandidateFileError("candidates", c.shape, "shape must be (N>=2, 7)")
    if g.shape != (7,):
        raise CandidateFileError("ground_truth", g.shape, "shape must be (7,)")
    return CandidateSet(
        _check_poses("candidates", c, "rows are x y z qx qy qz qw"),
        _check_poses("ground_truth", g, "layout x y z qx qy qz qw"),
    )


def save_candidates(path: str | os.PathLike, candidate_set: CandidateSet) -> None:
    """Write ``candidate_set`` in the format :func:`load_candidates` reads."""
    np.savez(path, candidates=np.asarray(candidate_set.candidates, float),
             ground_truth=np.asarray(candidate_set.ground_truth, float))
