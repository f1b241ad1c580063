# @package _global_
# λ = 10° (the paper gives no value; ours 0.35 rad = 20°).
pdr:
  fusion:
    lam: 0.1745
