# The paper's adaptive actor-critic: u = u_hat from the actor, all laws running.
defaults:
  - /schema/controller/aac@_here_
  - _self_
