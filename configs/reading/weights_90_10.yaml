# @package _global_
# α = 0.9, β = 0.1 (the paper gives no values; ours 0.8 / 0.2).
pdr:
  fusion:
    alpha: 0.9
    beta: 0.1
