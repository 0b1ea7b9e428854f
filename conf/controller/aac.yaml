# The paper's adaptive actor-critic: u = u_hat from the actor, all laws running.
defaults:
  - /schema/controller/aac@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

name: aac
policy: null
