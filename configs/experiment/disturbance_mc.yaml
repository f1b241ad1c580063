# @package _global_
# Magnetic disturbance detection and the disturbance-aware heading on simulated walks past the scenario's
# four dipoles, their moments x sim.disturbance_scale:
#   python experiments/run.py experiment=disturbance_mc [study.num_walks=50] [study.phone_gyro=true]
#   [pdr.fusion.tests.debounce_s=0.5 pdr.fusion.tests.debounce_fraction=0.8]  (the detector's debounce, off
#   by default; every DisturbanceTests / HeadingFilterParams field is pdr.fusion.tests.* / pdr.fusion.filter.*)
# The robust heading's alignment: still-phase gyro bias (phone_gyro: trusted as delivered), tilt gain 0.05.
experiment:
  task: disturbance_mc
  name: disturbance_mc
  description: "Disturbance detection (precision, recall) and heading RMSE of the robust heading, without detection, gyro-only and magnetic, on simulated walks past dipoles."
sim:
  disturbance_scale: 10.0
pdr:
  fusion:
    rule: robust
  alignment:
    tilt_gain: 0.05
study:
  num_walks: 20
  truth_deg: 3.0
  phone_gyro: false
  precision: float64
  figures: false
