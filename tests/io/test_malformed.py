"""Malformed files cut from the vendored samples, loader by loader, and the vendored files themselves.

Every parse failure is a ValueError (FileNotFoundError for a missing file) whose message starts with the
loader, names the file and, where there is one, the line; the losses a loader repairs (binary garbage
lines, a last line cut short) load with one UserWarning per file, the dropped lines in the reference's
``dropped_lines`` and otherwise the same arrays as without those lines; the vendored files load without
any warning. All files are written into ``tmp_path``.
"""

import gzip
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from _paths import DATA

from pdrjax.io import load_broad, load_csv, load_ipin, load_ipol, load_tyrex, load_tyrex_magnetometer

IPIN = DATA / "ipin2023_track3" / "IPIN2023_T3_TrainingTrial01_repetition03.txt.gz"
IPOL = DATA / "ipol_gait_lowback"
WALK = DATA / "tyrex_walk_excerpt" / "android" / "Thibaud_Nexus5_NoDist_Texting"
CALIB = DATA / "tyrex_calib_mag" / "calib_mag_Nexus5_d1"
XIO = DATA / "xio_fusion" / "sensor_data.csv"
BROAD = DATA / "broad_excerpt" / "01_undisturbed_slow_rotation_A.mat"

# Binary garbage: one line with control characters, one with bytes that are not UTF-8 (and no control).
GARBAGE = (b"\x00\x9f\x1b[7\x07\xff\xfe\x80 PK\x03\x04", b"\xc3\x28\xa0\xa1 \xe2\x82")
NO_PHASES = {"calibration": [], "still": [], "walk": []}  # skip phase detection where it is not the point
TYREX = {**NO_PHASES, "mocap": False}


def _lines(path: Path) -> list[bytes]:
    """The file's lines without their line ends (its last line ends with one)."""
    data = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
    assert data.endswith(b"\n")
    return data[:-1].split(b"\n")


def _write(path: Path, lines: list[bytes], end: bytes = b"\n") -> Path:
    path.write_bytes(b"\n".join(lines) + (end if lines else b""))
    return path


def _cut_last(lines: list[bytes], keep: int) -> list[bytes]:
    """The lines with the last one cut to its first ``keep`` bytes (mid-number), written without a final
    newline: a file copied while its logger was writing."""
    return [*lines[:-1], lines[-1][:keep]]


def _insert_garbage(lines: list[bytes], at: tuple[int, int]) -> tuple[list[bytes], tuple[int, int]]:
    """``lines`` with the two GARBAGE lines inserted before 0-based lines ``at``; their 1-based numbers."""
    out = list(lines)
    out.insert(at[1], GARBAGE[1])
    out.insert(at[0], GARBAGE[0])
    return out, (at[0] + 1, at[1] + 2)


def _ipin_refuses(tmp_path: Path, lines: list[bytes], match: str, **options) -> None:
    """``lines`` written as an IPIN log are refused with an error matching ``match``."""
    with pytest.raises(ValueError, match=match):
        load_ipin(_write(tmp_path / "log.txt", lines), **options)


def _field(line: bytes, sep: bytes, index: int, value: bytes) -> bytes:
    fields = line.split(sep)
    fields[index] = value
    return sep.join(fields)


def _assert_same(a, b):
    for name in ("t", "acc", "gyr", "mag", "calibration", "still", "walk"):
        np.testing.assert_array_equal(
            np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name
        )


def _assert_valid(recording, n: int):
    assert recording.t.shape == (n,)
    for name in ("acc", "gyr", "mag"):
        assert np.isfinite(np.asarray(getattr(recording, name))).all(), name


@pytest.fixture(scope="module")
def ipin_lines():
    return _lines(IPIN)


@pytest.fixture(scope="module")
def ipol_lines():
    return _lines(IPOL / "13-5_lb.txt")


@pytest.fixture(scope="module")
def xio_lines():
    return _lines(XIO)


def _ipol(tmp_path: Path, lines: list[bytes], meta: bytes | None = None, end: bytes = b"\n") -> Path:
    _write(tmp_path / "13-5.json", [meta if meta is not None else (IPOL / "13-5.json").read_bytes()], b"")
    return _write(tmp_path / "13-5_lb.txt", lines, end)


