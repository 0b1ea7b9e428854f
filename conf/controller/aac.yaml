# The paper's adaptive actor-critic: u = u_hat from the actor, all laws running.
name: aac
policy: null
