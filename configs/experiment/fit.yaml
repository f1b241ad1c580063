# @package _global_
# Step length and fusion weights fitted to IPIN logs, cross-validated by route; writes fit.json:
#   python experiments/run.py experiment=fit data.path=/path/to/ipin2023_track3
defaults:
  - override /data: ipin
  - override /pdr: phone
experiment:
  task: fit
  name: fit_ipin
  description: "Cross-validated fit of step length (and, with pdr.fusion.rule=eq33, fusion weights) to IPIN logs (gradient vs random search)."
study:
  schemes: [uncalibrated, initial, online, gyro_only]
  # The phone preset's robust heading: τ (the filter's noise levels are not identified by the distance
  # and end-point residuals of these logs). Eq. 33's weights: pdr.fusion.rule=eq33
  # 'study.fit_names=[length.tau,fusion.alpha,fusion.beta,fusion.lam]'.
  fit_names: [length.tau]
  fit_max_steps: 20
  precision: float64
  figures: false
