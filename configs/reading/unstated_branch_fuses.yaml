# @package _global_
# Eq. 33's unstated case (first test passes, second fails) fuses instead of falling back to the gyro: λ never binds.
pdr:
  fusion:
    lam: 1000.0
