# The classic pseudo-inverse IBVS law u = -gain g(x, 1/Z)^+ xbar as a baseline, on the same task, cost and outputs;
# the critic, actor and estimator laws are frozen. depth: true (each point's true 1/Z), desired or fixed (both use
# inverse_depth).
defaults:
  - /schema/controller/classic_ibvs@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

name: classic_ibvs
policy:
  _target_: aac_torch.baselines.ClassicIBVS
  gain: 0.5
  depth: "true"
  inverse_depth: 0.5
