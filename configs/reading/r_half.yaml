# @package _global_
# R of the squared residual from σ_m = 0.35 µT (ours 0.7 µT).
pdr:
  bias_filter:
    measurement_std_uT: 0.35
