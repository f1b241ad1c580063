# The paper's pipeline: pdrjax.pdr.PdrParams defaults (Eq. 26 steps, Eq. 27 power model with p = 1/2,
# Eq. 33 fusion, the residual-bias UKF, still-phase gyro bias, no tilt correction).
{}
