"""Perception math: eq. 8-10 (Dataset 1 sampler) and eq. 11 (Dataset 2 candidate sets)."""

import functools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imrisk.producers.perception import (
    S_DATASET1,
    CandidateFileError,
    CandidateSet,
    detection_from_candidates,
    estimate_from_candidates,
    generate_candidates,
    load_candidates,
    perfect,
    sample_detection,
    save_candidates,
)
from imrisk.producers.task import XI0, compose, pose_from_xyzrpy, relative, rotation_angle_rad

N = 20_000


@functools.lru_cache(maxsize=None)
def _draws(seed=7, n=N):
    """One sample of ``n`` Dataset-1 detections (cached: eq. 8 and eq. 9 read the same
    20,000; the arrays are not modified by the tests)."""
    rng = np.random.default_rng(seed)
    dets = [sample_detection(rng, XI0) for _ in range(n)]
    return np.array([d.sigma for d in dets]), np.array([d.offset for d in dets]), dets


def test_eq8_sigma_is_half_normal():
    sigma, _, _ = _draws()
    s = np.asarray(S_DATASET1)
    z = sigma / s  # |N(0,1)| if eq. 8 holds
    assert np.all(sigma >= 0)
    # E|Z| = sqrt(2/pi), sd(|Z|) = sqrt(1 - 2/pi); E Z^2 = 1, sd(Z^2) = sqrt(2).  5 standard errors.
    se_abs = math.sqrt(1 - 2 / math.pi) / math.sqrt(N)
    np.testing.assert_array_less(np.abs(z.mean(axis=0) - math.sqrt(2 / math.pi)), 5 * se_abs)
    np.testing.assert_array_less(np.abs((z**2).mean(axis=0) - 1.0), 5 * math.sqrt(2) / math.sqrt(N))


def test_eq9_offset_is_normal_with_sampled_sigma():
    sigma, offset, _ = _draws()
    u = offset / sigma  # N(0,1) per entry if eq. 9 holds
    np.testing.assert_array_less(np.abs(u.mean(axis=0)), 5 / math.sqrt(N))
    np.testing.assert_array_less(np.abs((u**2).mean(axis=0) - 1.0), 5 * math.sqrt(2) / math.sqrt(N))


def test_eq10_offset_composed_in_object_frame():
    _, _, dets = _draws(seed=9, n=50)
    r0 = Rotation.from_quat(XI0[3:])
    for d in dets:
        np.testing.assert_allclose(d.estimated_pose[:3], XI0[:3] + r0.apply(d.offset[:3]), atol=1e-12)
        r_rel = r0.inv() * Rotation.from_quat(d.estimated_pose[3:])
        assert (r_rel.inv() * Rotation.from_euler("xyz", d.offset[3:])).magnitude() < 1e-9
    # XI0 is upside down (pitch -pi): +x in the object frame is -x in the world.
    est = compose(XI0, pose_from_xyzrpy([0.01, 0, 0.01, 0, 0, 0]))
    np.testing.assert_allclose(est[:3] - XI0[:3], [-0.01, 0.0, -0.01], atol=1e-12)


def test_perfect_perception_has_no_offset():
    d = perfect(XI0)
    np.testing.assert_array_equal(d.estimated_pose, XI0)
    assert not d.sigma.any() and not d.offset.any()


