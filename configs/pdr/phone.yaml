# A hand-held phone (the IPIN 2023 Track 3 logs): the gyro bias from the still phase by matching the
# gyro's rotation to that of gravity and the calibrated field (pdrjax.pdr.StillPhaseVectors: the "still"
# phase is a hand that slowly turns, so its mean rate is not the bias; the driver's calibrated gyroscope
# still carries up to 0.5 deg/s per axis on these phones), gravity-aided tilt correction, the
# declination of the IPIN 2023 site (Nuremberg, 49.46 N, 11.11 E: ≈ +4° in 2023, WMM2020 = 0.0698 rad),
# a step threshold of 0.6 m/s² and Weinberg's p = 1/4 as in the IPIN reference measurement (a hand-held
# phone sees more acceleration noise than a waist-worn sensor: +0.2 m/s² counts 5–15 % extra steps on
# these logs); τ = 0.45 is that measurement's fit on the eight development logs, a starting point for
# the fit task. pdrjax.pdr.phone_params is the same preset in Python (what load_ipin and load_tyrex
# recordings get from run() by default; a test keeps the two equal).
steps:
  threshold_mps2: 0.6
length:
  tau: 0.45
  exponent: 0.25
alignment:
  gyro_bias: still_vectors
  tilt_gain: 0.1
  declination_rad: 0.06981317007977318
# The disturbance-aware heading (pdrjax.pdr.Robust) for every scheme: indoors the field is disturbed
# most of the walk, and Eq. 33 lets it in (online 7.9 % closed loop on the IPIN development logs with
# Eq. 33, 4.7 % with this, both with walking_direction.mode=pose_changes; pdr.fusion.rule=eq33 to fit or
# compare Eq. 33's weights).
fusion:
  rule: robust
# Hand-waved calibrations see a field that drifts near the body: the ellipsoid fit is held near a
# sphere of the data's own radius (a MAP fit, pdrjax.magnetics.SpherePrior) instead of running away.
calibration:
  prior: sphere
# A phone turned in the hand (portrait to landscape, turned round, or slowly by the hand) turns the
# device heading while the walker goes straight on: the steps' acceleration axis tells the two apart
# (pdrjax.pdr.WalkingDirection), followed continuously (mode: pose_changes corrects only turns of more
# than 60 deg and leaves a walk in one pose exactly as it was; mode: trailing follows it from earlier
# steps only, for real time).
walking_direction:
  enabled: true
  mode: continuous
# The residual-bias UKF's noise levels (per sample) are the ones measured at the IPIN logs' 50 Hz; at
# another rate they are scaled to keep their meaning per second (pdrjax.magnetics.ResidualBiasFilter,
# noise_rate_hz): without it the filter learns twice as fast from the same walk resampled to 100 Hz.
bias_filter:
  noise_rate_hz: 50.0
