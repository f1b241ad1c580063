# @package _global_
# Eq. 33's first test as printed, |ψ_m,k − ψ_m,k−1| ≤ Δψ_g with the signed gyro change (fails on every left turn).
pdr:
  fusion:
    gate: as_written
