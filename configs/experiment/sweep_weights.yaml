# @package _global_
# The fusion weights α (gyro) and β (magnetometer) of Eq. 33.
experiment:
  name: sweep_weights
  description: "Heading-fusion weights α, β (Eq. 33)."
study:
  num_walks: 20
  grid:
    pdr.fusion.alpha: [0.5, 0.7, 0.8, 0.9, 0.95]
    pdr.fusion.beta: [0.05, 0.1, 0.2, 0.3]
