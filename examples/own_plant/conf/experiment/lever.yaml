# @package _global_
# Regulate the LeverStage of my_plant.py to the origin, with a state cost of its own (my_plant.soft_cost).
# Run from this folder:  PYTHONPATH=. aac-run --config-dir conf experiment=lever
defaults:
  - override /plant: lever           # conf/plant/lever.yaml of this folder, found through --config-dir
  - override /basis: polynomial      # its default degrees [2]: x1^2, x1x2, x2^2
  - override /probing: lever         # conf/probing/lever.yaml of this folder

t_final: 5.0
x0: [1.0, -0.5]
x_d: [0.0, 0.0]

cost:
  Q:                                 # any positive definite Q(xbar): a function is called as f(xbar, **keys)
    _target_: my_plant.soft_cost
    weight: 2.0

critic:
  gamma_c: 10.0
  initial_weights: 1.0

actor:
  gamma_a2: 0.5
  initial_weights: 1.0

estimator:
  k_cl: 100.0
