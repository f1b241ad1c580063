"""The BROAD loader on a vendored 14 s cut of a slow-rotation trial and on malformed copies."""

from pathlib import Path

import numpy as np
import pytest
from _paths import DATA

from pdrjax.geometry import quat_to_matrix
from pdrjax.io import load_broad

scipy_io = pytest.importorskip("scipy.io")

TRIAL = DATA / "broad_excerpt" / "01_undisturbed_slow_rotation_A.mat"
FS = 2000.0 / 7.0  # 285.714 Hz


@pytest.fixture(scope="module")
def trial():
    return load_broad(TRIAL)


@pytest.fixture(scope="module")
def raw():
    return scipy_io.loadmat(TRIAL, simplify_cells=True)


def test_trial_keeps_its_own_clock_and_samples(trial, raw):
    recording, reference = trial
    t = np.asarray(recording.t)
    assert float(recording.fs) == pytest.approx(FS) and reference.sampling_rate_hz == pytest.approx(FS)
    np.testing.assert_array_equal(t, np.arange(4000) / reference.sampling_rate_hz)
    np.testing.assert_array_equal(reference.t_s, t)
    for name in ("acc", "gyr", "mag"):  # no resampling at the file's rate
        np.testing.assert_array_equal(np.asarray(getattr(recording, name)), raw[f"imu_{name}"])
    still = np.asarray(recording.still)
    assert np.linalg.norm(np.asarray(recording.acc)[still], axis=1).mean() == pytest.approx(9.81, abs=0.15)
    assert np.linalg.norm(np.asarray(recording.gyr)[still], axis=1).mean() < 0.03
    field = np.linalg.norm(np.asarray(recording.mag), axis=1)
    assert 40.0 < field.mean() < 47.0 and field.std() < 2.0  # already calibrated
    assert reference.trial == "01_undisturbed_slow_rotation_A" and "BROAD" in reference.info


def test_default_phases_are_the_rest_and_the_movement(trial):
    recording, reference = trial
    np.testing.assert_array_equal(np.asarray(recording.walk), reference.movement)
    first = int(np.argmax(reference.movement))
    assert first == 1656  # 5.8 s of rest in the cut
    np.testing.assert_array_equal(np.asarray(recording.still), np.arange(4000) < first)
    calibration = np.asarray(recording.calibration)
    assert calibration.any() and not (calibration & np.asarray(recording.still)).any()


def test_optical_quaternion_is_scalar_first_imu_to_enu(trial):
    recording, reference = trial
    assert reference.tracked.all()
    np.testing.assert_allclose(np.linalg.norm(reference.quat, axis=1), 1.0, atol=1e-9)
    gyr = np.asarray(recording.gyr)

    def rate_correlations(quat, transpose=False):
        r = np.asarray(quat_to_matrix(quat))
        r = np.swapaxes(r, 1, 2) if transpose else r
        d = np.gradient(r, 1.0 / FS, axis=0)
        w = np.einsum("nji,njk->nik", r, d)
        rate = 0.5 * np.stack([w[:, 2, 1] - w[:, 1, 2], w[:, 0, 2] - w[:, 2, 0], w[:, 1, 0] - w[:, 0, 1]], 1)
        moving = reference.movement
        return np.array([np.corrcoef(rate[moving, c], gyr[moving, c])[0, 1] for c in range(3)])

    # Per axis on the cut: 0.97/1.00/0.99; scalar-last 0.05/-0.95/0.25; transposed -0.42/-0.95/-0.72.
    assert np.all(rate_correlations(reference.quat) > 0.95)
    assert rate_correlations(reference.quat[:, [1, 2, 3, 0]]).min() < 0.0  # scalar-last reading
    assert rate_correlations(reference.quat, transpose=True).min() < 0.0  # world-to-body reading
    # At rest, R^T z_up is along the specific force.
    still = np.asarray(recording.still)
    up_body = np.asarray(quat_to_matrix(reference.quat[still]))[:, 2, :]
    acc = np.asarray(recording.acc)[still]
    cosine = np.sum(up_body * acc / np.linalg.norm(acc, axis=1, keepdims=True), axis=1)
    assert np.degrees(np.median(np.arccos(np.clip(cosine, -1.0, 1.0)))) < 3.0
    assert np.all(np.abs(reference.position_m) < 3.0)  # metres


def test_other_rate_and_given_phases(trial):
    _, reference = trial
    recording, _ = load_broad(TRIAL, fs=100.0, walk=(1.0, 3.0))
    t = np.asarray(recording.t)
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-12)
    walk_t = t[np.asarray(recording.walk)]
    np.testing.assert_allclose(walk_t[[0, -1]], [1.0, 3.0], atol=1e-9)
    still_t = t[np.asarray(recording.still)]
    assert still_t[-1] < reference.t_s[np.argmax(reference.movement)] < still_t[-1] + 0.02


def _write(tmp_path: Path, raw: dict, name: str = "trial.mat", **changes) -> Path:
    data = {k: v for k, v in raw.items() if not k.startswith("__")}
    data.update(changes)
    for key in [k for k, v in changes.items() if v is None]:
        del data[key]
    path = tmp_path / name
    scipy_io.savemat(path, data)
    return path


def test_trials_without_movement_or_rest_still_load(tmp_path, raw):
    recording, _ = load_broad(_write(tmp_path, raw, movement=np.zeros(4000, np.uint8)))
    assert not np.asarray(recording.walk).any()
    moving = np.ones(4000, np.uint8)
    recording, _ = load_broad(_write(tmp_path, raw, movement=moving))
    assert np.asarray(recording.walk).all() and not np.asarray(recording.still).any()


def test_malformed_trials_raise_clear_errors(tmp_path, raw):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_broad(tmp_path / "nothing.mat")
    with pytest.raises(ValueError, match=r"trial\.mat: no imu_mag; a BROAD trial holds"):
        load_broad(_write(tmp_path, raw, imu_mag=None))
    gyr = raw["imu_gyr"].copy()
    gyr[1000:1150] = np.nan  # 0.52 s
    with pytest.raises(ValueError, match=r"gyr stream has non-finite readings for 0\.52\d s"):
        load_broad(_write(tmp_path, raw, imu_gyr=gyr))
    with pytest.raises(ValueError, match=r"imu_acc has shape \(4000, 2\), expected \(N, 3\)"):
        load_broad(_write(tmp_path, raw, imu_acc=raw["imu_acc"][:, :2]))
    with pytest.raises(ValueError, match="different lengths"):
        load_broad(_write(tmp_path, raw, opt_pos=raw["opt_pos"][:-5]))
    with pytest.raises(ValueError, match="sampling_rate is"):
        load_broad(_write(tmp_path, raw, sampling_rate=0.0))
    short = {k: raw[k][:200] for k in ("imu_acc", "imu_gyr", "imu_mag", "opt_quat", "opt_pos", "movement")}
    with pytest.raises(ValueError, match=r"overlap for 0\.70 s, shorter than min_duration_s"):
        load_broad(_write(tmp_path, raw, **short))
    truncated = tmp_path / "cut.mat"
    truncated.write_bytes(TRIAL.read_bytes()[:20000])
    with pytest.raises(ValueError, match=r"cut\.mat could not be read as a MATLAB \.mat file.*truncated"):
        load_broad(truncated)
