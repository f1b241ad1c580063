"""The generic CSV loader on a vendored 12 s cut of the x-io Fusion example, on multi-rate layouts, and on
malformed copies."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _paths import DATA

from pdrjax.io import XIO_FUSION_COLUMNS, load_csv

XIO = DATA / "xio_fusion" / "sensor_data.csv"
G = 9.80665


@pytest.fixture(scope="module")
def table():
    return pd.read_csv(XIO)


@pytest.fixture(scope="module")
def xio():
    return load_csv(XIO, preset="xio_fusion")


def _write(tmp_path: Path, frame: pd.DataFrame, name: str = "data.csv", **options) -> Path:
    path = tmp_path / name
    frame.to_csv(path, index=False, **options)
    return path


def test_xio_preset_converts_to_si_units(xio, table):
    recording, reference = xio
    t = np.asarray(recording.t)
    assert float(recording.fs) == 99.0  # the file's 99.2 Hz, rounded
    assert recording.pdr_preset == "paper"  # the default; load_csv(..., pdr_preset="phone") for a phone
    assert reference.rates_hz["acc"] == pytest.approx(99.2, abs=0.1)
    assert t[0] == table["Time (s)"].iloc[0] and 11.5 < t[-1] - t[0] < 12.0
    # The clock starts at the first row, so the first sample is that row, converted.
    first = table.iloc[0]
    np.testing.assert_allclose(np.asarray(recording.acc)[0], first.iloc[4:7].to_numpy(float) * G)
    np.testing.assert_allclose(np.asarray(recording.gyr)[0], np.radians(first.iloc[1:4].to_numpy(float)))
    np.testing.assert_allclose(np.asarray(recording.mag)[0], first.iloc[7:10].to_numpy(float))
    still = np.asarray(recording.still)
    assert still[:300].all()  # the board rests for the first 6 s of the cut
    assert np.linalg.norm(np.asarray(recording.acc)[still], axis=1).mean() == pytest.approx(9.81, abs=0.1)
    assert 35.0 < np.linalg.norm(np.asarray(recording.mag), axis=1).mean() < 50.0
    assert 1.0 < np.abs(np.asarray(recording.gyr)).max() < 5.0  # up to ~150 deg/s of hand rotation, in rad/s
    assert reference.units == {"acc": "g", "gyr": "deg/s", "mag": "uT"} and reference.extra.shape == (
        len(table),
        0,
    )


def test_explicit_columns_by_name_and_position_agree_with_the_preset(xio, table, tmp_path):
    expected = np.asarray(xio[0].acc)
    units = {"acc": "g", "gyr": "deg/s", "mag": "uT"}
    by_name, _ = load_csv(XIO, columns=XIO_FUSION_COLUMNS, units=units, walk=[], pdr_preset="phone")
    np.testing.assert_array_equal(np.asarray(by_name.acc), expected)
    assert by_name.pdr_preset == "phone"
    positions = {"t": 0, **{f"gyr_{a}": 1 + i for i, a in enumerate("xyz")}}
    positions |= {f"acc_{a}": 4 + i for i, a in enumerate("xyz")} | {
        f"mag_{a}": 7 + i for i, a in enumerate("xyz")
    }
    bare = _write(tmp_path, table, header=False)
    by_position, reference = load_csv(bare, columns=positions, units=units, walk=[])
    np.testing.assert_array_equal(np.asarray(by_position.acc), expected)
    assert reference.columns["acc_x"] == 4
    # A semicolon file in milliseconds with an extra column: the extra comes back in the reference.
    other = table.assign(**{"Time (s)": table["Time (s)"] * 1000.0, "heading": 1.0})
    path = _write(tmp_path, other, name="ms.csv", sep=";")
    recording, reference = load_csv(path, preset="xio_fusion", delimiter=";", time_unit="ms", walk=[])
    np.testing.assert_allclose(np.asarray(recording.acc), expected, rtol=0, atol=1e-12)
    assert list(reference.extra.columns) == ["heading"]


def test_multi_rate_files(xio, table, tmp_path):
    units = {"acc": "g", "gyr": "deg/s", "mag": "uT"}
    acc = table.iloc[:, [0, 4, 5, 6]].set_axis(["ta", "ax", "ay", "az"], axis=1)
    gyr = table.iloc[:, [0, 1, 2, 3]].set_axis(["tg", "gx", "gy", "gz"], axis=1)
    mag = table.iloc[::2, [0, 7, 8, 9]].set_axis(["tm", "mx", "my", "mz"], axis=1)  # half the rate
    # One reading of one stream per row, the other cells empty; each stream has its own time column.
    rows = pd.concat([acc, gyr, mag], ignore_index=True)
    path = _write(tmp_path, rows)
    columns = {"t_acc": "ta", "t_gyr": "tg", "t_mag": "tm"}
    columns |= {f"{s}_{a}": f"{s[0]}{a}" for s in ("acc", "gyr", "mag") for a in "xyz"}
    recording, reference = load_csv(path, columns=columns, units=units, walk=[])
    assert reference.rates_hz["mag"] == pytest.approx(reference.rates_hz["acc"] / 2, rel=0.01)
    n = recording.t.shape[0]  # the half-rate magnetometer may end one row early
    assert n >= xio[0].t.shape[0] - 1
    np.testing.assert_array_equal(np.asarray(recording.acc), np.asarray(xio[0].acc)[:n])
    # Shared time column, the slower stream's cells empty between its readings.
    shared = table.copy()
    shared.iloc[1::2, 7:10] = np.nan
    recording, reference = load_csv(_write(tmp_path, shared, name="shared.csv"), preset="xio_fusion", walk=[])
    assert reference.rates_hz["mag"] == pytest.approx(reference.rates_hz["acc"] / 2, rel=0.01)
    mag, n = np.asarray(recording.mag), recording.t.shape[0]
    assert np.isfinite(mag).all() and np.abs(mag - np.asarray(xio[0].mag)[:n]).max() < 2.0  # µT, interpolated


def test_malformed_files_raise_clear_errors(table, tmp_path):
    def load(frame, **options):
        return load_csv(_write(tmp_path, frame, **options), preset="xio_fusion")

    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_csv(tmp_path / "none.csv", preset="xio_fusion")
    with pytest.raises(
        ValueError, match=r"'Gyroscope Y \(deg/s\)' \(gyr_y\) is not in the header; the file has"
    ):
        load(table.rename(columns={"Gyroscope Y (deg/s)": "gy"}))
    with pytest.raises(
        ValueError, match=r"parses into one column.*it looks ';'-separated: pass delimiter=';'"
    ):
        load(table, sep=";")
    bad = table.astype({"Accelerometer Z (g)": object})
    bad.iloc[4, 6] = "abc"
    with pytest.raises(
        ValueError, match=r"\(acc_z\), data row 5 \(after the header\): 'abc' is not a number"
    ):
        load(bad)
    gap = table.copy()
    gap.iloc[100:160, 1:4] = np.nan  # 0.6 s of empty gyro cells
    with pytest.raises(ValueError, match=r"gyr stream has non-finite readings for 0\.6\d* s from"):
        load(gap)
    with pytest.raises(ValueError, match=r"acc timestamp goes backwards at sample 11.*sort the file"):
        load(pd.concat([table.iloc[:10], table.iloc[[20]], table.iloc[10:]]))
    with pytest.raises(ValueError, match=r"acc timestamp repeats at sample 11"):
        load(pd.concat([table.iloc[:11], table.iloc[10:]]))
    with pytest.raises(ValueError, match=r"the acc stream has 5 samples.*truncated"):
        load(table.iloc[:5])
    with pytest.raises(ValueError, match=r"overlap for 2\.\d+ s, shorter than min_duration_s"):
        load(table.iloc[:250])
    path = _write(tmp_path, table, name="ok.csv")
    with pytest.raises(
        ValueError, match=r"unknown acc unit 'furlong'; expected one of \['g', 'm/s2', 'm/s\^2', 'mg'\]"
    ):
        load_csv(path, preset="xio_fusion", units={"acc": "furlong"})
    with pytest.raises(ValueError, match=r"units must name exactly the units of 'acc', 'gyr' and 'mag'"):
        load_csv(path, columns=XIO_FUSION_COLUMNS, units={"acc": "g"})
    with pytest.raises(ValueError, match=r"unknown preset 'xio'; the presets are \['xio_fusion'\]"):
        load_csv(path, preset="xio")
    with pytest.raises(ValueError, match=r"unknown column name\(s\) \['accel_x'\]"):
        load_csv(path, preset="xio_fusion", columns={"accel_x": "Time (s)"})
    no_time = {k: v for k, v in XIO_FUSION_COLUMNS.items() if k != "t"}
    with pytest.raises(ValueError, match=r"no time column for acc, gyr, mag"):
        load_csv(path, columns=no_time, units={"acc": "g", "gyr": "deg/s", "mag": "uT"})
    with pytest.raises(ValueError, match=r"columns\['t'\] = 12 is not a column position"):
        load_csv(path, preset="xio_fusion", columns={"t": 12})
    with pytest.raises(ValueError, match=r"unknown time unit 'min'"):
        load_csv(path, preset="xio_fusion", time_unit="min")
    ragged = tmp_path / "ragged.csv"
    lines = path.read_text().splitlines()
    ragged.write_text("\n".join([*lines[:5], lines[5] + ",1.0", *lines[6:]]) + "\n")
    with pytest.raises(
        ValueError, match=r"different numbers of fields \(Expected 10 fields in line 6, saw 11\)"
    ):
        load_csv(ragged, preset="xio_fusion")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ValueError, match="the file is empty"):
        load_csv(tmp_path / "empty.csv", preset="xio_fusion")
