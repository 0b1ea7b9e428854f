# aac_torch main config. `aac-run` with no arguments runs experiment=wmr_paper (the paper's section V.B).
# Every group can be overridden on the command line: aac-run solver=rk4 critic.gamma_c=5 batch.size=8
defaults:
  - /schema/config@_here_   # keys and types of every node: aac_torch/config_schema.py
  - plant: wmr
  - basis: polynomial
  - probing: paper
  - estimator: concurrent_learning
  - solver: dopri5
  - controller: aac
  - batch: single     # batch=monte_carlo draws initial states and true parameters (conf/batch/)
  - _self_
  - experiment: wmr_paper
  - hparams_search: null   # a gain search, e.g. aac-run -m hparams_search=wmr_optuna (conf/hparams_search/)

seed: 0              # seeds torch and the batch spread
dtype: float64
device: cpu
threads: auto        # torch intra-op threads: auto (1 for a small state, torch's default for a batch of 16k+ numbers), or N (0: torch's default)
t_final: 20.0        # horizon (s)
dt_sample: 0.01      # interval of trajectory.npz and TensorBoard samples (s)
x0: ???              # initial state (n)
x_d: ???             # desired state (n)
camera: null         # a camera model (image-based experiments): then x0_pixels / x_d_pixels may replace x0 / x_d
x0_pixels: null      # initial image points, (N, 2) pixels
x_d_pixels: null     # desired image points, (N, 2) pixels
theta_range: null    # per-component [low, high] of the true parameters, which batch=monte_carlo draws from

cost:                # r = Q(xbar) + u^T R u (eq:localCost)
  _target_: aac_torch.learning.Cost
  Q: 1.0             # quadratic xbar^T Q xbar: a number s means s I, a list the diagonal, a nested list the matrix;
                     # or any positive definite function, a node {_target_: mymodule.my_cost, ...}: a function is
                     # called as f(xbar, **other keys), a class (e.g. an nn.Module) built with them; (B, n) -> (B,)
  R: 1.0             # symmetric positive definite, in the matrix forms of Q

critic:
  _target_: aac_torch.learning.Critic
  gamma_c: 1.0
  c1: 1.0
  c2: 100.0          # Gamma(0) = c2 I
  gamma: null        # rate of the Gamma law; null = gamma_c
  initial_weights: 0.0   # Wc(0): a number for every weight, or a list of basis size
  weight_bound: 1.0e4    # radius of the projection ball

actor:
  _target_: aac_torch.learning.Actor
  gamma_a: 0.01
  gamma_a2: 1.0
  initial_weights: 0.0   # Wa(0)
  weight_bound: 1.0e4

limits:              # a run whose norm crosses one of these (or that turns non-finite) diverges; in a batch it is
  state: 1.0e6       # frozen and the others go on
  weights: 1.0e6     # ||Wc||, ||Wa||
  theta_hat: 1.0e6
  error_ratio: 5.0   # ||xbar|| / ||xbar(0)||: a run this much further from the goal than it started has run away
                     # (caught before it turns stiff and holds a batch's shared step size down)

output:
  tensorboard: true
  figures: true
  progress: auto     # a progress bar over simulated time: true, false or auto (only on a terminal)
  tb_every: 1        # log every k-th sample to TensorBoard
  histogram_every: 100   # histograms of Wc and Wa every k-th sample
  max_samples: 10001   # samples kept for trajectory.npz, figures and metrics; a longer run keeps every 2nd, 4th, ...
                       # (memory stays flat: 1000 s at dt_sample 0.01 keeps every 16th); TensorBoard gets every one

objective:           # what the app returns to a sweeper (hydra/sweeper=optuna minimizes it)
  metric: cost       # a numeric key of metrics.json: cost, final_state_error, theta_error, error_ratio, ...
  reduce: median     # over the batch: median, mean, min or max
  penalty: 1.0e6     # returned by a job that fails or diverges (finite: optuna's sweeper rejects NaN)

hydra:
  run:
    dir: ${aac_unique_dir:runs/${now:%Y-%m-%d}/${now:%H-%M-%S}}   # a second run in the same second gets _1
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    # the job number keeps folders distinct when two jobs draw the same values (a sampler may)
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
