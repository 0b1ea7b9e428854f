# The classic pseudo-inverse IBVS law u = -gain g(x, 1/Z)^+ xbar as a baseline, on the same task, cost and outputs;
# the critic, actor and estimator laws are frozen (aac_torch.baselines.ClassicIBVS). depth: true (each point's true
# 1/Z), desired or fixed (both use inverse_depth).
# Every key, its type and its default: docs/configuration.md (generated from the class signatures).
defaults:
  - /schema/controller/classic_ibvs@_here_
  - _self_
