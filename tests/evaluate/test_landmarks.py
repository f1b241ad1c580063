"""Landmark scoring, the external-heading baseline, the known-distortion tool, the gyro-bias source."""

import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
from _motion import short_session

from pdrjax.evaluate import (
    best_rotation,
    drive_with_heading,
    landmark_sample_index,
    score_landmarks,
    track_at_landmarks,
)
from pdrjax.magnetics import MagneticErrors
from pdrjax.pdr import Alignment, FactoryCalibrated, PdrParams, closed_loop_error_percent, dead_reckon, run
from pdrjax.sim import distort_recording, simulate


@pytest.fixture(scope="module")
def walk():
    # The scenario of evaluate/test_simulated, so the compiled pipeline is shared within a test session.
    recording, truth = simulate(short_session(), key=jr.PRNGKey(8))
    return recording, truth, run(recording, scheme="gyro_only")


def _rotate(points, angle):
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, s], [-s, c]])  # counter-clockwise by angle


def test_best_rotation_and_scores_known_answer():
    landmarks = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [0.0, 5.0], [0.0, 0.0]])
    estimate = _rotate(landmarks, -0.3) + np.array([0.0, 0.0])
    assert best_rotation(estimate, landmarks) == pytest.approx(0.3, abs=1e-12)
    scores = score_landmarks(estimate, landmarks, distance_m=30.0)
    assert scores.path_length_m == pytest.approx(30.0)
    assert scores.aligned_rmse_m == pytest.approx(0.0, abs=1e-9)
    assert scores.alignment_deg == pytest.approx(np.degrees(0.3))
    assert scores.closed_loop_percent == pytest.approx(0.0, abs=1e-9)
    # A track whose last point misses the start by 3 m: 10 % of the 30 m path.
    open_track = landmarks.copy()
    open_track[-1] = [3.0, 0.0]
    scores = score_landmarks(open_track, landmarks)
    assert scores.closed_loop_percent == pytest.approx(10.0)
    assert scores.landmark_rmse_m == pytest.approx(np.sqrt(9.0 / 5))
    with pytest.raises(ValueError, match=r"\(K, 2\)"):
        score_landmarks(open_track[:1], landmarks[:1])


def test_landmark_closed_loop_is_the_pipelines_ratio():
    # Three steps of 3, 4 and 5 m north, east, south: the end point misses the start by √20 m of 12 m.
    lengths = jnp.array([3.0, 4.0, 5.0, 0.0])
    heading = jnp.array([0.0, np.pi / 2, np.pi, 0.0])
    mask = jnp.array([True, True, True, False])
    start = jnp.zeros(2)
    positions = dead_reckon(lengths, heading, mask, start)
    pipeline = float(closed_loop_error_percent(positions, lengths, mask, start))
    assert pipeline == pytest.approx(100.0 * np.sqrt(20.0) / 12.0, rel=1e-12)
    # The same track at landmarks along it (path length 12 m) scores the same closed loop.
    track = np.concatenate([np.zeros((1, 2)), np.asarray(positions)[:3]])
    assert score_landmarks(track, track).closed_loop_percent == pytest.approx(pipeline, rel=1e-12)
    # Against other landmarks of the same path length, only the track's own end points matter.
    square = np.array([[0.0, 0.0], [0.0, 3.0], [3.0, 3.0], [3.0, 0.0]]) * 12.0 / 9.0
    assert score_landmarks(track, square).closed_loop_percent == pytest.approx(pipeline, rel=1e-12)


def test_drive_with_heading_reproduces_and_rotates(walk):
    recording, _, result = walk
    mask = np.asarray(result.steps.mask)
    t_steps = np.asarray(recording.t)[np.asarray(result.steps.index)][mask]
    heading = np.asarray(result.heading_rad)[mask]
    same = drive_with_heading(result, recording, t_steps, heading)
    np.testing.assert_allclose(
        np.asarray(same.positions_m)[mask], np.asarray(result.positions_m)[mask], atol=1e-9
    )
    # A constant heading offset rotates the track clockwise about its start.
    turned = drive_with_heading(result, recording, t_steps, heading, offset_rad=0.2)
    expected = _rotate(np.asarray(result.positions_m)[mask], -0.2)
    np.testing.assert_allclose(np.asarray(turned.positions_m)[mask], expected, atol=1e-9)


def test_track_at_landmarks_starts_at_the_first_landmark(walk):
    recording, truth, result = walk
    t = np.asarray(recording.t)
    first_walk = int(np.argmax(np.asarray(recording.walk)))
    landmark_t = t[first_walk] + np.array([0.0, 20.0, 40.0, 59.0])
    track = track_at_landmarks(result, recording, landmark_t)
    assert np.allclose(track[0], 0.0)
    index = landmark_sample_index(recording, landmark_t)
    truth_xy = np.asarray(truth.position_m)[index, :2] - np.asarray(truth.position_m)[index[0], :2]
    assert score_landmarks(track, truth_xy).landmark_rmse_m < 5.0


def test_distort_recording_known_answer(walk):
    recording, _, _ = walk
    identity = MagneticErrors.identity(dtype=recording.mag.dtype)
    same, _, drift = distort_recording(recording, key=jr.PRNGKey(0), errors=identity, drift_std_uT=0.0)
    np.testing.assert_allclose(same.mag, recording.mag, atol=1e-12)
    assert float(jnp.abs(drift).max()) == 0.0
    distorted, errors, drift = distort_recording(recording, key=jr.PRNGKey(1), drift_std_uT=2.0)
    np.testing.assert_allclose(distorted.mag, errors.distort(recording.mag) + drift, atol=1e-12)
    first_walk = int(np.argmax(np.asarray(recording.walk)))
    assert float(jnp.abs(drift[:first_walk]).max()) == 0.0 and float(jnp.abs(drift[-1]).max()) > 0.0


def test_factory_calibrated_keeps_the_gyroscope_as_delivered(walk):
    recording, _, result = walk
    # A constant 0.01 rad/s on the vertical axis everywhere: StillPhaseMean removes it, FactoryCalibrated
    # integrates it.
    shifted = type(recording)(
        **{
            **{k: getattr(recording, k) for k in recording.__dataclass_fields__},
            "gyr": recording.gyr + jnp.array([[0.0, 0.0, 0.01]]),
        }
    )
    removed = run(shifted, scheme="gyro_only")
    as_delivered = PdrParams(alignment=Alignment(gyro_bias=FactoryCalibrated()))
    kept = run(shifted, as_delivered, scheme="gyro_only")
    plain = run(recording, as_delivered, scheme="gyro_only")  # the simulated sensor's own bias too
    mask = np.asarray(result.steps.mask)
    np.testing.assert_allclose(
        np.asarray(removed.heading_rad)[mask], np.asarray(result.heading_rad)[mask], atol=1e-6
    )
    drift = np.unwrap(np.asarray(plain.heading_rad)[mask]) - np.unwrap(np.asarray(kept.heading_rad)[mask])
    duration = float(np.asarray(result.steps.times)[mask][-1] - np.asarray(result.steps.times)[mask][0])
    # Counter-clockwise rate lowers the clockwise heading by ≈ 0.01 rad/s × duration (less a tilt factor).
    assert 0.6 * 0.01 * duration < drift[-1] - drift[0] < 1.05 * 0.01 * duration
