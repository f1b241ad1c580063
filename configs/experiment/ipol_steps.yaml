# @package _global_
# Step-detection F1 of the pipeline's detector (pdr.steps) on IPOL lower-back trials:
#   python experiments/run.py experiment=ipol_steps data.path=/path/to/ipol_gait_lowback
#   python experiments/run.py -m experiment=ipol_steps data.path=... pdr.steps.threshold_mps2=0.15,0.2,0.3
defaults:
  - override /data: ipol
experiment:
  task: ipol_steps
  name: ipol_steps
  description: "Step-detection F1 on the IPOL lower-back trials (heel strikes of either foot within ±0.25 s)."
study:
  figures: false
