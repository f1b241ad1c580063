# @package _global_
# α = 0.7, β = 0.3 (the paper gives no values; ours 0.8 / 0.2).
pdr:
  fusion:
    alpha: 0.7
    beta: 0.3
