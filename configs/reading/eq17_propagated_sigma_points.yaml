# @package _global_
# Eq. 17: the measurement update reuses the propagated sigma points instead of redrawing them.
pdr:
  bias_filter:
    redraw: false
