# IPOL lower-back gait trials (Voisard et al., IPOL 2023, art. 497): a folder of S-T_lb.txt files, each
# with its S-T.json labels. data.path is required (the repository vendors three trials in
# data/ipol_gait_lowback; the full set has 76).
kind: ipol
path: null
