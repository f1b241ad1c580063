"""The Tyrex loader on a vendored 15 s excerpt of a texting walk (with its motion capture) and on malformed copies."""

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from _paths import DATA

from pdrjax.geometry import quat_to_matrix
from pdrjax.io import load_tyrex, load_tyrex_magnetometer

WALK = DATA / "tyrex_walk_excerpt" / "android" / "Thibaud_Nexus5_NoDist_Texting"
CALIB = DATA / "tyrex_calib_mag" / "calib_mag_Nexus5_d1"


@pytest.fixture(scope="module")
def walk():
    return load_tyrex(WALK)


def _body_rate(rotation: np.ndarray, fs: float) -> np.ndarray:
    """vee(Rᵀ dR/dt) for body-to-world matrices R (the rate in the body frame), rad/s."""
    d = np.gradient(rotation, 1.0 / fs, axis=0)
    w = np.einsum("nji,njk->nik", rotation, d)
    return 0.5 * np.stack([w[:, 2, 1] - w[:, 1, 2], w[:, 0, 2] - w[:, 2, 0], w[:, 1, 0] - w[:, 0, 1]], axis=1)


def _gyro_at(recording, reference, t_s: np.ndarray) -> np.ndarray:
    gyr = np.asarray(recording.gyr) - reference.gyro_drift_rad_s
    return np.stack([np.interp(t_s, np.asarray(recording.t), gyr[:, c]) for c in range(3)], axis=1)


def test_walk_excerpt_loads_with_plausible_units(walk):
    recording, reference = walk
    t = np.asarray(recording.t)
    assert float(recording.fs) == 199.0  # the accelerometer's 198.6 Hz, rounded
    np.testing.assert_allclose(np.diff(t), 1 / 199.0, atol=1e-9)
    assert 14.0 < t[-1] - t[0] < 15.0 and t[0] == pytest.approx(0.566, abs=1e-3)  # gyro starts last
    assert recording.pdr_preset == "phone"  # run(recording) uses pdrjax.pdr.phone_params
    assert recording.acc.shape == recording.gyr.shape == recording.mag.shape == (t.size, 3)
    assert np.linalg.norm(np.asarray(recording.acc), axis=1).mean() == pytest.approx(9.8, abs=0.3)
    # Raw field: hard iron ~(60, -75, 412) µT; minus Android's estimate it is the Earth field (~43 µT here).
    np.testing.assert_allclose(reference.android_bias_uT[0], [59.978516, -74.679565, 412.08496])
    field = np.linalg.norm(np.asarray(recording.mag) - reference.android_bias_uT, axis=1)
    assert 35.0 < field.mean() < 50.0 and np.linalg.norm(np.asarray(recording.mag), axis=1).mean() > 300.0
    np.testing.assert_allclose(
        reference.gyro_drift_rad_s, np.tile([0.008499147, -0.003982544, 0.068847656], (t.size, 1))
    )
    # The walk starts at once: detected as one walk, no rest.
    walk_t = t[np.asarray(recording.walk)]
    assert walk_t[0] < 1.0 and walk_t[-1] > t[-1] - 0.5 and not np.asarray(recording.still).any()
    assert reference.device == "LGE Nexus 5" and reference.start_time_unix_s == 1464686052
    assert reference.start_datetime_utc.date().isoformat() == "2016-05-31"


