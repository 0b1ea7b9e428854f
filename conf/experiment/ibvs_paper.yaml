# @package _global_
# Image-based visual servoing of four points, the paper's section V.A, with every number the paper gives.
# Not given by the paper (the project's choices): the camera intrinsics (f = 800 px, principal point (500, 500),
# a 1000 x 1000 image: the camera's defaults), the true inverse depth 0.5 (2 m) at the start (the plant's default),
# theta_hat(0) = 1, the horizon of 30 s, the theta bounds [0.05, 2], and the other estimator settings
# (docs/configuration.md). The depth model is an option: plant.depth_model=rigid.
defaults:
  - override /plant: ibvs
  - override /basis: polynomial    # its default degrees [2]: the full quadratic basis in the 8 errors, 36 terms
  - override /probing: paper
  - override /estimator: concurrent_learning

t_final: 30.0
camera:
  _target_: aac_torch.plants.PinholeCamera
x0: null
x_d: null
x0_pixels: [[50, 50], [100, 50], [100, 100], [50, 100]]
x_d_pixels: [[825, 790], [860, 825], [825, 860], [790, 825]]

cost:
  Q: 800.0                                      # 800 I8
  R: [6000, 6000, 6000, 600, 600, 600]          # 60 blkdiag(100 I3, 10 I3)

critic:
  gamma_c: 2.0
  c1: 100.0
  initial_weights: 3.0

actor:
  gamma_a2: 10.5
  initial_weights: 3.5

estimator:
  gamma_theta: 0.1
  k_cl: 100.0
  theta_min: 0.05
  theta_max: 2.0

theta_range: [[0.4, 0.6]]   # batch=monte_carlo: true inverse depths 1/Z from 1.67 m to 2.5 m

batch:
  spread: 0.02       # normalized units: about 16 px
  success:
    metric: error_ratio   # the IBVS residual as a fraction of the initial error
    tolerance: 0.05
