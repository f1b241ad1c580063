"""pdrjax.evaluate.mocap and its Tyrex adapter pdrjax.evaluate.tyrex: capture alignment and heading scores,
on a synthetic capture with known answers and on the vendored 15 s Tyrex excerpt (the ``tyrex`` fixture)."""

import numpy as np
import pytest

from pdrjax import geometry
from pdrjax.evaluate import PDRJAX_ESTIMATORS, Estimate, GyroIntegration, PhoneOrientation, WalkContext
from pdrjax.evaluate import mocap as mh
from pdrjax.evaluate import tyrex as ty

# Synthetic capture: frames 30 ms later on the phone clock than the given alignment says, rigid-body axes
# 3° off the phone's, two untracked frames and one wrong pose.
LAG_S = 0.030
X_TRUE = np.asarray(geometry.quat_to_matrix(geometry.quat_from_rotvec(np.radians([2.0, -1.0, 2.0]))))
UNTRACKED = (900, 901)
GLITCH = 1500


def attitude(t):
    """A smooth, non-periodic phone attitude (body to world), (N, 4)."""
    roll = 0.15 * np.sin(2 * np.pi * 1.7 * t)
    pitch = -0.3 + 0.1 * np.sin(2 * np.pi * 0.9 * t + 1.0)
    heading = 1.5 * np.sin(2 * np.pi * 0.03 * t) + 0.2 * np.sin(2 * np.pi * 1.1 * t)
    return np.asarray(geometry.quat_from_euler(roll, pitch, heading))


def body_rate(t, h=1e-4):
    """Central-difference body rate of `attitude`, rad/s, (N, 3)."""
    step = geometry.quat_multiply(geometry.quat_conjugate(attitude(t - h / 2)), attitude(t + h / 2))
    return np.asarray(geometry.quat_to_rotvec(step)) / h


@pytest.fixture(scope="module")
def synthetic():
    t_phone = np.arange(0.0, 40.0, 1 / 200)
    frames = np.arange(60 * 1, 60 * 39) / 60.0  # true phone times of the frames
    rotation = np.asarray(geometry.quat_to_matrix(attitude(frames))) @ X_TRUE  # R_mocap = R_phone X
    rotation[GLITCH] = (
        np.asarray(geometry.quat_to_matrix(geometry.quat_from_rotvec([0.5, 0.0, 0.0]))) @ rotation[GLITCH]
    )
    tracked = np.ones(frames.size, bool)
    tracked[list(UNTRACKED)] = False
    rotation[~tracked] = np.nan
    acc = np.asarray(
        geometry.quat_rotate(
            geometry.quat_conjugate(attitude(t_phone)), np.tile([0, 0, 9.81], (t_phone.size, 1))
        )
    )
    arrays = dict(
        t_gyro=t_phone,
        gyro=body_rate(t_phone),
        mocap_t_s=frames - LAG_S,
        mocap_rotation=rotation,
        tracked=tracked,
    )
    alignment = mh.align_mocap(**arrays, time_alignment_s=1.0, acc=acc, sync="gyro")
    return arrays, alignment


def test_synthetic_alignment_recovers_lag_axes_and_bad_frames(synthetic):
    arrays, alignment = synthetic
    assert alignment.time_alignment_gyro_s == pytest.approx(1.0 - LAG_S, abs=1e-6)
    assert alignment.lag_ms == pytest.approx(-30.0, abs=1e-3)
    np.testing.assert_allclose(alignment.body_to_phone, X_TRUE, atol=1e-4)
    assert alignment.body_to_phone_deg == pytest.approx(3.0, abs=0.01)
    assert alignment.gravity_tilt_deg < 0.01 and alignment.rate_mse_gyro < 1e-4 < alignment.rate_mse_file
    assert alignment.untracked_frames == 2 and alignment.glitch_frames == 1
    assert alignment.dropped_frames == 7 + 8  # ±3 frames around each
    np.testing.assert_allclose(alignment.t_s, arrays["mocap_t_s"] + LAG_S, atol=1e-9)
    assert not alignment.scored[GLITCH - 3 : GLITCH + 4].any() and alignment.scored[GLITCH + 4]
    assert alignment.t_s[alignment.scored][0] >= 5.0 and alignment.t_s[alignment.scored][-1] <= 40.0
    # The reference attitude is the phone's wherever it is scored.
    true = attitude(alignment.t_s[alignment.scored])
    dot = np.abs(np.sum(true * alignment.quat_ref[alignment.scored], axis=1))
    assert np.degrees(2 * np.arccos(np.clip(dot, 0, 1))).max() < 0.01


