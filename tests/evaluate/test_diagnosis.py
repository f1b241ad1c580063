"""The per-recording diagnosis: known departures, lags, segment errors; stream information; the figure."""

import equinox as eqx
import jax.random as jr
import numpy as np
import pytest
from _motion import short_session

from pdrjax.evaluate import diagnose, diagnosis_figure
from pdrjax.io.streams import stream_info
from pdrjax.pdr import PdrParams, run
from pdrjax.sim import simulate


@pytest.fixture(scope="module")
def walk():
    # The scenario and key of evaluate/test_landmarks, so the compiled pipeline is shared.
    recording, truth = simulate(short_session(), key=jr.PRNGKey(8))
    params = PdrParams()
    results = {"gyro_only": run(recording, params, scheme="gyro_only")}
    own = diagnose(recording, results, params)
    return recording, truth, params, results, own


def _landmarks(recording, truth):
    """Landmarks on the true track every 10 s of the walk: their times and positions from the first."""
    t = np.asarray(recording.t)
    walking = np.flatnonzero(np.asarray(recording.walk))
    position = np.asarray(truth.position_m)[:, :2]
    index = walking[:: int(10 * float(recording.fs))]
    return t[index], position[index] - position[index[0]]


def test_a_reference_with_a_known_drift_and_lag_is_measured(walk):
    recording, _, params, results, own = walk
    t = np.asarray(recording.t)
    start = int(np.argmax(np.asarray(recording.walk)))
    assert own.departure_rad is None and np.isnan(own.rate_ratio)
    # The gyro's own heading as the reference, turning 0.01 rad/s faster: the departure is −0.01 rad/s.
    drift = 0.01
    drifted = diagnose(
        recording,
        results,
        params,
        reference_t_s=t,
        reference_heading_rad=own.gyro_heading_rad + drift * (t - t[start]),
    )
    walking = np.asarray(recording.walk)
    np.testing.assert_allclose(drifted.departure_rad[walking], -drift * (t - t[start])[walking], atol=1e-9)
    assert drifted.departure_rad[start] == 0.0
    # The same heading 0.3 s late: the lag is found, and the rates agree in scale.
    late = diagnose(
        recording, results, params, reference_t_s=t + 0.3, reference_heading_rad=own.gyro_heading_rad
    )
    assert late.lag_s == pytest.approx(0.3, abs=1.0 / float(recording.fs))
    assert late.rate_ratio == pytest.approx(1.0, abs=0.05)
    summary = late.summary()
    assert {"rate_ratio", "lag_s", "departure_end_deg", "fit.field_uT", "fit.result"} <= set(summary)
    # The bias the alignment removed: the paper's, the mean rate of the still samples before the walk.
    before = np.asarray(recording.still & recording.valid) & (np.arange(t.size) < start)
    np.testing.assert_allclose(own.gyro_bias_rad_s, np.asarray(recording.gyr)[before].mean(axis=0), rtol=1e-9)
    assert summary["gyro_bias_deg_s.z"] == pytest.approx(np.degrees(own.gyro_bias_rad_s[2]))


def test_landmark_segments_score_the_heading_against_the_bearing(walk):
    recording, truth, params, results, _ = walk
    landmark_t, landmarks = _landmarks(recording, truth)
    d = diagnose(recording, results, params, landmark_t_s=landmark_t, landmarks_en_m=landmarks)
    assert set(d.segments["method"]) == {"gyro_only"}
    assert d.segments["segment"].nunique() == landmark_t.size - 1
    # A simulated walk with calibrated-grade gyro: the chord bearings match the heading to tens of degrees
    # at most (a 10 s chord of a curving lap is not the instantaneous heading), not to a reversal.
    assert (np.abs(d.segments["error_deg"]) < 45.0).all(), d.segments
    # Turning the landmarks by 20° turns every segment error by −20°.
    c, s = np.cos(np.radians(20.0)), np.sin(np.radians(20.0))
    turned = landmarks @ np.array([[c, -s], [s, c]])
    d20 = diagnose(recording, results, params, landmark_t_s=landmark_t, landmarks_en_m=turned)
    change = (d20.segments["error_deg"] - d.segments["error_deg"] + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(change, -20.0, atol=1e-6)
    # The paper preset has no walking-direction correction.
    assert (d.segments["pose_correction_deg"] == 0.0).all()


def test_segments_show_the_walking_direction_correction(walk):
    # A heading that carries a known correction of 10° on the second half of the walk: the segments say
    # how much of their error it is, and error − correction is the device heading's error.
    recording, truth, params, results, _ = walk
    result = results["gyro_only"]
    half = int(result.steps.num_steps) // 2
    dtype = result.heading_rad.dtype
    correction = np.where(np.arange(result.steps.mask.shape[0]) >= half, np.radians(10.0), 0.0).astype(dtype)
    corrected = eqx.tree_at(
        lambda r: (r.heading_rad, r.pose_correction_rad),
        result,
        (result.heading_rad + correction, correction),
    )
    landmark_t, positions = _landmarks(recording, truth)
    landmarks = dict(landmark_t_s=landmark_t, landmarks_en_m=positions)
    plain = diagnose(recording, results, params, **landmarks).segments
    both = diagnose(recording, {"corrected": corrected}, params, **landmarks).segments
    device = (both["error_deg"] - both["pose_correction_deg"] - plain["error_deg"] + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(device, 0.0, atol=1e-4)
    step_times = np.asarray(result.steps.times)[np.asarray(result.steps.mask)]
    after = both["t_start_s"] >= step_times[half]
    assert after.any() and (~after).any()
    np.testing.assert_allclose(both["pose_correction_deg"][after], 10.0, atol=1e-4)
    before = both["t_end_s"] <= step_times[half]
    assert before.any() and (both["pose_correction_deg"][before] == 0.0).all()


def test_bad_arguments_raise_clear_errors(walk):
    recording, _, params, results, _ = walk
    with pytest.raises(ValueError, match="results is empty"):
        diagnose(recording, {}, params)
    with pytest.raises(ValueError, match="both reference_t_s and reference_heading_rad"):
        diagnose(recording, results, params, reference_t_s=np.asarray(recording.t))
    with pytest.raises(ValueError, match="both landmark_t_s and landmarks_en_m"):
        diagnose(recording, results, params, landmark_t_s=np.zeros(2))
    with pytest.raises(ValueError, match="window_s"):
        diagnose(recording, results, params, window_s=0.0)


def test_stream_info_and_the_figure(walk):
    recording, _, params, results, own = walk
    t = np.arange(0.0, 10.0, 0.01)
    t = np.delete(t, [500, 501])  # a 30 ms gap
    info = stream_info("gyr", t, logged_t=t + 0.2 + 0.001 * np.sin(t))
    assert info.rate_hz == pytest.approx(100.0)
    assert info.max_gap_s == pytest.approx(0.03)
    assert info.clock_offset_s == pytest.approx(0.2, abs=1e-3)
    assert 0.0 < info.clock_jitter_s < 1e-3
    t_rec = np.asarray(recording.t)
    d = diagnose(
        recording,
        results,
        params,
        reference_t_s=t_rec,
        reference_heading_rad=own.gyro_heading_rad,
        streams={"gyr": info},
    )
    fig = diagnosis_figure(d, title="simulated")
    assert len(fig.axes) == 4
    assert "gyr 100 Hz" in fig._suptitle.get_text()
