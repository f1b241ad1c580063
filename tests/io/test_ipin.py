"""load_ipin on a vendored IPIN 2023 logfile and on malformed copies of it."""

import gzip

import numpy as np
import pytest
from _paths import DATA

from pdrjax.io import load_ipin

IPIN = DATA / "ipin2023_track3"
LOG = IPIN / "IPIN2023_T3_TrainingTrial01_repetition03.txt.gz"


@pytest.fixture(scope="module")
def loaded():
    return load_ipin(LOG)


@pytest.fixture(scope="module")
def lines():
    with gzip.open(LOG, "rt") as f:
        return f.readlines()


def _write(tmp_path, lines, name="log.txt"):
    path = tmp_path / name
    path.write_text("".join(lines))
    return path


def test_real_log_streams_and_clock(loaded):
    recording, reference = loaded
    t = np.asarray(recording.t)
    assert float(recording.fs) == 50.0  # this phone (SM-G930F) logs every stream at 50 Hz
    np.testing.assert_allclose(np.diff(t), 1 / 50, rtol=1e-9)
    gravity = np.linalg.norm(np.asarray(recording.acc)[np.asarray(recording.still)], axis=1).mean()
    assert abs(gravity - 9.81) < 0.2
    field = np.linalg.norm(np.asarray(recording.mag), axis=1)
    assert 20 < np.median(field) < 60  # µT, indoors
    assert reference.phone.startswith("samsung")


def test_real_log_phases(loaded):
    recording, reference = loaded
    t = np.asarray(recording.t)
    walk, still, calibration = (
        np.asarray(m) for m in (recording.walk, recording.still, recording.calibration)
    )
    # The walk is the landmark span; the phone is waved first, then rests in the hand.
    assert t[walk][0] == pytest.approx(reference.landmark_t_s[0], abs=0.02)
    assert t[walk][-1] == pytest.approx(reference.landmark_t_s[-1], abs=0.02)
    assert 15 < calibration.sum() / 50 < 35 and t[calibration].max() < t[still].min()
    assert still.sum() / 50 > 10 and t[still].max() <= t[walk][0]
    # Calibration samples are only those Android flags as high accuracy.
    assert (reference.mag_accuracy[calibration] >= 3).all() and (reference.mag_accuracy < 3).any()


def test_real_log_landmarks_and_ahrs(loaded):
    recording, reference = loaded
    assert reference.landmarks_en_m.shape == (14, 2) and reference.is_closed_loop
    assert reference.path_length_m == pytest.approx(101.6, abs=0.1)  # as the data set's README states
    # Android's heading agrees with the tilt-free magnetometer heading of the resting phone (flat, RFU).
    still = np.asarray(recording.still)
    mag = np.asarray(recording.mag)[still].mean(axis=0)
    acc = np.asarray(recording.acc)[still].mean(axis=0)
    up = acc / np.linalg.norm(acc)
    horizontal = mag - (mag @ up) * up
    forward = np.array([0.0, 1.0, 0.0]) - up[1] * up
    east = np.cross(horizontal, up)  # with x right, y forward, z up: north × up = east
    heading = np.arctan2(east @ forward, horizontal @ forward)
    t_still = np.asarray(recording.t)[still]
    ahrs = np.interp(t_still.mean(), reference.ahrs_t_s, np.unwrap(reference.ahrs_heading_rad))
    assert abs(np.angle(np.exp(1j * (heading - ahrs)))) < np.radians(15)


def test_walk_given_explicitly(tmp_path, lines):
    recording, _ = load_ipin(LOG, walk=(100.0, 150.0), calibration=[(1.0, 20.0)])
    t = np.asarray(recording.t)
    assert t[np.asarray(recording.walk)][[0, -1]] == pytest.approx([100.0, 150.0], abs=0.02)
    assert np.asarray(recording.still).any() and t[np.asarray(recording.still)].max() < 100.0


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_ipin(IPIN / "nope.txt")


def test_missing_sensor(tmp_path, lines):
    path = _write(tmp_path, [line for line in lines if not line.startswith("GYRO")])
    with pytest.raises(ValueError, match="no GYRO lines"):
        load_ipin(path)


def test_wrong_delimiter(tmp_path, lines):
    path = _write(tmp_path, [line.replace(";", ",") if not line.startswith("%") else line for line in lines])
    with pytest.raises(ValueError, match="wrong delimiter"):
        load_ipin(path)


def test_truncated_line(tmp_path, lines):
    cut = [line for line in lines]
    index = next(i for i, line in enumerate(cut) if line.startswith("ACCE"))
    cut[index] = cut[index][:20] + "\n"
    with pytest.raises(ValueError, match=f"line {index + 1}"):
        load_ipin(_write(tmp_path, cut))


def test_truncated_file(tmp_path, lines):
    header = [line for line in lines if line.startswith("%")]
    body = [line for line in lines if not line.startswith("%")][:200]  # ~2 s of data
    with pytest.raises(ValueError, match="truncated"):
        load_ipin(_write(tmp_path, header + body), walk=(0.5, 1.0))


def test_shuffled_timestamps(tmp_path, lines):
    shuffled = list(lines)
    acce = [i for i, line in enumerate(shuffled) if line.startswith("ACCE")]
    a, b = acce[500], acce[501]
    shuffled[a], shuffled[b] = shuffled[b], shuffled[a]
    with pytest.raises(ValueError, match="acc timestamp goes backwards"):
        load_ipin(_write(tmp_path, shuffled))


def test_nan_run(tmp_path, lines):
    broken = list(lines)
    acce = [i for i, line in enumerate(broken) if line.startswith("ACCE")]
    for i in acce[3000:3050]:  # 1 s of NaN readings
        fields = broken[i].split(";")
        fields[3:6] = ["NaN"] * 3
        broken[i] = ";".join(fields)
    with pytest.raises(ValueError, match="acc stream has non-finite readings"):
        load_ipin(_write(tmp_path, broken))


def test_no_landmarks_needs_a_walk(tmp_path, lines):
    path = _write(tmp_path, [line for line in lines if not line.startswith("POSI")])
    with pytest.raises(ValueError, match="give walk="):
        load_ipin(path)
    recording, reference = load_ipin(path, walk=(70.0, 120.0))
    assert reference.landmark_t_s.shape == (0,) and np.asarray(recording.walk).any()
