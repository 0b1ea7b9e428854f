# Image-based visual servoing of N points (normalized image coordinates), u = (v, w) in the paper's convention
# (minus the camera twist), theta = inverse depth 1/Z (aac_torch.plants.ImageBasedVisualServo).
# depth_model: constant (the paper's model: one inverse depth held fixed) or rigid (points fixed in the world, their
# depths moving with the camera, while the controller still estimates one theta).
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/plant/ibvs@_here_
  - _self_
