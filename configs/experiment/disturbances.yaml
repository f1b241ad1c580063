# @package _global_
# Dipole disturbances of growing strength (x the default scenario's four dipoles) for one heading fusion;
# compare the paper's Eq. 33 with the disturbance-aware filter in a multirun:
#   python experiments/run.py -m experiment=disturbances pdr.fusion.rule=eq33,robust
experiment:
  name: disturbances
  description: "Dipole-disturbance strength against the schemes, for the heading fusion pdr.fusion.rule."
study:
  num_walks: 20
  schemes: [initial, online, gyro_only]
  grid:
    sim.disturbance_scale: [0.0, 3.0, 10.0]
