# @package _global_
# The gyro bias not removed from the still phase before the walk (the paper does not say it is).
pdr:
  alignment:
    gyro_bias: none