def test_score_removes_a_constant_yaw_and_measures_a_ramp(synthetic):
    arrays, alignment = synthetic
    t = arrays["t_gyro"]
    world = 1.0  # another world: the same attitude turned 1 rad about up
    turned = np.asarray(
        geometry.quat_multiply(geometry.quat_from_rotvec(np.tile([0, 0, world], (t.size, 1))), attitude(t))
    )
    exact = mh.score_heading(alignment, t, turned)
    assert exact.n == alignment.scored.sum() and exact.offset_rad == pytest.approx(-world, abs=1e-5)
    row = exact.row()
    # What is left is the linear interpolation of the 200 Hz heading at the frames (~1e-5 rad).
    assert row["rmse_deg"] < 5e-3 and row["rmse_start_deg"] < 5e-3 and row["rmse_1s_deg"] < 5e-3
    # Matrices give the same score as quaternions.
    matrices = mh.score_heading(alignment, t, np.asarray(geometry.quat_to_matrix(turned)))
    assert matrices.row()["rmse_deg"] == pytest.approx(row["rmse_deg"], abs=1e-9)
    # A heading drifting at k rad/s: error −(world + k t) (clockwise heading, counter-clockwise turn).
    k = np.radians(0.5)
    drift = geometry.quat_from_rotvec(np.stack([np.zeros_like(t), np.zeros_like(t), world + k * t], axis=1))
    ramp = mh.score_heading(alignment, t, np.asarray(geometry.quat_multiply(drift, attitude(t))))
    times = alignment.t_s[alignment.scored]
    error = -(world + k * times)
    offset = np.angle(np.mean(np.exp(1j * error)))
    np.testing.assert_allclose(ramp.error_rad, error - offset, atol=1e-4)
    start = np.angle(np.mean(np.exp(1j * error[times < times[0] + 1.0])))
    np.testing.assert_allclose(ramp.error_start_rad, error - start, atol=1e-4)
    np.testing.assert_allclose(ramp.error_1s_rad, -k, atol=1e-4)
    assert ramp.row()["rmse_1s_deg"] == pytest.approx(0.5, abs=1e-3)
    pooled = mh.pooled_rows([exact, ramp])
    assert pooled["n"] == 2 * exact.n and pooled["max_deg"] == pytest.approx(ramp.row()["max_deg"])


def test_score_rejects_bad_input(synthetic):
    arrays, alignment = synthetic
    t = arrays["t_gyro"]
    with pytest.raises(ValueError, match=r"attitude must be \(8000, 4\) quaternions"):
        mh.score_heading(alignment, t, np.zeros((t.size, 3)))
    with pytest.raises(ValueError, match="covers no scored frame"):
        mh.score_heading(alignment, t[:200], attitude(t[:200]))
    with pytest.raises(ValueError, match="sync must be one of"):
        mh.align_mocap(**arrays, sync="mocap")


DIP = np.radians(60.0)
SPAN_S = (20.0, 22.0)


def _field_body(t, turn_deg=20.0):
    """The field the synthetic phone measures: 48 µT at 60° dip, its horizontal part turned by
    ``turn_deg`` about the vertical during `SPAN_S` (a disturbance of the field's direction only)."""
    turn = np.where((t >= SPAN_S[0]) & (t < SPAN_S[1]), np.radians(turn_deg), 0.0)
    world = 48.0 * np.stack(
        [np.sin(turn) * np.cos(DIP), np.cos(turn) * np.cos(DIP), -np.full(t.size, np.sin(DIP))], 1
    )
    return np.asarray(geometry.quat_rotate(geometry.quat_conjugate(attitude(t)), world)), turn != 0


def test_magnetic_heading_error_is_the_turn_of_the_field_and_zero_elsewhere(synthetic):
    arrays, alignment = synthetic
    t = arrays["t_gyro"]
    field, span = _field_body(t)
    error = np.degrees(mh.magnetic_heading_error(alignment, t, field))
    tested = np.isfinite(error)
    # Untested: before the capture's first scored frame and around the dropped frames.
    assert not tested[t < 5.0].any() and tested.mean() > 0.8
    outside, inside = error[tested & ~span], error[tested & span]
    # The capture levels the field, so only the interpolation between its 60 Hz frames remains: the
    # roll's 17 rad/s² peak acceleration gives ≤ 17 · (1/60)² / 8 ≈ 0.034° of tilt, × tan(60°) in heading.
    assert np.ptp(outside) < 0.2
    np.testing.assert_allclose(np.abs(inside - np.median(outside)), 20.0, atol=0.2)


