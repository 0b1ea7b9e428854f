# Image-based visual servoing of N points (normalized image coordinates), u = (v, w) in the paper's convention
# (minus the camera twist), theta = inverse depth 1/Z.
# depth_model: constant (the paper's model: one inverse depth held fixed) or rigid (points fixed in the world, their
# depths moving with the camera, while the controller still estimates one theta).
defaults:
  - /schema/plant/ibvs@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

_target_: aac_torch.plants.ImageBasedVisualServo
n_points: 4
inverse_depth: 0.5       # true 1/Z at t = 0 (2 m); one number or one per point
depth_model: constant
per_point_depth: false   # true: theta in R^N, one inverse depth per point