def _tyrex(tmp_path: Path, source: Path = WALK) -> Path:
    folder = tmp_path / "android" / source.name
    shutil.copytree(source, folder)
    return folder


# ------------------------------------------------------------------------------------- vendored files


VENDORED = [
    pytest.param(lambda: load_ipin(IPIN), id="ipin-trial01"),
    pytest.param(
        lambda: load_ipin(DATA / "ipin2023_track3" / "IPIN2023_T3_TrainingTrial03_repetition01.txt.gz"),
        id="ipin-trial03",
    ),
    *(
        pytest.param(lambda n=n: load_ipol(IPOL / f"{n}_lb.txt"), id=f"ipol-{n}")
        for n in ("1-1", "11-1", "13-5")
    ),
    pytest.param(lambda: load_tyrex(WALK), id="tyrex-walk"),
    *(
        pytest.param(lambda d=d: load_tyrex_magnetometer(DATA / "tyrex_calib_mag" / d), id=f"tyrex-{d}")
        for d in ("calib_mag_Nexus5_d1", "calib_mag_Nexus5_d3", "calib_mag_Nexus5_d4")
    ),
    pytest.param(lambda: load_csv(XIO, preset="xio_fusion"), id="xio-fusion"),
    pytest.param(lambda: load_broad(BROAD), id="broad"),
]


@pytest.mark.parametrize("load", VENDORED)
def test_vendored_files_load_without_any_warning(load):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        loaded = load()
    reference = loaded[1]
    assert getattr(reference, "dropped_lines", {}) == {}


# --------------------------------------------------------------------------------------------- IPIN


