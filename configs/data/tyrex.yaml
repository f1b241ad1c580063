# Tyrex attitude benchmark (tyrex-team/benchmarks-attitude-smartphones): a folder with android/<walk>/ and
# qualisys/<walk>.mat, and the calib_mag_* recordings under it, its android/ or calibration_path. data.path
# is required (the repository vendors a 15 s excerpt in data/tyrex_walk_excerpt, with its calibrations in
# data/tyrex_calib_mag).
kind: tyrex
path: null
calibration_path: null
