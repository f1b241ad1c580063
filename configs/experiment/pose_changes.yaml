# @package _global_
# A phone turned in the hand during the walk: the sensor turns by 90° about its own axis 60 s into the
# walk and back 150 s in (sim.pose_changes: rows of (time into the walk s, turn rad)), while the walker
# goes on around the lap. With pdr.walking_direction.enabled the heading follows the walking direction
# the steps' acceleration shows (pdrjax.pdr.WalkingDirection); compare with
# pdr.walking_direction.enabled=false, and pdr.walking_direction.mode=continuous (the phone preset's).
experiment:
  name: pose_changes
  description: "Pose changes of the sensor during the walk, with and without the walking-direction correction."
sim:
  pose_changes: [[60.0, 1.5707963267948966], [150.0, -1.5707963267948966]]
pdr:
  walking_direction:
    enabled: true
study:
  num_walks: 50
  figures: false
