# @package _global_
# pdrjax's schemes and the phone's own orientation on IPIN 2023 Track 3 logs, scored against the landmarks:
#   python experiments/run.py experiment=ipin_eval data.path=/path/to/ipin2023_track3
#   (+ study.distort_seed=0 for a known magnetometer error, study.fit_json=.../fit.json for a fit's values)
defaults:
  - override /data: ipin
  - override /pdr: phone
experiment:
  task: ipin_eval
  name: ipin_eval
  description: "IPIN 2023 Track 3 logs: closed-loop and landmark errors of pdrjax's schemes and the phone's AHRS."
study:
  schemes: [uncalibrated, initial, online, gyro_only]
  precision: float64
  figures: false
