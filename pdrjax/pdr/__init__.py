"""PDR pipeline (paper §2): steps, step length, attitude and heading, fusion, dead reckoning, schemes.

`run` is the exact pipeline (evaluate with it), `run_smooth` its relaxed form (fit with it); both take
one `PdrParams` tree of stage Modules: `StepDetection`, a `StepLength` (`Power`, `Kim`, `Constant`), a
`HeadingFusion` (`Eq33`, `Robust`), `pdrjax.magnetics.ResidualBiasFilter` and `Alignment` (with a
`GyroBiasSource`: `StillPhaseMean`, `FactoryCalibrated`, `StillPhaseVectors`). Beyond the paper: `detect_disturbance`
(per-sample magnetic disturbance tests with reasons) and `robust_heading` / `heading_filter` (a heading
that survives them), in the pipeline as ``PdrParams(fusion=Robust())``; `WalkingDirection` (the heading of
a hand-held phone that changes pose, from the steps' acceleration axes, `step_axes`). Presets: `PRESETS` (``paper``,
``phone`` = `phone_params`); ``Recording.pdr_preset`` picks the one a call without parameters uses
(`preset_params`).
"""

from pdrjax.magnetics import ResidualBiasFilter as ResidualBiasFilter
from pdrjax.pdr.disturbance import REASONS as REASONS
from pdrjax.pdr.disturbance import Disturbance as Disturbance
from pdrjax.pdr.disturbance import DisturbanceTests as DisturbanceTests
from pdrjax.pdr.disturbance import detect_disturbance as detect_disturbance
from pdrjax.pdr.filtering import butter2_lowpass as butter2_lowpass
from pdrjax.pdr.filtering import filtfilt as filtfilt
from pdrjax.pdr.fusion import Eq33 as Eq33
from pdrjax.pdr.fusion import GyroOnly as GyroOnly
from pdrjax.pdr.fusion import HeadingFusion as HeadingFusion
from pdrjax.pdr.fusion import MagOnly as MagOnly
from pdrjax.pdr.fusion import fuse_at_steps as fuse_at_steps
from pdrjax.pdr.heading import GYRO_BIAS_SOURCES as GYRO_BIAS_SOURCES
from pdrjax.pdr.heading import Alignment as Alignment
from pdrjax.pdr.heading import FactoryCalibrated as FactoryCalibrated
from pdrjax.pdr.heading import GyroBiasSource as GyroBiasSource
from pdrjax.pdr.heading import StillPhaseMean as StillPhaseMean
from pdrjax.pdr.heading import StillPhaseVectors as StillPhaseVectors
from pdrjax.pdr.heading import gyro_attitude as gyro_attitude
from pdrjax.pdr.heading import magnetic_heading as magnetic_heading
from pdrjax.pdr.heading import tilt_from_gravity as tilt_from_gravity
from pdrjax.pdr.pipeline import FUSIONS as FUSIONS
from pdrjax.pdr.pipeline import PAPER_SCHEMES as PAPER_SCHEMES
from pdrjax.pdr.pipeline import PRESETS as PRESETS
from pdrjax.pdr.pipeline import SCHEMES as SCHEMES
from pdrjax.pdr.pipeline import Calibration as Calibration
from pdrjax.pdr.pipeline import PdrParams as PdrParams
from pdrjax.pdr.pipeline import PdrResult as PdrResult
from pdrjax.pdr.pipeline import SmoothPdrResult as SmoothPdrResult
from pdrjax.pdr.pipeline import calibration_samples as calibration_samples
from pdrjax.pdr.pipeline import fit_calibration as fit_calibration
from pdrjax.pdr.pipeline import phone_params as phone_params
from pdrjax.pdr.pipeline import preset_params as preset_params
from pdrjax.pdr.pipeline import run as run
from pdrjax.pdr.pipeline import run_schemes as run_schemes
from pdrjax.pdr.pipeline import run_smooth as run_smooth
from pdrjax.pdr.robust_heading import HeadingFilterParams as HeadingFilterParams
from pdrjax.pdr.robust_heading import HeadingTrack as HeadingTrack
from pdrjax.pdr.robust_heading import Robust as Robust
from pdrjax.pdr.robust_heading import RobustHeading as RobustHeading
from pdrjax.pdr.robust_heading import heading_filter as heading_filter
from pdrjax.pdr.robust_heading import no_detection as no_detection
from pdrjax.pdr.robust_heading import robust_heading as robust_heading
from pdrjax.pdr.step_length import STEP_LENGTH_MODELS as STEP_LENGTH_MODELS
from pdrjax.pdr.step_length import Constant as Constant
from pdrjax.pdr.step_length import Kim as Kim
from pdrjax.pdr.step_length import Power as Power
from pdrjax.pdr.step_length import StepLength as StepLength
from pdrjax.pdr.step_length import step_lengths as step_lengths
from pdrjax.pdr.steps import StepDetection as StepDetection
from pdrjax.pdr.steps import Steps as Steps
from pdrjax.pdr.steps import detect_steps as detect_steps
from pdrjax.pdr.trajectory import closed_loop_error_percent as closed_loop_error_percent
from pdrjax.pdr.trajectory import dead_reckon as dead_reckon
from pdrjax.pdr.walking_direction import StepAxes as StepAxes
from pdrjax.pdr.walking_direction import WalkingDirection as WalkingDirection
from pdrjax.pdr.walking_direction import step_axes as step_axes

__all__ = [
    "FUSIONS",
    "GYRO_BIAS_SOURCES",
    "PAPER_SCHEMES",
    "REASONS",
    "SCHEMES",
    "STEP_LENGTH_MODELS",
    "Alignment",
    "Calibration",
    "Constant",
    "Disturbance",
    "DisturbanceTests",
    "Eq33",
    "FactoryCalibrated",
    "GyroBiasSource",
    "GyroOnly",
    "HeadingFilterParams",
    "HeadingFusion",
    "HeadingTrack",
    "Kim",
    "MagOnly",
    "PdrParams",
    "PdrResult",
    "Power",
    "ResidualBiasFilter",
    "Robust",
    "RobustHeading",
    "SmoothPdrResult",
    "StepAxes",
    "StepDetection",
    "StepLength",
    "Steps",
    "StillPhaseMean",
    "StillPhaseVectors",
    "WalkingDirection",
    "butter2_lowpass",
    "calibration_samples",
    "closed_loop_error_percent",
    "dead_reckon",
    "detect_disturbance",
    "detect_steps",
    "filtfilt",
    "fit_calibration",
    "fuse_at_steps",
    "gyro_attitude",
    "heading_filter",
    "magnetic_heading",
    "no_detection",
    "robust_heading",
    "run",
    "run_schemes",
    "run_smooth",
    "step_axes",
    "step_lengths",
    "tilt_from_gravity",
]
