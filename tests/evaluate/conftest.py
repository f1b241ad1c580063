"""The vendored 15 s Tyrex excerpt, loaded and aligned with its capture once per test session."""

from types import SimpleNamespace

import pytest
from _paths import DATA

from pdrjax.evaluate import align_tyrex
from pdrjax.io import load_tyrex


@pytest.fixture(scope="session")
def tyrex():
    """``walk`` and ``calibs`` (folders), the walk's ``recording``, ``reference`` and capture ``alignment``."""
    walk = DATA / "tyrex_walk_excerpt" / "android" / "Thibaud_Nexus5_NoDist_Texting"
    recording, reference = load_tyrex(walk, mocap=True, calibration=[], still=[], walk=[])
    return SimpleNamespace(
        walk=walk,
        calibs=sorted((DATA / "tyrex_calib_mag").glob("calib_mag_*")),
        recording=recording,
        reference=reference,
        alignment=align_tyrex(recording, reference),
    )
