"""PDR pipeline (in progress, issue 5): filtering and step detection so far."""

from pdrjax.pdr.filtering import butter2_lowpass as butter2_lowpass
from pdrjax.pdr.filtering import filtfilt as filtfilt
from pdrjax.pdr.steps import Steps as Steps
from pdrjax.pdr.steps import detect_steps as detect_steps

__all__ = ["Steps", "butter2_lowpass", "detect_steps", "filtfilt"]
