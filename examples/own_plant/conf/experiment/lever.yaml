# @package _global_
# Regulate the LeverStage of my_plant.py to the origin, with a state cost of its own (my_plant.soft_cost).
# Run from this folder:  PYTHONPATH=. aac-run --config-dir conf experiment=lever
defaults:
  - override /plant: lever           # conf/plant/lever.yaml of this folder, found through --config-dir
  - override /basis: polynomial
  - override /probing: sines

t_final: 5.0
x0: [1.0, -0.5]
x_d: [0.0, 0.0]

basis:
  degrees: [2]                       # x1^2, x1x2, x2^2
  terms: null

cost:
  Q:                                 # any positive definite Q(xbar): a function is called as f(xbar, **keys)
    _target_: my_plant.soft_cost
    weight: 2.0
  R: 1.0

critic:
  gamma_c: 10.0
  c1: 1.0
  c2: 100.0
  initial_weights: 1.0

actor:
  gamma_a: 0.01
  gamma_a2: 0.5
  initial_weights: 1.0

estimator:
  gamma_theta: 0.01
  k_cl: 100.0
  theta_hat0: [1.0, 1.0]
  theta_min: [0.1, 0.1]
  theta_max: [10.0, 10.0]

probing:                             # a decaying sum of sines, different on each input
  amplitudes: [[0.3, 0.2], [0.3, 0.2]]
  frequencies: [[1.3, 3.1], [1.9, 4.3]]
  decay: 0.5
