# @package _global_
# Declination not applied (0; ours: the simulated site's, as a user would enter the local value).
pdr:
  alignment:
    declination_rad: 0.0
