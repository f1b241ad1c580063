# IPIN 2023 Track 3 smartphone logs (Zenodo 10.5281/zenodo.8362205): a folder of IPIN*.txt[.gz] logfiles
# with POSI landmarks. data.path is required (the repository vendors two logs in data/ipin2023_track3).
kind: ipin
path: null
# The common clock the streams are resampled to, Hz.
fs: 50.0
