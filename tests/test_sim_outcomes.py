"""The simulator against the paper: perfect perception succeeds, failure grows with
the estimation offset (section 3.3), Dataset 2 style sets fail (section 4.3)."""

import numpy as np
import pytest

from imrisk.producers.perception import (
    S_DATASET1,
    detection_from_candidates,
    generate_candidates,
    perfect,
    sample_detection,
)
from imrisk.producers.sim import FAILURE_MODES, Simulator
from imrisk.producers.task import XI0, compose, desired_pose, pose_from_xyzrpy


@pytest.fixture(scope="module")
def sim():
    with Simulator() as s:
        yield s


@pytest.mark.slow
def test_perfect_perception_succeeds_over_varied_start_poses(sim):
    # ξ₀ is fixed in the paper; to make 200 perfect runs more than one run repeated,
    # the true start pose varies by +-4 cm in x, y and +-0.3 rad in yaw.
    rng = np.random.default_rng(99)
    ok = 0
    for _ in range(200):
        dx, dy, yaw = rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), rng.uniform(-0.3, 0.3)
        true = pose_from_xyzrpy([0.6 + dx, 0.05 + dy, XI0[2], 0.0, -np.pi, yaw])
        ok += sim.run(perfect(true).estimated_pose, true).success
    assert ok >= 198


@pytest.mark.slow
def test_failure_rate_grows_with_offset(sim):
    rng = np.random.default_rng(2025)
    dets = [sample_detection(rng, XI0) for _ in range(300)]
    # |offset| measured in units of the eq. 8 scale s, so metres and radians mix fairly
    size = np.array([np.linalg.norm(d.offset / np.asarray(S_DATASET1)) for d in dets])
    failed = np.array([not sim.run(d.estimated_pose, XI0).success for d in dets])
    order = np.argsort(size)
    low, high = failed[order[:100]].mean(), failed[order[-100:]].mean()
    assert high > low


def test_dataset2_biased_candidate_sets_mostly_fail(sim):
    # high precision, low accuracy (section 5.4): small sigma, biased mean
    rng = np.random.default_rng(6)
    results, sigmas = [], []
    for _ in range(6):
        cs = generate_candidates(rng, XI0)
        det = detection_from_candidates(cs.candidates, cs.ground_truth, XI0)
        results.append(sim.run(det.estimated_pose, XI0))
        sigmas.append(det.sigma)
    assert sum(not r.success for r in results) >= 5
    assert np.all(np.array(sigmas) < np.asarray(S_DATASET1))


def test_result_fields(sim):
    est = compose(XI0, pose_from_xyzrpy([0.01, -0.005, 0.0, 0.0, 0.0, 0.02]))
    r = sim.run(est, XI0)
    assert r.failure_mode in FAILURE_MODES
    assert (r.failure_mode == "none") == r.success
    np.testing.assert_array_equal(r.desired_pose, desired_pose(XI0))  # from the TRUE pose
    np.testing.assert_array_equal(r.true_start_pose, XI0)
    n = len(r.traj_t_s)
    assert r.traj_q_rad.shape == (n, 9) and r.traj_object_pose.shape == (n, 7)
    assert np.max(np.diff(r.traj_t_s)) <= 1 / 30 + 1e-9  # >= 30 Hz of sim time
    assert r.traj_t_s[-1] == pytest.approx(r.steps * sim.dt)
    np.testing.assert_allclose(np.linalg.norm(r.end_pose[3:]), 1.0, atol=1e-9)


def test_fingers_are_gear_coupled(sim):
    r = sim.run(XI0, XI0)
    assert r.success
    gap = np.abs(r.traj_q_rad[:, 7] - r.traj_q_rad[:, 8])
    assert gap.max() < 0.003  # without the gear constraint a held part drifts with the fingers


def test_missed_grasp_when_estimate_is_far_off(sim):
    est = compose(XI0, pose_from_xyzrpy([0.0, 0.0, -0.05, 0.0, 0.0, 0.0]))  # 5 cm too high
    r = sim.run(est, XI0)
    assert r.failure_mode == "missed_grasp"
    assert np.max(r.traj_object_pose[:, 2]) < XI0[2] + 0.02  # never lifted
