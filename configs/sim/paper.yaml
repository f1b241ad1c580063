# The paper's setting: a 350 m lap at 100 Hz with an MPU-9250-class IMU (pdrjax.sim.Scenario defaults).
sensors:
  preset: MPU9250
