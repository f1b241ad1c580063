# @package _global_
# The gate λ of Eq. 33 and the step thresholds A_th, T_th of Eq. 26.
experiment:
  name: sweep_thresholds
  description: "Fusion gate λ and step-detection thresholds A_th, T_th."
study:
  num_walks: 20
  grid:
    pdr.fusion.lam: [0.1, 0.2, 0.35, 0.6]
    pdr.steps.threshold_mps2: [0.1, 0.2, 0.4]
    pdr.steps.min_interval_s: [0.3, 0.35, 0.45]