def test_sampler_is_seeded():
    a = sample_detection(np.random.default_rng(3), XI0)
    b = sample_detection(np.random.default_rng(3), XI0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def _symmetric_candidates(true_rot: Rotation, eps=0.05):
    axes = np.eye(3)
    rots = [true_rot * Rotation.from_rotvec(sign * eps * a) for a in axes for sign in (1, -1)]
    pos = np.array([[0.1, 0.2, 0.3]] * len(rots)) + np.vstack([np.eye(3), -np.eye(3)]) * 0.01
    return np.hstack([pos, Rotation.concatenate(rots).as_quat()])


def test_eq11_mean_recovers_known_rotation():
    true_rot = Rotation.from_euler("xyz", [0.3, -1.1, 2.0])
    mean, sigma = estimate_from_candidates(_symmetric_candidates(true_rot))
    assert (Rotation.from_quat(mean[3:]).inv() * true_rot).magnitude() < 1e-9
    np.testing.assert_allclose(mean[:3], [0.1, 0.2, 0.3], atol=1e-12)
    # two of six candidates are +-0.05 rad about each axis: sample sd (ddof=1) = sqrt(2*0.05^2/5)
    np.testing.assert_allclose(sigma[3:], math.sqrt(2 * 0.05**2 / 5), rtol=1e-6)
    np.testing.assert_allclose(sigma[:3], math.sqrt(2 * 0.01**2 / 5), rtol=1e-9)


def test_eq11_rotation_mean_is_chordal():
    rng = np.random.default_rng(11)
    rots = Rotation.from_rotvec(rng.normal(0, 0.6, (40, 3))) * Rotation.from_euler("z", 1.0)
    cands = np.hstack([np.zeros((40, 3)), rots.as_quat()])
    mean, _ = estimate_from_candidates(cands)
    mats = rots.as_matrix()

    def chordal_cost(r: Rotation) -> float:
        return float(((mats - r.as_matrix()) ** 2).sum())

    best = chordal_cost(Rotation.from_quat(mean[3:]))
    for d in rng.normal(0, 0.05, (50, 3)):
        assert best <= chordal_cost(Rotation.from_quat(mean[3:]) * Rotation.from_rotvec(d)) + 1e-12


def test_eq11_offset_is_mean_relative_to_ground_truth():
    rng = np.random.default_rng(5)
    gt = pose_from_xyzrpy([0.3, -0.2, 0.5, 0.2, 0.1, -0.4])  # a camera-frame ground truth
    bias = np.array([0.02, -0.01, 0.005, 0.03, -0.05, 0.1])
    cs = generate_candidates(rng, gt, n=400, spread=(0.002,) * 3 + (0.01,) * 3, bias=bias)
    det = detection_from_candidates(cs.candidates, cs.ground_truth, XI0)
    # the mean of n candidates is within ~spread/sqrt(n) of the bias; 6 standard errors
    np.testing.assert_array_less(np.abs(det.offset - bias), 6 * np.array([0.002] * 3 + [0.01] * 3) / 20)
    # the same relative offset is applied to the simulated true pose
    np.testing.assert_allclose(relative(XI0, det.estimated_pose),
                               relative(cs.ground_truth, estimate_from_candidates(cs.candidates)[0]), atol=1e-9)
    # high precision, low accuracy: sigma ~ spread, far smaller than the bias
    np.testing.assert_allclose(det.sigma, [0.002] * 3 + [0.01] * 3, rtol=0.2)
    assert rotation_angle_rad(XI0, det.estimated_pose) > 0.05


# ------------------------------------------------------------------ file format
def _good(tmp_path, name="ok.npz"):
    cs = generate_candidates(np.random.default_rng(1), XI0, n=10)
    path = tmp_path / name
    save_candidates(path, cs)
    return path, cs


def test_candidate_file_round_trip(tmp_path):
    path, cs = _good(tmp_path)
    got = load_candidates(path)
    np.testing.assert_allclose(got.candidates, cs.candidates, atol=1e-12)
    np.testing.assert_allclose(got.ground_truth, cs.ground_truth, atol=1e-12)


@pytest.mark.parametrize(
    "arrays, field",
    [
        ({"ground_truth": XI0}, "candidates"),
        ({"candidates": np.tile(XI0, (5, 1))}, "ground_truth"),
        ({"candidates": np.zeros((5, 6)), "ground_truth": XI0}, "candidates"),
        ({"candidates": np.tile(XI0, (1, 1)), "ground_truth": XI0}, "candidates"),
        ({"candidates": np.tile(XI0, (5, 1)), "ground_truth": XI0[:6]}, "ground_truth"),
        ({"candidates": np.tile(XI0 * [1, 1, 1, 2, 2, 2, 2], (5, 1)), "ground_truth": XI0}, "candidates"),
        ({"candidates": np.tile(XI0, (5, 1)), "ground_truth": XI0 * np.nan}, "ground_truth"),
        ({"candidates": np.tile(XI0, (5, 1)).astype(str), "ground_truth": XI0}, "candidates"),
        ({"candidates": np.tile(XI0, (5, 1)), "ground_truth": XI0, "sigma": np.ones(6)}, "sigma"),
    ],
)
def test_candidate_loader_rejects_malformed_files_naming_the_field(tmp_path, arrays, field):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(CandidateFileError) as info:
        load_candidates(path)
    assert info.value.field == field
    assert field in str(info.value)
    assert isinstance(info.value, ValueError)


def test_candidate_loader_rejects_non_npz(tmp_path):
    path = tmp_path / "x.npz"
    path.write_text("x,y,z\n1,2,3\n")
    with pytest.raises(CandidateFileError) as info:
        load_candidates(path)
    assert info.value.field == "file" and info.value.value == str(path)


def test_candidate_set_is_a_value():
    assert CandidateSet(np.zeros((2, 7)), np.zeros(7))._fields == ("candidates", "ground_truth")