def test_score_detection_counts_hits_against_the_truth(synthetic):
    arrays, alignment = synthetic
    t = arrays["t_gyro"]
    field, span = _field_body(t)
    exact = mh.score_detection(alignment, t, field, span)
    assert exact.precision == exact.recall == 1.0 and exact.detected_frac == pytest.approx(exact.truth_frac)
    assert exact.truth_frac == pytest.approx(2.0 / 35.0, rel=0.05)  # 2 s of the ~35 s tested
    everything = mh.score_detection(alignment, t, field, np.ones(t.size, bool))
    assert everything.recall == 1.0 and everything.precision == pytest.approx(exact.truth_frac)
    nothing = mh.score_detection(alignment, t, field, np.zeros(t.size, bool))
    assert np.isnan(nothing.precision) and nothing.recall == 0.0 and nothing.detected_frac == 0.0
    # A 3° turn stays under the 5° threshold: nothing truly disturbed, recall undefined.
    small = mh.score_detection(alignment, t, _field_body(t, 3.0)[0], span)
    assert small.truth_frac == 0.0 and np.isnan(small.recall) and small.precision == 0.0
    with pytest.raises(ValueError, match="disturbed must have the shape"):
        mh.score_detection(alignment, t, field, span[:10])
    with pytest.raises(ValueError, match="field_body_uT must have shape"):
        mh.magnetic_heading_error(alignment, t, field[:, :2])
    with pytest.raises(ValueError, match="no sample lies between"):
        mh.magnetic_heading_error(alignment, t[:100], field[:100])
    with pytest.raises(ValueError, match="both disturbed and field_uT"):
        Estimate(t, np.zeros(t.size), disturbed=span)


def test_fit_rotation_recovers_a_rotation_from_noisy_vectors():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(200, 3))
    fitted = np.asarray(geometry.fit_rotation(source, source @ X_TRUE.T + 0.01 * rng.normal(size=(200, 3))))
    np.testing.assert_allclose(fitted, X_TRUE, atol=3e-3)
    # Weights exclude pairs; a reflection is never returned.
    corrupted = (source @ X_TRUE.T).copy()
    corrupted[:20] = -corrupted[:20]
    weights = np.r_[np.zeros(20), np.ones(180)]
    np.testing.assert_allclose(geometry.fit_rotation(source, corrupted, weights), X_TRUE, atol=1e-12)
    assert np.linalg.det(np.asarray(geometry.fit_rotation(source, -source))) == pytest.approx(1.0)


# ------------------------------------------------------------------------------------ the Tyrex excerpt


def test_excerpt_alignment_matches_the_documented_lag(tyrex):
    alignment = tyrex.alignment
    # The file's alignment is ~28 ms late against the gyroscope (pdrjax.io.tyrex).
    assert alignment.lag_ms == pytest.approx(-28.0, abs=10.0)
    assert alignment.rate_mse_gyro < 0.2 * alignment.rate_mse_file
    assert alignment.body_to_phone_deg < 4.0 and alignment.gravity_tilt_deg < 2.0
    assert alignment.glitch_frames == 0 and alignment.max_departure_deg < 5.0
    scored_t = alignment.t_s[alignment.scored]
    assert scored_t[0] == pytest.approx(0.566 + 5.0, abs=0.02) and scored_t[-1] < 15.0
    assert alignment.checks()["scored_frames"] == alignment.scored.sum() > 500


def test_excerpt_gyro_only_and_rotation_vector_scores(tyrex):
    alignment = tyrex.alignment
    context = WalkContext(alignment=alignment)
    gyro = GyroIntegration()(tyrex.recording, tyrex.reference, context)
    gyro = mh.score_heading(alignment, gyro.t_s, gyro.quat).row()
    assert gyro["rmse_deg"] < 3.0 and gyro["rmse_1s_deg"] < 3.0
    rv = PhoneOrientation()(tyrex.recording, tyrex.reference, context)
    rv = mh.score_heading(alignment, rv.t_s, rv.quat).row()
    assert rv["rmse_deg"] < 5.0 and rv["n"] == alignment.scored.sum()


def test_calibration_pairing_is_same_local_day(tyrex):
    calibs = tyrex.calibs
    assert [d.name for d in calibs] == [f"calib_mag_Nexus5_d{i}" for i in (1, 3, 4)]
    # The two development walks' StartTime: Thibaud (2016-05-31) -> d1, Guillaume (2016-06-03) -> d3.
    assert ty.pick_calibration(1464686052, calibs) == (calibs[0], "")
    assert ty.pick_calibration(1464964630, calibs) == (calibs[1], "")
    # A walk of a day without a calibration folder (2016-05-23) is an error, naming the days there are,
    # unless the closest folder in time is explicitly allowed.
    with pytest.raises(
        ValueError, match=r"no calib_mag_\* folder was recorded on 2016-05-23.*allow_other_day"
    ):
        ty.pick_calibration(1464000000, calibs)
    folder, note = ty.pick_calibration(1464000000, calibs, allow_other_day=True)
    assert folder == calibs[0] and note.startswith("no same-day")


