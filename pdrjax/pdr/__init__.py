"""PDR pipeline (paper §2): steps, step length, attitude and heading, fusion, dead reckoning, schemes.

`run` is the exact pipeline (evaluate with it); `run_smooth` its differentiable relaxation (fit with it).
Beyond the paper: `detect_disturbance` (per-sample magnetic disturbance tests with reasons) and
`robust_heading` / `heading_filter` (a heading that survives them), also as ``run(..., fusion="robust")``.
"""

from pdrjax.pdr.disturbance import REASONS as REASONS
from pdrjax.pdr.disturbance import Disturbance as Disturbance
from pdrjax.pdr.disturbance import DisturbanceTests as DisturbanceTests
from pdrjax.pdr.disturbance import detect_disturbance as detect_disturbance
from pdrjax.pdr.filtering import butter2_lowpass as butter2_lowpass
from pdrjax.pdr.filtering import filtfilt as filtfilt
from pdrjax.pdr.fusion import fuse_heading as fuse_heading
from pdrjax.pdr.heading import gyro_attitude as gyro_attitude
from pdrjax.pdr.heading import magnetic_heading as magnetic_heading
from pdrjax.pdr.heading import tilt_from_gravity as tilt_from_gravity
from pdrjax.pdr.metrics import Metrics as Metrics
from pdrjax.pdr.metrics import StepScores as StepScores
from pdrjax.pdr.metrics import absolute_trajectory_error as absolute_trajectory_error
from pdrjax.pdr.metrics import evaluate as evaluate
from pdrjax.pdr.metrics import heading_rmse as heading_rmse
from pdrjax.pdr.metrics import match_events as match_events
from pdrjax.pdr.metrics import positions_at as positions_at
from pdrjax.pdr.metrics import step_scores as step_scores
from pdrjax.pdr.pipeline import FUSIONS as FUSIONS
from pdrjax.pdr.pipeline import SCHEMES as SCHEMES
from pdrjax.pdr.pipeline import PdrParams as PdrParams
from pdrjax.pdr.pipeline import PdrResult as PdrResult
from pdrjax.pdr.pipeline import calibration_samples as calibration_samples
from pdrjax.pdr.pipeline import fit_calibration as fit_calibration
from pdrjax.pdr.pipeline import run as run
from pdrjax.pdr.pipeline import run_schemes as run_schemes
from pdrjax.pdr.robust_heading import HeadingFilterParams as HeadingFilterParams
from pdrjax.pdr.robust_heading import HeadingTrack as HeadingTrack
from pdrjax.pdr.robust_heading import RobustHeading as RobustHeading
from pdrjax.pdr.robust_heading import heading_filter as heading_filter
from pdrjax.pdr.robust_heading import robust_heading as robust_heading
from pdrjax.pdr.smooth import Relaxation as Relaxation
from pdrjax.pdr.smooth import SmoothPdrResult as SmoothPdrResult
from pdrjax.pdr.smooth import run_smooth as run_smooth
from pdrjax.pdr.step_length import step_lengths as step_lengths
from pdrjax.pdr.steps import Steps as Steps
from pdrjax.pdr.steps import detect_steps as detect_steps
from pdrjax.pdr.trajectory import closed_loop_error_percent as closed_loop_error_percent
from pdrjax.pdr.trajectory import dead_reckon as dead_reckon

__all__ = [
    "FUSIONS",
    "REASONS",
    "SCHEMES",
    "Disturbance",
    "DisturbanceTests",
    "HeadingFilterParams",
    "HeadingTrack",
    "Metrics",
    "PdrParams",
    "PdrResult",
    "Relaxation",
    "RobustHeading",
    "SmoothPdrResult",
    "StepScores",
    "Steps",
    "absolute_trajectory_error",
    "butter2_lowpass",
    "calibration_samples",
    "closed_loop_error_percent",
    "dead_reckon",
    "detect_disturbance",
    "detect_steps",
    "evaluate",
    "filtfilt",
    "fit_calibration",
    "fuse_heading",
    "gyro_attitude",
    "heading_filter",
    "heading_rmse",
    "magnetic_heading",
    "match_events",
    "positions_at",
    "robust_heading",
    "run",
    "run_schemes",
    "run_smooth",
    "step_lengths",
    "step_scores",
    "tilt_from_gravity",
]
