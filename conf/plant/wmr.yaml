# Unicycle kinematics, theta = (a, b): g = [[a cos psi, 0], [a sin psi, 0], [0, b]] (aac_torch.plants.WheeledMobileRobot).
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/plant/wmr@_here_
  - _self_
