# @package _global_
# Heading of the phone's +y axis against Qualisys motion capture on the Tyrex texting walks:
#   python experiments/run.py experiment=tyrex_heading data.path=/path/to/tyrex_attitude
#   (+ data.calibration_path=DIR for calib_mag_* folders elsewhere, study.sync=gyro, study.warmup_s=5)
defaults:
  - override /data: tyrex
  - override /pdr: phone
experiment:
  task: tyrex_heading
  name: tyrex_heading
  description: "Tyrex texting walks: heading error of the references (rv, Fusion, gyro) and pdrjax's robust heading against Qualisys."
study:
  sync: file
  warmup_s: 5.0
  precision: float64
  figures: false