def test_android_rotation_vector_is_scalar_first_body_to_enu(walk):
    recording, reference = walk
    rv = reference.rotation_vector
    assert rv.quat.shape == (rv.t_s.size, 4) and np.all(np.diff(rv.t_s) > 0) and np.all(rv.quat[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(rv.quat, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(rv.accuracy_rad, np.radians(10.0), rtol=1e-6)
    assert reference.game_rotation_vector is None
    # Body-to-world: Rᵀ z_up is gravity's reaction in the body frame, i.e. along the specific force.
    up_body = np.swapaxes(np.asarray(quat_to_matrix(rv.quat)), 1, 2)[:, :, 2]
    acc = np.stack(
        [np.interp(rv.t_s, np.asarray(recording.t), np.asarray(recording.acc)[:, c]) for c in range(3)], 1
    )
    cosine = np.sum(up_body * acc / np.linalg.norm(acc, axis=1, keepdims=True), axis=1)
    assert np.degrees(np.median(np.arccos(np.clip(cosine, -1, 1)))) < 10.0


def test_mocap_is_on_the_phone_clock_in_metres_and_consistent(walk):
    recording, reference = walk
    mocap = reference.mocap
    assert (
        mocap.frame_rate_hz == 60.0 and mocap.time_alignment_s == 0.98 and mocap.body_name == "Nexus5-Handler"
    )
    # Frame i at mocap time i/60, phone time i/60 - 0.98; the excerpt's mocap outlasts the phone by 1 s.
    np.testing.assert_allclose(mocap.t_s[:2], [-0.98, 1 / 60 - 0.98])
    assert mocap.t_s[0] < float(recording.t[0]) and mocap.t_s[-1] > float(recording.t[-1])
    assert mocap.tracked.all() and np.all(np.abs(mocap.position_m) < 5.0)  # a room, in metres
    assert 0.8 < np.median(mocap.position_m[:, 2]) < 1.6  # a phone held at chest height
    np.testing.assert_allclose(
        mocap.rotation @ np.swapaxes(mocap.rotation, 1, 2),
        np.broadcast_to(np.eye(3), mocap.rotation.shape),
        atol=1e-6,
    )
    np.testing.assert_allclose(np.asarray(quat_to_matrix(mocap.quat)), mocap.rotation, atol=1e-6)


def test_mocap_rotation_convention_matches_the_gyroscope(walk):
    # Column-major 3x3 of each Rotations column = body-to-mocap: its body rate matches the gyro per axis;
    # the transposed (row-major) reading does not. timeAlignment.txt is ~28 ms late (module docstring).
    recording, reference = walk
    mocap = reference.mocap
    rate = _body_rate(mocap.rotation, mocap.frame_rate_hz)
    inside = (mocap.t_s > float(recording.t[0]) + 0.1) & (mocap.t_s < float(recording.t[-1]) - 0.1)

    def correlations(rate, shift):
        gyro = _gyro_at(recording, reference, mocap.t_s[inside] + shift)
        return np.array([np.corrcoef(rate[inside, c], gyro[:, c])[0, 1] for c in range(3)]), gyro

    shifts = np.arange(0.0, 0.061, 0.002)
    residual = [np.sqrt(np.mean((rate[inside] - correlations(rate, s)[1]) ** 2)) for s in shifts]
    best = shifts[int(np.argmin(residual))]
    assert 0.02 <= best <= 0.036, best
    per_axis, gyro = correlations(rate, best)
    assert np.all(per_axis > 0.95), per_axis
    magnitude = np.corrcoef(np.linalg.norm(rate[inside], axis=1), np.linalg.norm(gyro, axis=1))[0, 1]
    assert magnitude > 0.99
    # With the file's alignment alone the magnitudes still agree well.
    gyro0 = _gyro_at(recording, reference, mocap.t_s[inside])
    assert np.corrcoef(np.linalg.norm(rate[inside], axis=1), np.linalg.norm(gyro0, axis=1))[0, 1] > 0.9
    transposed, _ = correlations(_body_rate(np.swapaxes(mocap.rotation, 1, 2), mocap.frame_rate_hz), best)
    assert np.all(np.abs(transposed[:2]) < 0.3) and transposed[2] < -0.95, transposed
    # The rigid body's axes are the phone's within a few degrees (Wahba fit of the two rate series).
    u, _, vt = np.linalg.svd(gyro.T @ rate[inside])
    fit = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    assert np.degrees(np.arccos((np.trace(fit) - 1) / 2)) < 3.0
    # A corrected offset moves the frames later on the phone clock.
    _, shifted = load_tyrex(WALK, mocap_offset_s=0.98 - best, calibration=[], still=[], walk=[])
    np.testing.assert_allclose(shifted.mocap.t_s - mocap.t_s, best, atol=1e-12)


def test_calibration_folders_load_their_magnetometer():
    t, mag, bias = load_tyrex_magnetometer(CALIB)
    assert mag.shape == bias.shape == (t.size, 3) and t.size > 1000 and np.all(np.diff(t) > 0)
    np.testing.assert_allclose(bias[0], [57.77246, -73.66943, 411.0855])
    assert 35.0 < np.median(np.linalg.norm(mag - bias, axis=1)) < 60.0
    # load_tyrex refuses the magnetometer-only folder and names the function that reads it.
    with pytest.raises(ValueError, match=r"only the magnetometer.*load_tyrex_magnetometer"):
        load_tyrex(CALIB)


def _copy(tmp_path: Path, name: str = "Thibaud_Nexus5_NoDist_Texting") -> Path:
    folder = tmp_path / "android" / name
    shutil.copytree(WALK, folder)
    return folder


def _edit(path: Path, change) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(change(lines)) + "\n")


def test_malformed_stream_files_raise_clear_errors(tmp_path):
    folder = _copy(tmp_path)
    gyro = (folder / "gyroscope.txt").read_text()

    _edit(folder / "gyroscope.txt", lambda lines: lines[:5])  # truncated
    with pytest.raises(ValueError, match=r"Texting: the gyr stream has 5 samples.*truncated"):
        load_tyrex(folder, mocap=False)

    _edit(
        folder / "gyroscope.txt",
        lambda _: [*gyro.splitlines()[:100], gyro.splitlines()[120], *gyro.splitlines()[100:]],
    )
    with pytest.raises(ValueError, match="gyr timestamp goes backwards at sample 101"):
        load_tyrex(folder, mocap=False)

    lines = gyro.splitlines()
    _edit(
        folder / "gyroscope.txt",
        lambda _: [
            *lines[:300],
            *(f"{x.split()[0]} nan nan nan 0 0 0" for x in lines[300:400]),
            *lines[400:],
        ],
    )
    with pytest.raises(ValueError, match=r"gyr stream has non-finite readings for 0\.50\d s"):
        load_tyrex(folder, mocap=False)

    _edit(folder / "gyroscope.txt", lambda _: [x.replace(" ", ",") for x in lines])
    with pytest.raises(ValueError, match=r"gyroscope.txt has 1 column\(s\), expected 7 .*delimiter"):
        load_tyrex(folder, mocap=False)

    bad = lines[2].split()
    bad[1] = "abc"
    _edit(folder / "gyroscope.txt", lambda _: [*lines[:2], " ".join(bad), *lines[3:]])
    with pytest.raises(ValueError, match=r"gyroscope\.txt, line 3, column 2: 'abc' is not a number"):
        load_tyrex(folder, mocap=False)

    _edit(folder / "gyroscope.txt", lambda _: [*lines[:2], lines[2] + " 1.0", *lines[3:]])
    with pytest.raises(
        ValueError, match=r"different numbers of values \(Expected 7 fields in line 3, saw 8\)"
    ):
        load_tyrex(folder, mocap=False)

    (folder / "gyroscope.txt").write_text("")
    with pytest.raises(ValueError, match=r"gyroscope\.txt is empty"):
        load_tyrex(folder, mocap=False)

    (folder / "gyroscope.txt").unlink()
    (folder / "magnetometer.txt").unlink()
    with pytest.raises(FileNotFoundError, match=r"gyroscope\.txt is missing"):
        load_tyrex(folder, mocap=False)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_tyrex(tmp_path / "nowhere")


def test_a_cut_last_line_is_dropped_not_fatal(tmp_path):
    folder = _copy(tmp_path)
    text = (folder / "accelerometer.txt").read_text()
    (folder / "accelerometer.txt").write_text(text[: len(text) - 12])  # the last line loses its z value
    with pytest.warns(
        UserWarning, match=r"accelerometer\.txt: dropped 1 unreadable line \(line \d+\): cut short"
    ):
        recording, reference = load_tyrex(folder, mocap=False, calibration=[], still=[], walk=[])
    assert np.isfinite(np.asarray(recording.acc)).all()
    assert len(reference.dropped_lines["accelerometer.txt"]) == 1


def test_mocap_files_lookup_errors_and_lost_tracking(tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    folder = _copy(tmp_path)
    phases = {"calibration": [], "still": [], "walk": []}
    # No mocap beside the copy: none in the reference.
    assert load_tyrex(folder, **phases)[1].mocap is None
    with pytest.raises(FileNotFoundError, match="mocap=True"):
        load_tyrex(folder, mocap=True, **phases)

    # A capture in <folder>/qualisys/ with lost frames: NaN pose, tracked False.
    name = folder.name
    source = WALK.parent.parent / "qualisys" / f"{name}.mat"
    capture = scipy_io.loadmat(source, simplify_cells=True)[name]
    capture["RigidBodies"]["Rotations"][:, 100:130] = np.nan
    capture["RigidBodies"]["Positions"][:, 100:130] = np.nan
    (folder / "qualisys").mkdir()
    scipy_io.savemat(folder / "qualisys" / f"{name}.mat", {name: capture})
    mocap = load_tyrex(folder, **phases)[1].mocap
    assert not mocap.tracked[100:130].any() and mocap.tracked[:100].all() and mocap.tracked[130:].all()
    assert np.isnan(mocap.quat[100:130]).all() and np.isnan(mocap.position_m[100:130]).all()
    assert np.isfinite(mocap.quat[130:]).all()

    (folder / "timeAlignment.txt").unlink()
    with pytest.raises(ValueError, match=r"no timeAlignment\.txt.*mocap_offset_s"):
        load_tyrex(folder, **phases)
    assert load_tyrex(folder, mocap_offset_s=1.0, **phases)[1].mocap.t_s[0] == -1.0

    (folder / "qualisys" / f"{name}.mat").write_bytes(source.read_bytes()[:5000])
    with pytest.raises(ValueError, match=r"could not be read as a MATLAB \.mat file.*truncated"):
        load_tyrex(folder, mocap_offset_s=1.0, **phases)
    scipy_io.savemat(folder / "qualisys" / f"{name}.mat", {"x": np.zeros(3)})
    with pytest.raises(ValueError, match="no Qualisys capture"):
        load_tyrex(folder, mocap_offset_s=1.0, **phases)


def test_game_rotation_vector_is_read_when_present(tmp_path):
    folder = _copy(tmp_path)
    rows = [" ".join(x.split()[:5]) for x in (folder / "rotation-vector.txt").read_text().splitlines()]
    (folder / "game-rotation-vector.txt").write_text("\n".join(rows) + "\n")
    reference = load_tyrex(folder, mocap=False, calibration=[], still=[], walk=[])[1]
    game = reference.game_rotation_vector
    assert game.accuracy_rad is None
    np.testing.assert_allclose(game.quat, reference.rotation_vector.quat)


def test_missing_scipy_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "scipy.io", None)  # `import scipy.io` now raises ImportError
    with pytest.raises(ImportError, match=r"pip install pdrjax\[io\]"):
        load_tyrex(WALK, calibration=[], still=[], walk=[])
