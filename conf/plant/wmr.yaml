# Unicycle kinematics, theta = (a, b): g = [[a cos psi, 0], [a sin psi, 0], [0, b]].
defaults:
  - /schema/plant/wmr@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

_target_: aac_torch.plants.WheeledMobileRobot
a: 1.5
b: 1.0