def test_ipin_malformed_files(tmp_path, ipin_lines):
    header = sum(line.startswith(b"%") for line in ipin_lines)
    acce = [i for i, line in enumerate(ipin_lines) if line.startswith(b"ACCE")]
    data = b"\n".join(ipin_lines) + b"\n"

    cut = tmp_path / "log.txt.gz"
    cut.write_bytes(gzip.compress(data)[: len(gzip.compress(data)) // 2])
    with pytest.raises(
        ValueError,
        match=r"^load_ipin: log\.txt\.gz: the gzip data stops before its end marker: the file is truncated "
        r"\(after line \d+;",
    ):
        load_ipin(cut)
    corrupt = bytearray(gzip.compress(data))
    corrupt[len(corrupt) // 2 : len(corrupt) // 2 + 64] = bytes(64)
    cut.write_bytes(bytes(corrupt))
    with pytest.raises(ValueError, match=r"^load_ipin: log\.txt\.gz: the gzip data is corrupt"):
        load_ipin(cut)

    tabs = [line if line.startswith(b"%") else line.replace(b";", b"\t") for line in ipin_lines]
    _ipin_refuses(
        tmp_path,
        tabs,
        rf"^load_ipin: log\.txt, line {header + 1}: expected 5 ';'-separated numbers after 'AHRS;' "
        r"\(AppTs;SensorTs;pitch;roll;yaw\), got 0: .*wrong delimiter",
    )

    garbled = list(ipin_lines)
    garbled[acce[1000]] = _field(garbled[acce[1000]], b";", 3, b"nan456.0")
    _ipin_refuses(
        tmp_path,
        garbled,
        rf"^load_ipin: log\.txt, line {acce[1000] + 1}, column 4: 'nan456\.0' is not a number; expected 5 "
        r"';'-separated numbers after 'ACCE;'",
    )

    # A line cut short anywhere but at the end is an error, not a silent loss.
    middle = list(ipin_lines)
    middle[acce[1000]] = middle[acce[1000]][:25]
    _ipin_refuses(
        tmp_path,
        middle,
        rf"^load_ipin: log\.txt, line {acce[1000] + 1}: expected 5 .*got 3: .ACCE;20\.0127;5070\.9591;-6.",
    )

    nan = list(ipin_lines)
    for i in acce[3000:3050]:  # 1 s of NaN accelerometer readings
        nan[i] = b";".join([*nan[i].split(b";")[:3], b"NaN", b"NaN", b"NaN", b"3"])
    _ipin_refuses(
        tmp_path,
        nan,
        r"^load_ipin: log\.txt: the acc stream has non-finite readings for 1\.0\d\d s from \d+\.\d+ s, "
        r"longer than max_gap_s=0\.25",
    )

    _ipin_refuses(tmp_path, [], r"^load_ipin: log\.txt: the file is empty$")
    _ipin_refuses(tmp_path, ipin_lines[:header], r"^load_ipin: log\.txt: no ACCE, GYRO, MAGN lines")
    short = ipin_lines[: header + 600]  # 3 s of the four streams at 50 Hz
    with pytest.raises(
        ValueError,
        match=r"^load_ipin: log\.txt: the streams overlap for 2\.\d\d s, shorter than min_duration_s=5\.0",
    ):
        load_ipin(_write(tmp_path / "log.txt", short), walk=(1.0, 2.0))


def test_ipin_short_nan_runs_are_filled(tmp_path, ipin_lines):
    acce = [i for i, line in enumerate(ipin_lines) if line.startswith(b"ACCE")]
    nan = list(ipin_lines)
    for i in acce[3000:3005]:  # 0.1 s
        nan[i] = b";".join([*nan[i].split(b";")[:3], b"NaN", b"NaN", b"NaN", b"3"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        recording, reference = load_ipin(_write(tmp_path / "log.txt", nan))
    _assert_valid(recording, load_ipin(IPIN)[0].t.shape[0])
    assert reference.dropped_lines == {}


def test_ipin_drops_garbage_lines_and_a_cut_last_line_with_a_warning(tmp_path, ipin_lines):
    clean, _ = load_ipin(IPIN)
    lines, numbers = _insert_garbage(ipin_lines, (3000, 9000))
    lines.insert(20000, b"just some text")  # no record of any type
    numbers = (numbers[0], numbers[1], 20001)
    with pytest.warns(
        UserWarning,
        match=rf"^load_ipin: log\.txt: dropped 3 unreadable lines \(the first at line {numbers[0]}\): 2 lines "
        r"not text \(binary garbage\); 1 line not an IPIN record",
    ) as record:
        recording, reference = load_ipin(_write(tmp_path / "log.txt", lines))
    assert len(record) == 1
    assert reference.dropped_lines == {"log.txt": numbers}
    _assert_same(recording, clean)  # nothing was read from them, nothing else was lost

    cut = _cut_last(ipin_lines, keep=25)  # 'ACCE;201.1386;5252.0854;-'
    with pytest.warns(
        UserWarning,
        match=rf"^load_ipin: log\.txt: dropped 1 unreadable line \(line {len(ipin_lines)}\): cut short",
    ):
        recording, reference = load_ipin(_write(tmp_path / "log.txt", cut, end=b""))
    assert reference.dropped_lines == {"log.txt": (len(ipin_lines),)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        without, _ = load_ipin(_write(tmp_path / "without.txt", ipin_lines[:-1]))
    _assert_same(recording, without)
    _assert_valid(recording, without.t.shape[0])


# --------------------------------------------------------------------------------------------- IPOL


def _replace_line(index: int, change):
    return lambda lines: [*lines[:index], change(lines[index]), *lines[index + 1 :]]


def _nan_rows(rows: range):
    return lambda lines: [_field(x, b"\t", 2, b"nan") if i in rows else x for i, x in enumerate(lines)]


META = (IPOL / "13-5.json").read_bytes()
# Per case (its id says what is wrong): the vendored lines of 13-5_lb.txt -> the file's, its labels (None:
# the vendored 13-5.json), the message: whole from '^', else what follows 'load_ipol: <path>'.
IPOL_CASES = [
    pytest.param(
        _replace_line(971, lambda x: b"\t".join(x.split(b"\t")[:6])), None,
        r", line 972: the lines have different numbers of values \(Expected 10 fields in line 972, saw 6\); "
        r"expected 10 tab-separated columns: PacketCounter",
        id="short line",
    ),
    pytest.param(
        _replace_line(500, lambda x: _field(x, b"\t", 3, b"nan456.0")), None,
        r", line 501, column 4: 'nan456\.0' is not a number; expected 10 tab-separated columns",
        id="garbage number",
    ),
    pytest.param(
        lambda lines: [*lines[:2], *(x.replace(b"\t", b";") for x in lines[2:])], None,
        r" has 1 column\(s\), expected 10 tab-separated columns: .*; line 3 reads '1\.0;9\.731232;.*wrong delimiter",
        id="semicolons",
    ),
    pytest.param(
        _nan_rows(range(500, 620)), None,
        r": the sensor stream has non-finite readings for 1\.210 s from 4\.980 s, longer than max_gap_s=1\.0",
        id="nan run",
    ),
    pytest.param(lambda lines: [], None, r": the file is empty$", id="empty"),
    pytest.param(lambda lines: lines[:2], None, r": no readings after the two header lines", id="header only"),
    pytest.param(
        lambda lines: lines[:22], None,
        r": the recording \(20 samples\) lasts 0\.19 s, shorter than min_duration_s=5\.0 \(is the file truncated\?\)",
        id="too short",
    ),
    pytest.param(
        lambda lines: lines, META[:100],
        r"^load_ipol: 13-5\.json \(the labels of 13-5_lb\.txt\), line 1, column 101: not valid JSON \(Expecting "
        r"value\); expected an object with TrialBoundaries",
        id="broken labels",
    ),
    pytest.param(
        lambda lines: lines, META.replace(b'"TrialBoundaries"', b'"Trial_Boundaries"'),
        r"^load_ipol: 13-5\.json \(the labels of 13-5_lb\.txt\): no TrialBoundaries; an IPOL label file is",
        id="labels without a key",
    ),
    pytest.param(
        lambda lines: lines, META.replace(b'"LeftFootEvents": [[727', b'"LeftFootEvents": [[727, 1'),
        r"^load_ipol: 13-5\.json \(the labels of 13-5_lb\.txt\): LeftFootEvents is .*, expected \[heel strike, "
        r"toe off\] pairs",
        id="labels with a bad value",
    ),
    pytest.param(
        lambda lines: lines, b"\xff\xfe{}",
        r"^load_ipol: 13-5\.json \(the labels of 13-5_lb\.txt\): not UTF-8 text",
        id="labels not UTF-8",
    ),
]  # fmt: skip


@pytest.mark.parametrize(("change", "meta", "message"), IPOL_CASES)
def test_ipol_malformed_files(tmp_path, ipol_lines, change, meta, message):
    path = _ipol(tmp_path, change(ipol_lines), meta)
    pattern = message if message.startswith("^") else rf"^load_ipol: {re.escape(str(path))}{message}"
    with pytest.raises(ValueError, match=pattern):
        load_ipol(path)


def test_ipol_missing_labels_and_short_nan_runs(tmp_path, ipol_lines):
    (tmp_path / "13-5_lb.txt").write_bytes((IPOL / "13-5_lb.txt").read_bytes())
    with pytest.raises(
        FileNotFoundError, match=r"^load_ipol: the labels 13-5\.json are missing beside .*13-5_lb"
    ):
        load_ipol(tmp_path / "13-5_lb.txt")
    nan = list(ipol_lines)
    for i in range(500, 505):  # 5 packets, 0.05 s: filled like dropped ones
        nan[i] = _field(nan[i], b"\t", 2, b"nan")
    clean, _ = load_ipol(IPOL / "13-5_lb.txt")
    recording, reference = load_ipol(_ipol(tmp_path, nan))
    _assert_valid(recording, clean.t.shape[0])
    np.testing.assert_array_equal(np.flatnonzero(reference.interpolated), np.arange(498, 503))


def test_ipol_drops_garbage_lines_and_a_cut_last_line_with_a_warning(tmp_path, ipol_lines):
    clean, clean_reference = load_ipol(IPOL / "13-5_lb.txt")
    lines, numbers = _insert_garbage(ipol_lines, (1000, 2000))
    with pytest.warns(
        UserWarning,
        match=rf"13-5_lb\.txt: dropped 2 unreadable lines \(the first at line {numbers[0]}\): 2 lines not text",
    ):
        recording, reference = load_ipol(_ipol(tmp_path, lines))
    assert reference.dropped_lines == {"13-5_lb.txt": numbers}
    _assert_same(recording, clean)
    np.testing.assert_array_equal(reference.heel_strikes_s, clean_reference.heel_strikes_s)

    with pytest.warns(
        UserWarning,
        match=rf"^load_ipol: .*13-5_lb\.txt: dropped 1 unreadable line \(line {len(ipol_lines)}\)",
    ):
        recording, reference = load_ipol(_ipol(tmp_path, _cut_last(ipol_lines, keep=20), end=b""))
    assert reference.dropped_lines == {"13-5_lb.txt": (len(ipol_lines),)}
    _assert_valid(recording, clean.t.shape[0] - 1)
    _assert_same(recording, load_ipol(_ipol(tmp_path, ipol_lines[:-1]))[0])


# -------------------------------------------------------------------------------------------- Tyrex


def _edit(folder: Path, name: str, change) -> None:
    _write(folder / name, change(_lines(folder / name)))


def test_tyrex_malformed_files(tmp_path):
    folder = _tyrex(tmp_path)
    gyro = _lines(folder / "gyroscope.txt")
    where = r"^load_tyrex: Thibaud_Nexus5_NoDist_Texting: gyroscope\.txt"

    _edit(folder, "gyroscope.txt", lambda _: [*gyro[:10], _field(gyro[10], b" ", 2, b"nan456.0"), *gyro[11:]])
    with pytest.raises(
        ValueError,
        match=rf"{where}, line 11, column 3: 'nan456\.0' is not a number; expected 7 space-separated",
    ):
        load_tyrex(folder, **TYREX)
    _edit(folder, "gyroscope.txt", lambda _: [*gyro[:50], b" ".join(gyro[50].split()[:3]), *gyro[51:]])
    with pytest.raises(
        ValueError, match=rf"{where}, line 51: the lines have different numbers of values \(Expected 7 fields"
    ):
        load_tyrex(folder, **TYREX)
    _edit(folder, "gyroscope.txt", lambda _: [x.replace(b" ", b";") for x in gyro])
    with pytest.raises(
        ValueError,
        match=rf"{where} has 1 column\(s\), expected 7 space-separated columns: .*line 1 reads '0\.566",
    ):
        load_tyrex(folder, **TYREX)
    _edit(
        folder,
        "gyroscope.txt",
        lambda _: [x if i != 300 else b"\t".join(x.split()) for i, x in enumerate(gyro)],
    )
    load_tyrex(folder, **TYREX)  # tabs are whitespace too: the format is whitespace-separated
    _edit(folder, "gyroscope.txt", lambda _: gyro[:300])
    with pytest.raises(
        ValueError,
        match=r"^load_tyrex: Thibaud_Nexus5_NoDist_Texting: the streams overlap for 1\.\d\d s, shorter than "
        r"min_duration_s=5\.0",
    ):
        load_tyrex(folder, **TYREX)
    (folder / "gyroscope.txt").write_text("\n\n")
    with pytest.raises(ValueError, match=rf"{where} is empty \(expected 7 columns"):
        load_tyrex(folder, **TYREX)
    (folder / "gyroscope.txt").write_bytes(GARBAGE[0] + b"\n" + GARBAGE[0])
    with pytest.raises(ValueError, match=rf"{where}: not a text file"):
        load_tyrex(folder, **TYREX)
    (folder / "gyroscope.txt").unlink()
    with pytest.raises(FileNotFoundError, match=rf"{where} is missing in "):
        load_tyrex(folder, **TYREX)


def test_tyrex_drops_garbage_lines_and_cut_last_lines_with_a_warning(tmp_path):
    clean, _ = load_tyrex(WALK, **TYREX)
    folder = _tyrex(tmp_path)
    lines, numbers = _insert_garbage(_lines(folder / "gyroscope.txt"), (1, 2000))
    _write(folder / "gyroscope.txt", lines)
    accelerometer = _lines(folder / "accelerometer.txt")
    _write(folder / "accelerometer.txt", _cut_last(accelerometer, keep=30), end=b"")
    with pytest.warns(UserWarning) as record:
        recording, reference = load_tyrex(folder, **TYREX)
    messages = sorted(str(w.message) for w in record)
    assert len(messages) == 2
    assert re.match(
        rf"load_tyrex: Thibaud_Nexus5_NoDist_Texting: accelerometer\.txt: dropped 1 unreadable line \(line "
        rf"{len(accelerometer)}\): cut short",
        messages[0],
    )
    assert re.match(
        rf"load_tyrex: Thibaud_Nexus5_NoDist_Texting: gyroscope\.txt: dropped 2 unreadable lines \(the first at "
        rf"line {numbers[0]}\): 2 lines not text \(binary garbage\); the reference's dropped_lines lists them",
        messages[1],
    )
    assert reference.dropped_lines == {"accelerometer.txt": (len(accelerometer),), "gyroscope.txt": numbers}
    _assert_same(
        recording, clean
    )  # the accelerometer outlasts the gyro: its last reading is not on the clock
    _assert_valid(recording, clean.t.shape[0])


def test_tyrex_magnetometer_malformed_files(tmp_path):
    folder = _tyrex(tmp_path, CALIB)
    lines = _lines(folder / "magnetometer.txt")
    clean = load_tyrex_magnetometer(CALIB)

    _write(folder / "magnetometer.txt", _cut_last(lines, keep=25), end=b"")
    with pytest.warns(
        UserWarning,
        match=rf"^load_tyrex_magnetometer: calib_mag_Nexus5_d1: magnetometer\.txt: dropped 1 unreadable line "
        rf"\(line {len(lines)}\): cut short \(the last line of a truncated file\)$",
    ):
        cut = load_tyrex_magnetometer(folder)
    for got, expected in zip(cut, clean, strict=True):
        np.testing.assert_array_equal(got, expected[:-1])  # all but the cut reading

    garbled, numbers = _insert_garbage(lines, (10, 20))
    _write(folder / "magnetometer.txt", garbled)
    with pytest.warns(UserWarning, match=rf"dropped 2 unreadable lines \(the first at line {numbers[0]}\)"):
        for got, expected in zip(load_tyrex_magnetometer(folder), clean, strict=True):
            np.testing.assert_array_equal(got, expected)

    _write(folder / "magnetometer.txt", lines[:20])
    with pytest.raises(
        ValueError,
        match=r"^load_tyrex_magnetometer: calib_mag_Nexus5_d1: the magnetometer stream lasts 0\.38 s, shorter "
        r"than min_duration_s=5\.0",
    ):
        load_tyrex_magnetometer(folder)
    _write(folder / "magnetometer.txt", [*lines[:5], _field(lines[5], b" ", 1, b"nan456.0"), *lines[6:]])
    with pytest.raises(
        ValueError,
        match=r"^load_tyrex_magnetometer: calib_mag_Nexus5_d1: magnetometer\.txt, line 6, column 2: 'nan456\.0'",
    ):
        load_tyrex_magnetometer(folder)


# ---------------------------------------------------------------------------------------------- CSV


# Per case (its id says what is wrong): the vendored lines -> those of data.csv, the message.
CSV_CASES = [
    pytest.param(
        lambda lines: [*lines[:300], b",".join(lines[300].split(b",")[:6]), *lines[301:]],
        r"^load_csv: data\.csv, line 301: 6 field\(s\) where the header has 10; expected 10 ','-separated fields on "
        r"every line, got '8\.998235703,",
        id="short line",
    ),
    pytest.param(
        lambda lines: [*lines[:300], _field(lines[300], b",", 4, b"nan456.0"), *lines[301:]],
        r"^load_csv: data\.csv, line 301: column 'Accelerometer X \(g\)' \(acc_x\), data row 300 \(after the "
        r"header\): 'nan456\.0' is not a number",
        id="garbage number",
    ),
    pytest.param(
        lambda lines: [lines[0], *(x.replace(b",", b";") for x in lines[1:])],
        r"^load_csv: data\.csv, line 2: 1 field\(s\) where the header has 10;.*wrong delimiter",
        id="data rows with semicolons",
    ),
    pytest.param(
        lambda lines: [x.replace(b",", b"\t") for x in lines],
        r"^load_csv: data\.csv: with delimiter ',' the file parses into one column .*it looks '\\t'-separated: "
        r"pass delimiter='\\t'",
        id="tabs throughout",
    ),
    pytest.param(
        lambda lines: lines[:1],
        r"^load_csv: data\.csv: the file holds no data rows, only its header \(line 1\)",
        id="header only",
    ),
    pytest.param(lambda lines: [], r"^load_csv: data\.csv: the file is empty$", id="empty"),
    pytest.param(
        lambda lines: lines[:250],
        r"^load_csv: data\.csv: the streams overlap for 2\.\d\d s, shorter than min_duration_s=5\.0",
        id="too short",
    ),
    pytest.param(lambda lines: [GARBAGE[0]] * 3, r"^load_csv: data\.csv: not a text file", id="only garbage"),
]


@pytest.mark.parametrize(("change", "message"), CSV_CASES)
def test_csv_malformed_files(tmp_path, xio_lines, change, message):
    with pytest.raises(ValueError, match=message):
        load_csv(_write(tmp_path / "data.csv", change(xio_lines)), preset="xio_fusion")


def test_csv_compressed_files(tmp_path, xio_lines):
    clean, _ = load_csv(XIO, preset="xio_fusion")
    data = b"\n".join(xio_lines) + b"\n"
    (tmp_path / "data.csv.gz").write_bytes(gzip.compress(data))
    _assert_same(load_csv(tmp_path / "data.csv.gz", preset="xio_fusion")[0], clean)
    (tmp_path / "data.csv.gz").write_bytes(gzip.compress(data)[:-100])
    with pytest.raises(
        ValueError, match=r"^load_csv: data\.csv\.gz: the gzip data stops before its end marker"
    ):
        load_csv(tmp_path / "data.csv.gz", preset="xio_fusion")


def test_csv_drops_garbage_lines_and_a_cut_last_line_with_a_warning(tmp_path, xio_lines):
    clean, _ = load_csv(XIO, preset="xio_fusion")
    lines, numbers = _insert_garbage(xio_lines, (300, 600))
    with pytest.warns(
        UserWarning,
        match=rf"^load_csv: data\.csv: dropped 2 unreadable lines \(the first at line {numbers[0]}\): 2 lines not "
        r"text \(binary garbage\); the reference's dropped_lines lists them$",
    ):
        recording, reference = load_csv(_write(tmp_path / "data.csv", lines), preset="xio_fusion")
    assert reference.dropped_lines == {"data.csv": numbers}
    _assert_same(recording, clean)

    with pytest.warns(
        UserWarning,
        match=rf"^load_csv: data\.csv: dropped 1 unreadable line \(line {len(xio_lines)}\): cut short",
    ):
        recording, reference = load_csv(
            _write(tmp_path / "data.csv", _cut_last(xio_lines, keep=30), end=b""), preset="xio_fusion"
        )
    assert reference.dropped_lines == {"data.csv": (len(xio_lines),)}
    assert reference.extra.shape[0] == len(xio_lines) - 2  # the header and the cut line are no data rows
    without, _ = load_csv(_write(tmp_path / "without.csv", xio_lines[:-1]), preset="xio_fusion")
    _assert_same(recording, without)
    _assert_valid(recording, clean.t.shape[0] - 1)


# -------------------------------------------------------------------------------------------- BROAD


def test_broad_malformed_files(tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    raw = {k: v for k, v in scipy_io.loadmat(BROAD, simplify_cells=True).items() if not k.startswith("__")}
    path = tmp_path / "trial.mat"

    path.write_bytes(b"")
    with pytest.raises(ValueError, match=r"^load_broad: trial\.mat: trial\.mat is empty \(0 bytes\)"):
        load_broad(path)
    path.write_bytes(bytes(range(256)) * 20)
    with pytest.raises(
        ValueError, match=r"^load_broad: trial\.mat: trial\.mat could not be read as a MATLAB"
    ):
        load_broad(path)
    empty = {**raw, **{k: np.zeros((0, raw[k].shape[1])) for k in ("imu_acc", "imu_gyr", "imu_mag")}}
    scipy_io.savemat(path, empty)
    with pytest.raises(
        ValueError, match=r"^load_broad: trial\.mat: imu_acc is empty; the trial holds no samples"
    ):
        load_broad(path)
    gyr = raw["imu_gyr"].copy()
    gyr[1000:1005] = np.nan  # 17 ms: filled
    scipy_io.savemat(path, {**raw, "imu_gyr": gyr})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        recording, _ = load_broad(path)
    _assert_valid(recording, 4000)
