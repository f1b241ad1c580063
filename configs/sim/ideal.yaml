# Perfect inertial sensors and magnetometer, no disturbances or drift (consistency checks).
sensors:
  preset: IDEAL
walk_offset_uT: 0.0
drift_std_uT: 0.0
disturbance_scale: 0.0
