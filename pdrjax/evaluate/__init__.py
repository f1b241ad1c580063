"""Evaluation: everything that scores an estimate against a reference.

What is scored against what:

- `pdrjax.evaluate.simulated`: a `PdrResult` against the simulator's `Truth` (`score_walk`: closed loop,
  final-position error, ATE, heading RMSE, step F1, step-length errors; `absolute_trajectory_error`,
  `heading_rmse` and `positions_at` as JAX / NumPy building blocks);
- `pdrjax.evaluate.steps`: detected step times against true or hand-labelled events (`match_events`,
  `step_scores`: precision, recall, F1);
- `pdrjax.evaluate.landmarks`: a real track against the timed landmarks of an IPIN log
  (`score_landmarks`, `track_at_landmarks`: closed loop, landmark RMSE before and after the best rotation);
- `pdrjax.evaluate.mocap`: an attitude estimate's heading against a motion capture (`align_mocap` puts
  the capture on the phone's clock and axes, `score_heading` scores the phone's +y axis,
  `score_detection` an estimator's magnetometer trust against the capture's truth);
- `pdrjax.evaluate.tyrex`: the Tyrex adapter of the above (`align_tyrex`, `evaluate_walk`);
- `pdrjax.evaluate.diagnosis`: one recording's headings, their departure from a reference, yaw rates,
  landmark segments, field strength and streams (`diagnose`, `diagnosis_figure`);
- `pdrjax.evaluate.estimators`: the orientation estimators scored beside pdrjax, behind the `Estimator`
  protocol (the phone's own orientation, x-io's Fusion AHRS, gyroscope-only integration, pdrjax's robust
  heading), and `drive_with_heading`, which walks a result's steps with another estimator's heading.

**Closed-loop error.** The paper defines it as the distance between the start and the end point in % of
the total walked distance. pdrjax computes that ratio in one place,
`pdrjax.pdr.trajectory.closed_loop_percent`, used twice: by the pipeline itself
(`pdrjax.pdr.closed_loop_error_percent`: the dead-reckoned end point against the start, over the sum of
the step lengths; this is `PdrResult.closed_loop_percent` and `score_walk`'s) and by `score_landmarks`
(the positions at the first and the last landmark time, over the length of the polyline through the
landmarks, the distance an IPIN log defines). Note that the paper's own table does not follow from its
stated end points: (−15, 7.8), (5.3, 5.7) and (0.4, 0.8) m give 4.83, 2.22 and 0.26 % of the 350 m walk,
not the 6.51, 3.14 and 0.34 % it tabulates (`pdrjax.study.PAPER_CLOSED_LOOP_PERCENT` keeps the tabulated
values).

Dependencies: this package uses the core (geometry, types, magnetics, filters, pdr, sim) and `pdrjax.io`;
none of those imports it. x-io's Fusion needs the optional ``imufusion`` (``pip install 'pdrjax[eval]'``),
imported only when a Fusion estimate is computed.
"""

