"""The `Estimator` protocol of pdrjax.evaluate: every estimator on the vendored Tyrex excerpt (the ``tyrex``
fixture) and the phone's AHRS heading on a vendored IPIN log; the package's place in the layering."""

import subprocess
import sys

import numpy as np
import pytest
from _paths import DATA

from pdrjax.evaluate import (
    PDRJAX_ESTIMATORS,
    REFERENCE_ESTIMATORS,
    Estimate,
    Estimator,
    FusionAhrs,
    GyroIntegration,
    PhoneOrientation,
    WalkContext,
    evaluate_walk,
)
from pdrjax.evaluate.tyrex import calibrate
from pdrjax.io import load_ipin

ALL = (*REFERENCE_ESTIMATORS, *PDRJAX_ESTIMATORS)


@pytest.fixture(scope="module")
def context(tyrex):
    mag, ellipsoid, sphere = calibrate(tyrex.calibs[0])
    return WalkContext("calib_mag_Nexus5_d1", mag, ellipsoid, sphere, tyrex.alignment)


def test_the_estimators_implement_the_protocol():
    assert all(isinstance(estimator, Estimator) for estimator in ALL)
    assert [e.name for e in ALL] == [
        "rv",
        "fus_ell",
        "fus_rej",
        "gyro",
        "pdrjax_robust",
        "pdrjax_no_detection",
        "pdrjax_rts",
        "pdrjax_rts_no_detection",
    ]
    assert not isinstance(np.zeros, Estimator)  # a plain function has no name


@pytest.mark.parametrize("estimator", ALL, ids=lambda e: e.name)
def test_each_estimator_gives_finite_headings_on_the_excerpt(estimator, tyrex, context):
    if isinstance(estimator, FusionAhrs):
        pytest.importorskip("imufusion")
    estimate = estimator(tyrex.recording, tyrex.reference, context)
    assert isinstance(estimate, Estimate)
    n = estimate.t_s.shape[0]
    assert n > 1000 and estimate.heading_rad.shape == (n,) and estimate.quat.shape == (n, 4)
    assert np.all(np.diff(estimate.t_s) > 0)
    assert np.isfinite(estimate.heading_rad).all() and np.isfinite(estimate.quat).all()
    np.testing.assert_allclose(np.linalg.norm(estimate.quat, axis=1), 1.0, atol=1e-6)
    # Times on the recording's clock, inside its span.
    t = np.asarray(tyrex.recording.t)
    assert t[0] - 0.1 <= estimate.t_s[0] and estimate.t_s[-1] <= t[-1] + 0.1


def test_estimators_say_what_they_need(tyrex, monkeypatch):
    with pytest.raises(ValueError, match="needs a WalkContext with alignment"):
        GyroIntegration()(tyrex.recording, tyrex.reference)
    with pytest.raises(ValueError, match="needs a WalkContext with ellipsoid"):
        FusionAhrs()(tyrex.recording, tyrex.reference, WalkContext())
    with pytest.raises(ValueError, match="magnetometer must be one of"):
        FusionAhrs(magnetometer="raw")
    with pytest.raises(TypeError, match="TyrexReference or IpinReference"):
        PhoneOrientation()(tyrex.recording, None)
    # imufusion is optional: imported only when Fusion runs, with the extra to install named.
    monkeypatch.setitem(sys.modules, "imufusion", None)
    with pytest.raises(ImportError, match=r"pdrjax\[eval\]"):
        FusionAhrs(magnetometer="none")(tyrex.recording, tyrex.reference)
    with pytest.raises(ValueError, match="names must be distinct"):
        evaluate_walk(tyrex.walk, tyrex.calibs, [GyroIntegration(), GyroIntegration()])


def test_phone_orientation_of_an_ipin_log_is_its_ahrs_heading():
    log = DATA / "ipin2023_track3" / "IPIN2023_T3_TrainingTrial03_repetition01.txt.gz"
    recording, reference = load_ipin(log)
    estimate = PhoneOrientation("phone_ahrs")(recording, reference)
    assert estimate.quat is None  # a heading only: drive_with_heading takes it, score_heading cannot
    np.testing.assert_array_equal(estimate.heading_rad, reference.ahrs_heading_rad)
    np.testing.assert_array_equal(estimate.t_s, reference.ahrs_t_s)


def test_core_packages_do_not_import_evaluate():
    code = (
        "import sys, pdrjax.io, pdrjax.pdr, pdrjax.sim, pdrjax.magnetics, pdrjax.filters, pdrjax.types; "
        "assert 'pdrjax.evaluate' not in sys.modules, sorted(m for m in sys.modules if 'evaluate' in m)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
