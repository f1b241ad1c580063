# @package _global_
# R of the squared residual from σ_m = 1.4 µT (ours 0.7 µT, about the simulated magnetometer's 0.6 µT).
pdr:
  bias_filter:
    measurement_std_uT: 1.4