from pdrjax.evaluate.diagnosis import Diagnosis as Diagnosis
from pdrjax.evaluate.diagnosis import diagnose as diagnose
from pdrjax.evaluate.diagnosis import diagnosis_figure as diagnosis_figure
from pdrjax.evaluate.estimators import PDRJAX_ESTIMATORS as PDRJAX_ESTIMATORS
from pdrjax.evaluate.estimators import REFERENCE_ESTIMATORS as REFERENCE_ESTIMATORS
from pdrjax.evaluate.estimators import REJECTION_SETTINGS as REJECTION_SETTINGS
from pdrjax.evaluate.estimators import Estimate as Estimate
from pdrjax.evaluate.estimators import Estimator as Estimator
from pdrjax.evaluate.estimators import FusionAhrs as FusionAhrs
from pdrjax.evaluate.estimators import GyroIntegration as GyroIntegration
from pdrjax.evaluate.estimators import PdrjaxRobust as PdrjaxRobust
from pdrjax.evaluate.estimators import PhoneOrientation as PhoneOrientation
from pdrjax.evaluate.estimators import WalkContext as WalkContext
from pdrjax.evaluate.estimators import drive_with_heading as drive_with_heading
from pdrjax.evaluate.estimators import run_fusion as run_fusion
from pdrjax.evaluate.landmarks import LandmarkScores as LandmarkScores
from pdrjax.evaluate.landmarks import best_rotation as best_rotation
from pdrjax.evaluate.landmarks import landmark_sample_index as landmark_sample_index
from pdrjax.evaluate.landmarks import score_landmarks as score_landmarks
from pdrjax.evaluate.landmarks import track_at_landmarks as track_at_landmarks
from pdrjax.evaluate.mocap import DetectionScore as DetectionScore
from pdrjax.evaluate.mocap import HeadingScore as HeadingScore
from pdrjax.evaluate.mocap import MocapAlignment as MocapAlignment
from pdrjax.evaluate.mocap import align_mocap as align_mocap
from pdrjax.evaluate.mocap import estimate_time_alignment as estimate_time_alignment
from pdrjax.evaluate.mocap import fit_body_alignment as fit_body_alignment
from pdrjax.evaluate.mocap import gyro_only_attitude as gyro_only_attitude
from pdrjax.evaluate.mocap import integrate_gyro as integrate_gyro
from pdrjax.evaluate.mocap import magnetic_heading_error as magnetic_heading_error
from pdrjax.evaluate.mocap import mocap_body_rates as mocap_body_rates
from pdrjax.evaluate.mocap import pooled_rows as pooled_rows
from pdrjax.evaluate.mocap import score_detection as score_detection
from pdrjax.evaluate.mocap import score_heading as score_heading
from pdrjax.evaluate.mocap import screen_glitches as screen_glitches
from pdrjax.evaluate.simulated import Metrics as Metrics
from pdrjax.evaluate.simulated import absolute_trajectory_error as absolute_trajectory_error
from pdrjax.evaluate.simulated import heading_rmse as heading_rmse
from pdrjax.evaluate.simulated import positions_at as positions_at
from pdrjax.evaluate.simulated import score_walk as score_walk
from pdrjax.evaluate.steps import StepScores as StepScores
from pdrjax.evaluate.steps import match_events as match_events
from pdrjax.evaluate.steps import step_scores as step_scores
from pdrjax.evaluate.tyrex import WalkEvaluation as WalkEvaluation
from pdrjax.evaluate.tyrex import align_tyrex as align_tyrex
from pdrjax.evaluate.tyrex import evaluate_walk as evaluate_walk
from pdrjax.evaluate.tyrex import pick_calibration as pick_calibration
from pdrjax.evaluate.tyrex import pooled_table as pooled_table

__all__ = [
    "PDRJAX_ESTIMATORS",
    "REFERENCE_ESTIMATORS",
    "REJECTION_SETTINGS",
    "DetectionScore",
    "Diagnosis",
    "Estimate",
    "Estimator",
    "FusionAhrs",
    "GyroIntegration",
    "HeadingScore",
    "LandmarkScores",
    "Metrics",
    "MocapAlignment",
    "PdrjaxRobust",
    "PhoneOrientation",
    "StepScores",
    "WalkContext",
    "WalkEvaluation",
    "absolute_trajectory_error",
    "align_mocap",
    "align_tyrex",
    "best_rotation",
    "diagnose",
    "diagnosis_figure",
    "drive_with_heading",
    "estimate_time_alignment",
    "evaluate_walk",
    "fit_body_alignment",
    "gyro_only_attitude",
    "heading_rmse",
    "integrate_gyro",
    "landmark_sample_index",
    "magnetic_heading_error",
    "match_events",
    "mocap_body_rates",
    "pick_calibration",
    "pooled_rows",
    "pooled_table",
    "positions_at",
    "run_fusion",
    "score_detection",
    "score_heading",
    "score_landmarks",
    "score_walk",
    "screen_glitches",
    "step_scores",
    "track_at_landmarks",
]
