"""PDR pipeline (paper §2): steps, step length, attitude and heading, fusion, dead reckoning, schemes.

In progress (issue 5): the hard pipeline and the three schemes work; the smooth relaxation for fitting,
the gravity-aided tilt correction and the remaining metrics are still to come.
"""

from pdrjax.pdr.filtering import butter2_lowpass as butter2_lowpass
from pdrjax.pdr.filtering import filtfilt as filtfilt
from pdrjax.pdr.fusion import fuse_heading as fuse_heading
from pdrjax.pdr.heading import gyro_attitude as gyro_attitude
from pdrjax.pdr.heading import magnetic_heading as magnetic_heading
from pdrjax.pdr.heading import tilt_from_gravity as tilt_from_gravity
from pdrjax.pdr.pipeline import SCHEMES as SCHEMES
from pdrjax.pdr.pipeline import PdrParams as PdrParams
from pdrjax.pdr.pipeline import PdrResult as PdrResult
from pdrjax.pdr.pipeline import run as run
from pdrjax.pdr.step_length import step_lengths as step_lengths
from pdrjax.pdr.steps import Steps as Steps
from pdrjax.pdr.steps import detect_steps as detect_steps
from pdrjax.pdr.trajectory import closed_loop_error_percent as closed_loop_error_percent
from pdrjax.pdr.trajectory import dead_reckon as dead_reckon

__all__ = [
    "SCHEMES",
    "PdrParams",
    "PdrResult",
    "Steps",
    "butter2_lowpass",
    "closed_loop_error_percent",
    "dead_reckon",
    "detect_steps",
    "filtfilt",
    "fuse_heading",
    "gyro_attitude",
    "magnetic_heading",
    "run",
    "step_lengths",
    "tilt_from_gravity",
]
