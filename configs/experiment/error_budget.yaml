# @package _global_
# Error budget of Table 1: the paper's walks with one simulated error source removed at a time (and all of
# them), so that what keeps each scheme above the paper's median is attributed, not guessed:
#   python experiments/run.py experiment=error_budget            (study.num_walks=200 study.seed=2000 ...)
experiment:
  name: error_budget
  description: "Table 1 with one error source removed at a time: gyro bias, gyro noise and scale, the rotation part of the soft iron, the walk's residual-bias offset and drift, magnetometer noise, dipole disturbances, gait variability; and all of them."
study:
  num_walks: 100
  chunk_size: 25
  points:
    all_errors: {}
    no_gyro_bias:
      sim.sensors.gyro_bias_std: 0.0
      sim.sensors.gyro_bias_walk: 0.0
    no_gyro_noise_scale:
      sim.sensors.gyro_noise_density: 0.0
      sim.sensors.gyro_scale_std: 0.0
    no_soft_iron_rotation:
      magnetics.non_orthogonality_rad: 0.0
      magnetics.soft_iron_coupling: 0.0
    no_walk_offset:
      sim.walk_offset_uT: 0.0
    no_residual_drift:
      sim.drift_std_uT: 0.0
    no_mag_noise:
      sim.sensors.mag_noise_std: 0.0
    no_disturbances:
      sim.disturbance_scale: 0.0
    no_gait_variability:
      sim.gait.step_length_cv: 0.0
      sim.gait.cadence_cv: 0.0
    none:
      sim.sensors.gyro_bias_std: 0.0
      sim.sensors.gyro_bias_walk: 0.0
      sim.sensors.gyro_noise_density: 0.0
      sim.sensors.gyro_scale_std: 0.0
      magnetics.non_orthogonality_rad: 0.0
      magnetics.soft_iron_coupling: 0.0
      sim.walk_offset_uT: 0.0
      sim.drift_std_uT: 0.0
      sim.sensors.mag_noise_std: 0.0
      sim.disturbance_scale: 0.0
      sim.gait.step_length_cv: 0.0
      sim.gait.cadence_cv: 0.0