def test_fusion_runs_on_the_excerpt(tyrex):
    pytest.importorskip("imufusion")
    evaluation = ty.evaluate_walk(tyrex.walk, tyrex.calibs)
    rows = {row["method"]: row for row in evaluation.rows}
    assert list(rows) == ["rv", "fus_ell", "fus_rej", "gyro"]
    assert evaluation.checks["calib"] == "calib_mag_Nexus5_d1"
    assert all(row["n"] > 500 and np.isfinite(row["rmse_deg"]) for row in rows.values())
    assert rows["fus_ell"]["rmse_deg"] < 10.0 and rows["fus_rej"]["rmse_deg"] < 10.0


def test_pdrjax_estimators_score_beside_the_references_on_the_excerpt(tyrex):
    evaluation = ty.evaluate_walk(tyrex.walk, tyrex.calibs, [GyroIntegration(), *PDRJAX_ESTIMATORS])
    rows = {row["method"]: row for row in evaluation.rows}
    assert list(rows) == [
        "gyro",
        "pdrjax_robust",
        "pdrjax_no_detection",
        "pdrjax_rts",
        "pdrjax_rts_no_detection",
    ]
    # pdrjax's rows cover every scored frame (gyro-only starts at the first one, so has one fewer); on
    # 10 s of a clean walk pdrjax's heading stays within a few degrees of the capture, as gyro-only does.
    scored = evaluation.checks["scored_frames"]
    assert rows["pdrjax_robust"]["n"] == rows["pdrjax_no_detection"]["n"] == scored
    assert rows["pdrjax_rts"]["n"] == rows["pdrjax_rts_no_detection"]["n"] == scored
    assert rows["pdrjax_robust"]["rmse_deg"] < 3.0 and rows["pdrjax_no_detection"]["rmse_deg"] < 6.0
    assert rows["pdrjax_rts"]["rmse_deg"] < 3.0 and rows["pdrjax_rts_no_detection"]["rmse_deg"] < 6.0
    # pdrjax's rows also score the per-sample use of the field against the capture; the references'
    # rows have no such columns (they do not say which samples they trusted).
    for name in ("pdrjax_robust", "pdrjax_no_detection", "pdrjax_rts", "pdrjax_rts_no_detection"):
        assert rows[name]["mag_tested"] > 0 and 0.0 <= rows[name]["mag_truth_frac"] <= 1.0
    assert rows["pdrjax_no_detection"]["mag_detected_frac"] == 0.0  # it uses every sample
    assert rows["pdrjax_rts_no_detection"]["mag_detected_frac"] == 0.0
    assert rows["pdrjax_robust"]["mag_detected_frac"] > 0.0
    assert "mag_tested" not in rows["gyro"]


def test_pdrjax_estimators_take_a_given_fusions_detector_and_filter(tyrex):
    """`PdrjaxRobust(fusion=...)`: the detection rows use its detector, the no-detection rows its filter
    with the gate open; None is `Robust()`."""
    from pdrjax.evaluate import PdrjaxRobust
    from pdrjax.pdr import DisturbanceTests, HeadingFilterParams, Robust

    lenient = DisturbanceTests(magnitude_tol_uT=1e9, dip_tol_rad=1e9, heading_rate_tol_rad=1e9)
    estimators = [
        PdrjaxRobust("default"),
        PdrjaxRobust("lenient", fusion=Robust(tests=lenient)),
        PdrjaxRobust("open", detection=False),
        PdrjaxRobust("open_explicit", detection=False, fusion=Robust()),
        PdrjaxRobust(
            "open_wide", detection=False, fusion=Robust(filter=HeadingFilterParams(mag_heading_std_rad=0.3))
        ),
    ]
    rows = {row["method"]: row for row in ty.evaluate_walk(tyrex.walk, tyrex.calibs, estimators).rows}
    assert rows["lenient"]["mag_detected_frac"] < rows["default"]["mag_detected_frac"]
    assert rows["open_explicit"]["rmse_deg"] == rows["open"]["rmse_deg"]
    assert rows["open_wide"]["rmse_deg"] != rows["open"]["rmse_deg"]
    assert rows["open_wide"]["mag_detected_frac"] == 0.0  # the gate stays open with the given filter
